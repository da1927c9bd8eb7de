"""Planning benchmark: a seeded suite of two-arm debridement motions, every plan checked independently.

    debride bench planning [--seed S] [--n N] [--held-out H] [--json]

The tuning suite comes from ``--seed``; ``--held-out`` problems more from seed 10,000, never
tuned on, are planned, checked and reported apart.

The suite cycles through four kinds of problem: both jaws descending onto adjacent fragments;
the arms crossing over towards opposite halves of the receptacle; targets at the edge of the
reachable workspace; starts just above the worksurface. Obstacles are the worksurface, the
receptacle's walls and the fragments not being grasped. Each problem is planned centralized
(12 DOF) and decentralized, on one core. Every successful plan is then checked by code that
shares nothing with the planner: python-fcl GJK distances between the capsules of
``autonomy.kinematics``, densely along the motion (no capsule end moves more than 0.1 mm between
checks), plus the worksurface, the joint and step limits and the targets. fcl's own continuous
collision (conservative advancement, linear motion) was tried first and dropped: in some
processes it reported contact at t = 0 for capsules centimetres apart, depending on what had
been imported before, with every request field set.
"""

from __future__ import annotations

import time
from dataclasses import replace

import cv2
import fcl
import numpy as np

from autonomy.config import PlanningConfig, SimConfig
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import ARMS, GRASP_OPEN, Capsule, JointLimits, capsules, fk, reach_grasp
from autonomy.planning.arm_model import ArmGeometry
from autonomy.planning.collision import Box, receptacle_walls
from autonomy.planning.planner import plan
from autonomy.planning.task import ArmTask
from autonomy.scene import Scene, nominal_mount
from autonomy.sim.contact import _fcl_capsule
from autonomy.sim.scene_gen import generate_scene
from bench.common import finish, parser, say, with_held_out

KINDS = ("adjacent", "crossing", "edge", "surface")
CAMERA = np.array([0.0, 0.0, 0.29])
TARGETS = {"success_rate": 0.995, "violations": 0, "median_ms": 20.0, "p95_ms": 60.0}


def obstacles(scene: Scene) -> list[Box]:
    """The receptacle's walls and every fragment (its bounding box, oriented by its yaw) as boxes."""
    out = receptacle_walls(scene.receptacle)
    for f in scene.fragments:
        lo, hi = f.outline.min(axis=0), f.outline.max(axis=0)
        c, s = np.cos(f.yaw), np.sin(f.yaw)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        mid = (lo + hi) / 2
        centre = np.array([f.x, f.y, 0.0]) + R @ np.array([mid[0], mid[1], f.height / 2])
        out.append(Box(f"fragment{f.id}", centre, R, np.array([*(hi - lo) / 2, f.height / 2])))
    return out


def _grasp(
    arm: str, T_rcm: Array, x: float, y: float, z: float, rng: np.random.Generator
) -> tuple[Array, Array] | None:
    return reach_grasp(arm, T_rcm, x, y, rng.uniform(0.0, np.pi), z)  # type: ignore[arg-type]


