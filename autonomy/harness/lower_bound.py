"""The motion lower bound: how long the arms would need with perfect knowledge [s].

It reads the sim's truth (true fragments, mounts and joints), so it is harness, never brain.
"""

from __future__ import annotations

import itertools

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.execution.poses import drop_pose, grasp_poses, home_pose
from autonomy.geometry import invert
from autonomy.kinematics import ARMS, GRASP_OPEN, ArmSide, ik_nearest, jacobian
from autonomy.perception.fragments import narrow_axis
from autonomy.sim.world import SimWorld
from autonomy.trajectory import time_parameterize


def _duration(world: SimWorld, arm: ArmSide, path: np.ndarray) -> float:
    """Seconds for ``arm`` to follow a joint path (N, 6) at the servo's limits, as the sim times it."""
    sv = world.config.servo

    def gain(q: np.ndarray, d: np.ndarray) -> float:
        return float(np.linalg.norm(jacobian(q, arm)[:3] @ d))

    traj = time_parameterize(
        path, np.asarray(sv.velocity_max), np.asarray(sv.accel_max), sv.tip_speed_mps, gain, sv.corner_blend_s
    )
    return float(traj.duration)


def motion_lower_bound(world: SimWorld, arms: tuple[ArmSide, ...], cfg: ExecutionConfig) -> float:
    """Seconds the arms would need with perfect knowledge and no stops but at the jaws [s]: the
    longest of ``motion_lower_bound_clocks``."""
    clocks = motion_lower_bound_clocks(world, arms, cfg)
    return max(clocks.values()) if clocks else 0.0


def motion_lower_bound_clocks(world: SimWorld, arms: tuple[ArmSide, ...], cfg: ExecutionConfig) -> dict[ArmSide, float]:
    """Each arm's busy time [s] with perfect knowledge and no stops but at the jaws.

    Each arm moves straight in joint space through the same poses the task uses (over the
    fragment, down, lift, over the receptacle, and at the end home, where a trial ends) at the
    servo's limits, stopping only to close and open the jaws; fragments are shared out
    greedily as the allocator would (the arm that is free first takes its left-most or
    right-most), and the receptacle token is ignored.
    """
    sv = world.config.servo
    rec = world.scene.receptacle
    clocks = {arm: 0.0 for arm in arms}
    q_now = {arm: world.truth.joints(arm) for arm in arms}
    left = [
        fs.fragment for fs in world.truth.fragments() if fs.status == "surface" and fs.fragment.tissue == "diseased"
    ]
    jaw_s = GRASP_OPEN / sv.grasp_speed_rps

    def duration(arm: ArmSide, path: np.ndarray) -> float:
        return _duration(world, arm, path)

    while left:
        arm = min(arms, key=lambda a: clocks[a])
        f = min(left, key=lambda f: f.x) if arm == "left" else max(left, key=lambda f: f.x)
        left.remove(f)
        T_rcm = world.truth.T_world_rcm(arm)
        a, _ = narrow_axis(f.outline_world())  # the jaw angle perception would give, from the true outline
        poses = grasp_poses(arm, T_rcm, f.x, f.y, a, f.z + f.height, cfg, q_now[arm], None, f.z)
        drop = None if poses is None else drop_pose(arm, T_rcm, rec, a, cfg, poses[1][1])
        if poses is None or drop is None:
            continue
        above, down, T_lift = poses
        q_lift = ik_nearest(invert(T_rcm) @ T_lift, arm, down[1])
        clocks[arm] += duration(arm, np.array([q_now[arm], above[1], down[1]])) + jaw_s
        clocks[arm] += duration(arm, np.array([down[1], q_lift, drop[1]])) + jaw_s
        q_now[arm] = drop[1]
    for arm in arms:  # and back home, where the task ends
        home = home_pose(arm, world.truth.T_world_rcm(arm), cfg, q_now[arm])
        if home is not None and not np.allclose(home[1], q_now[arm]):
            clocks[arm] += duration(arm, np.array([q_now[arm], home[1]]))
    return clocks


# ---- the planned allocation's bound ----------------------------------------------------------


def _cycles(
    world: SimWorld, arms: tuple[ArmSide, ...], cfg: ExecutionConfig
) -> tuple[list[int], dict[tuple[ArmSide, int, int], float], dict[tuple[ArmSide, int], float]]:
    """Each arm's time for each fragment after each (or first, from where it stands: -1), and
    from each fragment's drop back home [s], on the true scene, as ``motion_lower_bound`` moves."""
    sv = world.config.servo
    rec = world.scene.receptacle
    frags = [
        fs.fragment for fs in world.truth.fragments() if fs.status == "surface" and fs.fragment.tissue == "diseased"
    ]
    jaw_s = GRASP_OPEN / sv.grasp_speed_rps

    def duration(arm: ArmSide, path: np.ndarray) -> float:
        return _duration(world, arm, path)

    cost: dict[tuple[ArmSide, int, int], float] = {}
    home_s: dict[tuple[ArmSide, int], float] = {}
    for arm in arms:
        T_rcm = world.truth.T_world_rcm(arm)
        starts: dict[int, np.ndarray] = {-1: world.truth.joints(arm)}
        plans: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        for k, f in enumerate(frags):  # the fragment's poses, reached from where the arm stands
            a, _ = narrow_axis(f.outline_world())
            poses = grasp_poses(arm, T_rcm, f.x, f.y, a, f.z + f.height, cfg, starts[-1], None, f.z)
            drop = None if poses is None else drop_pose(arm, T_rcm, rec, a, cfg, poses[1][1])
            if poses is None or drop is None:
                continue
            above, down, T_lift = poses
            q_lift = ik_nearest(invert(T_rcm) @ T_lift, arm, down[1])
            plans[k] = (above[1], down[1], q_lift, drop[1])
            starts[k] = drop[1]
        for k, (q_above, q_down, q_lift, q_drop) in plans.items():
            carry = duration(arm, np.array([q_down, q_lift, q_drop])) + jaw_s
            for prev, q0 in starts.items():
                if prev != k:
                    cost[(arm, prev, k)] = duration(arm, np.array([q0, q_above, q_down])) + jaw_s + carry
        for prev, q0 in starts.items():
            home = home_pose(arm, T_rcm, cfg, q0)
            home_s[(arm, prev)] = (
                0.0 if home is None or np.allclose(home[1], q0) else duration(arm, np.array([q0, home[1]]))
            )
    return list(range(len(frags))), cost, home_s