def make_problem(kind: str, seed: int) -> tuple[list[ArmTask], list[Box]] | None:
    """One problem of a kind, or None when this seed's draw is unreachable or conflicting."""
    rng = np.random.default_rng([seed, 53])
    config = SimConfig()
    scene = generate_scene(config.scene, seed)
    mounts = {arm: nominal_mount(config.rig, arm) for arm in ARMS}
    frags = sorted(scene.fragments, key=lambda f: f.x)
    starts, goals, ignore = {}, {}, {}
    if kind == "adjacent":
        # The two closest fragments of a packed layout, one per arm, each arm from its own side.
        packed = generate_scene(replace(config.scene, layout="packed"), seed)
        fs = packed.fragments
        scene = packed
        pairs = [(np.hypot(a.x - b.x, a.y - b.y), a, b) for i, a in enumerate(fs) for b in fs[i + 1 :]]
        _, fa, fb = min(pairs, key=lambda t: t[0])
        fl, fr = (fa, fb) if fa.x <= fb.x else (fb, fa)
        for arm, f in (("left", fl), ("right", fr)):
            sx = f.x + (-1 if arm == "left" else 1) * rng.uniform(0.02, 0.05)
            starts[arm] = (sx, f.y + rng.uniform(-0.02, 0.02), rng.uniform(0.02, 0.04))
            goals[arm] = (f.x, f.y, f.height + 0.004)  # open jaws just over the fragment
            ignore[arm] = frozenset({f"fragment{f.id}"})
    elif kind == "crossing":
        rc = scene.receptacle.centre
        for arm, f in (("left", frags[0]), ("right", frags[-1])):
            starts[arm] = (f.x, f.y, rng.uniform(0.008, 0.02))
            side = 1.0 if arm == "left" else -1.0  # the far half of the receptacle
            goals[arm] = (rc[0] + side * rng.uniform(0.01, 0.035), rc[1] + rng.uniform(-0.02, 0.02), 0.03)
            ignore[arm] = frozenset({f"fragment{f.id}"})
    elif kind == "edge":
        for arm in ARMS:
            side = -1.0 if arm == "left" else 1.0
            starts[arm] = (side * rng.uniform(0.01, 0.03), rng.uniform(0.0, 0.03), rng.uniform(0.015, 0.03))
            goals[arm] = (side * rng.uniform(0.05, 0.075), rng.uniform(-0.03, 0.07), rng.uniform(0.004, 0.02))
    else:  # surface
        for arm, f in (("left", frags[0]), ("right", frags[-1])):
            starts[arm] = (f.x, f.y, 0.0035)  # jaws open around a fragment, 2 mm over the surface
            goals[arm] = (rng.uniform(-0.05, 0.05), rng.uniform(-0.01, 0.05), rng.uniform(0.01, 0.03))
            ignore[arm] = frozenset({f"fragment{f.id}"})
    tasks = []
    boxes = obstacles(scene)
    for arm in ARMS:
        s = _grasp(arm, mounts[arm], *starts[arm], rng)
        g = _grasp(arm, mounts[arm], *goals[arm], rng)
        if s is None or g is None:
            return None
        task = ArmTask(ArmGeometry(arm, mounts[arm], GRASP_OPEN), s[1], g[0], ignore=ignore.get(arm, frozenset()))  # type: ignore[arg-type]
        if not (_clear_of(task, s[1], boxes) and _clear_of(task, g[1], boxes)):
            return None
        tasks.append(task)
    return tasks, boxes


def _clear_of(task: ArmTask, q: Array, boxes: list[Box], margin: float = 0.0012) -> bool:
    """A configuration keeps the margin from the surface and every box the arm may not touch (fcl)."""
    caps = _caps(task, q)
    if min(min(c.a[2], c.b[2]) - c.radius for c in caps) < margin:
        return False
    req = fcl.DistanceRequest()
    for b in boxes:
        if b.name in task.ignore:
            continue
        box = fcl.CollisionObject(fcl.Box(*(2 * b.half)), fcl.Transform(b.R, b.centre))
        for c in caps:
            if fcl.distance(_fcl(c, 0.0), box, req, fcl.DistanceResult()) < margin:
                return False
    return True


def _caps(task: ArmTask, q: Array) -> list[Capsule]:
    return capsules(task.geometry.T_world_rcm, q, task.geometry.arm, task.geometry.grasp)


def _fcl(c: Capsule, inflate: float) -> fcl.CollisionObject:
    return _fcl_capsule(Capsule(c.name, c.a, c.b, c.radius + inflate))


def independent_check(
    tasks: list[ArmTask], paths: dict[str, Array], boxes: list[Box], cfg: PlanningConfig
) -> list[str]:
    """What is wrong with a plan under a check that shares nothing with the planner (empty: fine).

    The arms move linearly in joint space between waypoints; each interval is cut into
    sub-steps over which no capsule end of ``autonomy.kinematics`` moves more than
    RESOLUTION_M, and at every sub-step fcl's GJK distance is taken between the arms' capsules
    and from each capsule to every box it may not touch, and the capsules' lowest points to the
    worksurface; closer than the margin anywhere is a violation. Also checked: joint limits,
    step limits, and that the targets are reached.
    """
    problems: list[str] = []
    limits = JointLimits()
    m = cfg.safety_margin_m
    step = np.array(cfg.step_limits())
    for task in tasks:
        X = paths[task.geometry.arm]
        for q in X:
            bad = limits.violations(q, tol=1e-6)
            if bad:
                problems.append(f"{task.geometry.arm} outside joint limits: {bad[0]}")
        if np.any(np.abs(np.diff(X, axis=0)) > step + 1e-9):
            problems.append(f"{task.geometry.arm} exceeds the step limit between waypoints")
        if task.target is not None:
            dp, dr = pose_error(task.geometry.T_world_rcm @ fk(X[-1], task.geometry.arm), task.target)
            if dp > cfg.position_tol_m * 1.01 or np.degrees(dr) > cfg.rotation_tol_deg * 1.01:
                problems.append(f"{task.geometry.arm} misses its target by {dp * 1e3:.2f} mm, {np.degrees(dr):.2f} deg")
    statics = {b.name: fcl.CollisionObject(fcl.Box(*(2 * b.half)), fcl.Transform(b.R, b.centre)) for b in boxes}
    T = len(paths[tasks[0].geometry.arm])
    for i in range(T - 1):
        problems += _check_interval(tasks, paths, i, boxes, statics, m)
    return sorted(set(problems))


RESOLUTION_M = 0.00005  # sub-steps are split until the bodies move less than this over one


class _IntervalCheck:
    """The capsules of the arms along one waypoint interval, at fractions t in [0, 1] (cached),
    and the distances of the pairs to check, from fcl (an independent library)."""

    def __init__(self, tasks: list[ArmTask], paths: dict[str, Array], i: int, statics: dict) -> None:  # type: ignore[type-arg]
        self.tasks, self.paths, self.i, self.statics = tasks, paths, i, statics
        self.cache: dict[float, list[list[Capsule]]] = {}
        self.req = fcl.DistanceRequest()

    def at(self, t: float) -> list[list[Capsule]]:
        if t not in self.cache:
            i = self.i
            self.cache[t] = [
                _caps(task, (p := self.paths[task.geometry.arm])[i] + t * (p[i + 1] - p[i])) for task in self.tasks
            ]
        return self.cache[t]

    def moved(self, k: int, c: int, t0: float, t1: float) -> float:
        a, b = self.at(t0)[k][c], self.at(t1)[k][c]
        return 2.0 * max(float(np.linalg.norm(a.a - b.a)), float(np.linalg.norm(a.b - b.b)))

    def dist(self, kind: tuple, t: float) -> float:  # type: ignore[type-arg]
        cs = self.at(t)
        if kind[0] == "surface":
            c = cs[kind[1]][kind[2]]
            return float(min(c.a[2], c.b[2]) - c.radius)
        if kind[0] == "box":
            capsule = _fcl(cs[kind[1]][kind[2]], 0.0)
            return float(fcl.distance(capsule, self.statics[kind[3]], self.req, fcl.DistanceResult()))
        pair = _fcl(cs[0][kind[1]], 0.0), _fcl(cs[1][kind[2]], 0.0)
        return float(fcl.distance(*pair, self.req, fcl.DistanceResult()))

    def motion(self, kind: tuple, t0: float, t1: float) -> float:  # type: ignore[type-arg]
        if kind[0] == "arms":
            return self.moved(0, kind[1], t0, t1) + self.moved(1, kind[2], t0, t1)
        return self.moved(kind[1], kind[2], t0, t1)

    def label(self, kind: tuple) -> str:  # type: ignore[type-arg]
        cs = self.at(0.0)
        if kind[0] == "surface":
            return f"{cs[kind[1]][kind[2]].name} within the margin of the worksurface"
        if kind[0] == "box":
            return f"{cs[kind[1]][kind[2]].name} within the margin of {kind[3]}"
        return f"{cs[0][kind[1]].name} within the margin of {cs[1][kind[2]].name}"

    def violated(self, kind: tuple, m: float) -> bool:  # type: ignore[type-arg]
        """Conservative bisection of one pair over the interval (see :func:`_check_interval`)."""
        grid = np.linspace(0.0, 1.0, 9)
        stack = list(zip(grid[:-1], grid[1:]))
        ends: dict[float, float] = {}
        while stack:
            t0, t1 = stack.pop()
            for t in (t0, t1):
                if t not in ends:
                    ends[t] = self.dist(kind, t)
                if ends[t] < m:
                    return True
            mv = self.motion(kind, t0, t1)
            if min(ends[t0], ends[t1]) - 0.5 * mv >= m or mv < RESOLUTION_M:
                continue
            tm = 0.5 * (t0 + t1)
            stack += [(t0, tm), (tm, t1)]
        return False