def _best_order(
    arm: ArmSide,
    subset: tuple[int, ...],
    cost: dict[tuple[ArmSide, int, int], float],
    home_s: dict[tuple[ArmSide, int], float],
) -> float:
    """The least time for one arm to clear ``subset`` in any order and go home (Held-Karp) [s]."""
    if not subset:
        return home_s[(arm, -1)]
    if any((arm, -1, k) not in cost for k in subset):
        return np.inf
    best: dict[tuple[int, int], float] = {}  # (bit set of subset positions done, last) -> time
    for i, k in enumerate(subset):
        best[(1 << i, i)] = cost[(arm, -1, k)]
    n = len(subset)
    for mask in range(1, 1 << n):
        for i in range(n):
            t = best.get((mask, i))
            if t is None:
                continue
            for j in range(n):
                if mask & (1 << j):
                    continue
                key = (mask | (1 << j), j)
                t2 = t + cost[(arm, subset[i], subset[j])]
                if t2 < best.get(key, np.inf):
                    best[key] = t2
    full = (1 << n) - 1
    return min(best[(full, i)] + home_s[(arm, subset[i])] for i in range(n))


def planned_lower_bound(
    world: SimWorld, arms: tuple[ArmSide, ...], cfg: ExecutionConfig, crossing: bool = False, max_exact: int = 12
) -> float:
    """Seconds the arms would need with perfect knowledge, the fragments shared out and ordered
    to end soonest [s]: every split of the fragments between the arms (with ``crossing``, any;
    without, the left arm's share all left of the right's, as ``PlannedAllocator`` splits), each
    arm's share in its best order (the same moves and limits as ``motion_lower_bound``; the
    token ignored alike). Above ``max_exact`` fragments, the greedy bound (the search grows as
    2^n n^2)."""
    return planned_lower_bounds(world, arms, cfg, max_exact, (crossing,))[0]


def planned_lower_bounds(
    world: SimWorld,
    arms: tuple[ArmSide, ...],
    cfg: ExecutionConfig,
    max_exact: int = 12,
    crossings: tuple[bool, ...] = (True, False),
) -> tuple[float, ...]:
    """``planned_lower_bound`` for each of ``crossings`` [s], from one table of cycle times."""
    frags, cost, home_s = _cycles(world, arms, cfg)
    if len(frags) > max_exact:
        return (motion_lower_bound(world, arms, cfg),) * len(crossings)
    reachable = {arm: {k for k in frags if (arm, -1, k) in cost} for arm in arms}
    frags = [
        k for k in frags if any(k in r for r in reachable.values())
    ]  # as the greedy bound, skip what no arm reaches
    if len(arms) == 1:
        return (_best_order(arms[0], tuple(frags), cost, home_s),) * len(crossings)
    a, b = sorted(arms, key=ARMS.index)  # the left arm's share is the left one
    memo: dict[tuple[ArmSide, tuple[int, ...]], float] = {}

    def order(arm: ArmSide, sub: tuple[int, ...]) -> float:
        if (arm, sub) not in memo:
            memo[(arm, sub)] = _best_order(arm, sub, cost, home_s)
        return memo[(arm, sub)]

    xs = [
        fs.fragment.x for fs in world.truth.fragments() if fs.status == "surface" and fs.fragment.tissue == "diseased"
    ]
    row = sorted(frags, key=lambda k: xs[k])

    def best_split(crossing: bool) -> float:
        splits = (
            itertools.product((0, 1), repeat=len(frags))
            if crossing
            else ([0 if row.index(k) < n else 1 for k in frags] for n in range(len(frags) + 1))
        )
        best = np.inf
        for mine in splits:
            sa = tuple(k for k, m in zip(frags, mine) if m == 0)
            sb = tuple(k for k, m in zip(frags, mine) if m == 1)
            if set(sa) <= reachable[a] and set(sb) <= reachable[b]:
                best = min(best, max(order(a, sa), order(b, sb)))
        if not np.isfinite(best) and not crossing:  # no split without crossing lets each arm reach its share
            return best_split(True)
        return float(best)

    return tuple(best_split(c) for c in crossings)