def _check_interval(
    tasks: list[ArmTask],
    paths: dict[str, Array],
    i: int,
    boxes: list[Box],
    statics: dict,
    m: float,  # type: ignore[type-arg]
) -> list[str]:
    """Violations within waypoint interval i, found by conservative bisection per pair.

    Over a sub-step [t0, t1] a pair cannot come closer than min(d(t0), d(t1)) less half the
    motion of the two bodies (their capsule ends' chords, doubled for the bend of joint-space
    motion). A pair clear of the margin by that much is done; one already inside it at a
    sub-step is a violation; otherwise the sub-step is halved, down to RESOLUTION_M of motion.
    """
    check = _IntervalCheck(tasks, paths, i, statics)
    kinds: list[tuple] = []  # type: ignore[type-arg]
    for k, task in enumerate(tasks):
        for c in range(4):
            kinds.append(("surface", k, c))
            kinds += [("box", k, c, b.name) for b in boxes if b.name not in task.ignore]
    if len(tasks) == 2:
        kinds += [("arms", c0, c1) for c0 in range(4) for c1 in range(4)]
    out = []
    for kind in kinds:
        if kind[0] == "box" and not any(
            _near_box(check.at(t)[kind[1]][kind[2]], next(b for b in boxes if b.name == kind[3]), m + 0.02)
            for t in (0.0, 0.5, 1.0)
        ):
            continue
        if check.violated(kind, m):
            out.append(f"{check.label(kind)} (interval {i})")
    return out


def _near_box(c: Capsule, b: Box, m: float) -> bool:
    """Cheap test: the capsule's bounding sphere comes within the margin of the box's."""
    mid = 0.5 * (c.a + c.b)
    r = 0.5 * float(np.linalg.norm(c.b - c.a)) + c.radius
    return bool(np.linalg.norm(mid - b.centre) - r - float(np.linalg.norm(b.half)) < m + 1e-4)


def _apart(c0: Capsule, c1: Capsule, m: float) -> bool:
    """Cheap test: the capsules' bounding spheres are more than the margin apart."""
    r0 = 0.5 * float(np.linalg.norm(c0.b - c0.a)) + c0.radius
    r1 = 0.5 * float(np.linalg.norm(c1.b - c1.a)) + c1.radius
    return bool(np.linalg.norm(0.5 * (c0.a + c0.b) - 0.5 * (c1.a + c1.b)) - r0 - r1 > m + 1e-4)


def run(seed: int = 0, n: int = 200) -> dict[str, object]:
    cv2.setNumThreads(1)
    cfg = PlanningConfig()
    out: dict[str, object] = {"seed": seed, "problems": n}
    suite = []
    k = 0
    while len(suite) < n:
        kind = KINDS[len(suite) % len(KINDS)]
        p = make_problem(kind, seed * 100000 + k)
        k += 1
        if p is not None and goals_apart(p[0], cfg):
            suite.append((kind, *p))
    for mode in ("centralized", "decentralized"):
        say(f"planning {n} problems, {mode}")
        ms, its, clear = [], [], []
        ok = violations = 0
        failures: dict[str, int] = {}
        by_kind: dict[str, list[int]] = {kk: [0, 0] for kk in KINDS}
        for idx, (kind, tasks, boxes) in enumerate(suite):
            t0 = time.perf_counter()
            result = plan(tasks, boxes, cfg, CAMERA, mode=mode)  # type: ignore[arg-type]
            ms.append((time.perf_counter() - t0) * 1e3)
            by_kind[kind][1] += 1
            if result.ok:
                ok += 1
                by_kind[kind][0] += 1
                its.append(result.iterations)
                clear.append(result.min_clearance_m)
                if independent_check(tasks, result.paths, boxes, cfg):
                    violations += 1
            else:
                key = result.status + ": " + result.reason.split(" (")[0].split(":")[0]
                failures[key] = failures.get(key, 0) + 1
            if (idx + 1) % 50 == 0:
                say(f"  {idx + 1}/{n}")
        figures = {
            "success_rate": ok / n,
            "violations": violations,
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "iterations_median": float(np.median(its)) if its else float("nan"),
            "min_clearance_m": float(np.min(clear)) if clear else float("nan"),
            "by_kind": {kk: v[0] / v[1] if v[1] else float("nan") for kk, v in by_kind.items()},
            "failures": failures,
        }
        if mode == "centralized":
            out.update(figures)
        else:
            out["decentralized"] = figures
    return out


def goals_apart(tasks: list[ArmTask], cfg: PlanningConfig) -> bool:
    """The two goal configurations keep the margin (checked with fcl), else the problem has no answer."""
    goals = []
    for task in tasks:
        from autonomy.planning.planner import goal_joints

        q, _ = goal_joints(task, JointLimits())
        if q is None:
            return False
        goals.append([_fcl(c, 0.0) for c in _caps(task, q)])
    req, best = fcl.DistanceRequest(), np.inf
    for a in goals[0]:
        for b in goals[1]:
            res = fcl.DistanceResult()
            best = min(best, fcl.distance(a, b, req, res))
    return bool(best > cfg.safety_margin_m + 5e-4)


def report(r: dict[str, object]) -> str:
    lines = [f"planning benchmark: {r['problems']} two-arm problems ({', '.join(KINDS)}), seed {r['seed']}"]
    d = r["decentralized"]
    assert isinstance(d, dict)
    rows = [
        ("success rate", "success_rate", "{:.3f}"),
        ("violations (independent fcl check)", "violations", "{:d}"),
        ("median ms per replan (one core)", "median_ms", "{:.1f}"),
        ("p95 ms per replan", "p95_ms", "{:.1f}"),
        ("SCO iterations, median", "iterations_median", "{:.0f}"),
        ("min clearance [mm]", "min_clearance_m", "{:.2f}"),
    ]
    lines.append(f"  {'':<38}{'centralized':>14}{'decentralized':>15}   target")
    for name, key, fmt in rows:
        a, b = r[key], d[key]
        if key == "min_clearance_m":
            a, b = float(a) * 1e3, float(b) * 1e3  # type: ignore[arg-type]
        t = TARGETS.get(key)
        target = "" if t is None else f"{'>=' if key == 'success_rate' else '<='} {t:g}"
        lines.append(f"  {name:<38}{fmt.format(a):>14}{fmt.format(b):>15}   {target}")
    kinds = r["by_kind"]
    assert isinstance(kinds, dict)
    lines.append("  success by kind (centralized): " + ", ".join(f"{k} {v:.2f}" for k, v in kinds.items()))
    if r["failures"]:
        lines.append(f"  centralized failures: {r['failures']}")
    if d["failures"]:
        lines.append(f"  decentralized failures: {d['failures']}")
    lines.append("  (the paper's trajopt took about 2 s per replan; cuRobo 31 ms median on a GPU)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench planning", __doc__)
    p.add_argument("--n", type=int, default=200, help="number of problems (default 200)")
    p.add_argument("--held-out", type=int, default=100, help="held-out problems, seed 10,000 (default 100; 0: none)")
    a = p.parse_args(argv)
    if a.n < 1 or a.held_out < 0:
        p.error("--n must be at least 1 and --held-out at least 0")
    t0 = time.time()
    text, res = with_held_out(run, report, a.seed, a.n, a.held_out, "planning benchmark:")
    return finish(text, res, a.json, t0)


if __name__ == "__main__":
    raise SystemExit(main())
