"""Plan collision-free motions for one or two arms: centralized (12 DOF at once) or decentralized.

Centralized, as in the paper: both arms' waypoints are optimised together. Decentralized: each
arm is planned alone, treating the other's current plan as a moving obstacle (the left arm
against the right's straight-line plan, then the right against the left's result), for the
comparison the paper discusses. Every plan that comes back ``ok`` keeps the safety margin along
its whole motion: its last evaluation sub-samples every interval and reduces each distance by
the motion bound to the neighbouring samples (see ``problem``).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from autonomy.config import PlanningConfig
from autonomy.geometry import Array, invert
from autonomy.kinematics import ArmSide, JointLimits, fk, ik
from autonomy.planning.collision import Box
from autonomy.planning.problem import COLLISION_SCALE, Problem
from autonomy.planning.sco import holds, optimise
from autonomy.planning.task import ArmTask, Linearization

Mode = Literal["centralized", "decentralized"]
SEED_STEP_SHARE = 0.98  # seeds keep inside the QP's step bounds (99% of the limit), so they are feasible


@dataclass
class Plan:
    """The result of planning: waypoints per arm (T, 6) when ok, else the reason it failed.

    status: "ok"; "unreachable" (a target outside the workspace or the joint limits: no plan
    can exist); "invalid" (bad input); "failed" (the optimiser found no plan that holds);
    "timeout" (no plan within the planning budget: never a partial one).
    """

    status: str
    reason: str = ""
    paths: dict[ArmSide, Array] = field(default_factory=dict)
    iterations: int = 0
    qp_solves: int = 0
    compute_s: float = 0.0
    min_clearance_m: float = float("nan")
    mode: Mode = "centralized"
    inside: tuple[ArmSide, str, float] | None = None  # unreachable: the arm whose goal is inside what, how deep [m]
    camera_cone_deg: float = float("nan")  # the camera-facing cone the plan keeps (the fallback's, if it took that)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def goal_joints(task: ArmTask, limits: JointLimits) -> tuple[Array | None, str]:
    """The IK solution for a task's target nearest its start, or why there is none."""
    assert task.target is not None
    T_rcm = invert(task.geometry.T_world_rcm) @ task.target
    if task.position_only:
        start = fk(task.q_start, task.geometry.arm)
        T_rcm = T_rcm.copy()
        T_rcm[:3, :3] = start[:3, :3]
    res = ik(T_rcm, task.geometry.arm, limits, task.q_start)
    return res.q, res.reason


def straight_line(q0: Array, q1: Array, n: int) -> Array:
    return q0 + np.linspace(0.0, 1.0, n)[:, None] * (q1 - q0)


def plan(
    tasks: list[ArmTask],
    obstacles: list[Box],
    cfg: PlanningConfig,
    camera_position: Array,
    mode: Mode = "centralized",
    limits: JointLimits | None = None,
) -> Plan:
    """Plan the tasks (one or two arms; at most one of them given as a fixed path).

    A plan the optimiser cannot make within the camera-facing cone is tried once more with the
    wider ``camera_fallback_deg``: the jaw marks may then turn past edge-on mid-motion (a watch
    loses sight of them there), never at the ends, where the arm is seen at rest. Every other
    constraint is the same; a failure of both is reported as the first one's."""
    t0 = time.perf_counter()
    first = _plan_within(tasks, obstacles, cfg, camera_position, mode, limits)
    first.camera_cone_deg = cfg.camera_cone_deg
    wider = cfg.camera_fallback_deg
    if first.status != "failed" or wider <= cfg.camera_cone_deg:
        first.compute_s = time.perf_counter() - t0
        return first
    second = _plan_within(tasks, obstacles, replace(cfg, camera_cone_deg=wider), camera_position, mode, limits)
    second.camera_cone_deg = wider
    out = second if second.ok else first
    out.iterations, out.qp_solves = first.iterations + second.iterations, first.qp_solves + second.qp_solves
    out.compute_s = time.perf_counter() - t0
    return out


def _plan_within(
    tasks: list[ArmTask],
    obstacles: list[Box],
    cfg: PlanningConfig,
    camera_position: Array,
    mode: Mode,
    limits: JointLimits | None,
) -> Plan:
    """One attempt at ``plan`` within ``cfg.camera_cone_deg``."""
    t0 = time.perf_counter()
    limits = limits or JointLimits()
    if not 1 <= len(tasks) <= 2:
        return Plan("invalid", f"plan one or two arms, not {len(tasks)}", mode=mode)
    if len({t.geometry.arm for t in tasks}) != len(tasks):
        return Plan("invalid", "each arm may appear once", mode=mode)
    goals: list[Array] = []
    for task in tasks:
        bad = task.limits_or(limits).violations(task.q_start, tol=1e-6) if task.planned else []
        if bad:
            return Plan(
                "invalid", f"{task.geometry.arm} arm starts outside its joint limits: {'; '.join(bad)}", mode=mode
            )
        if task.planned:
            if task.target is None:
                goals.append(task.q_start)
                continue
            q, why = goal_joints(task, task.limits_or(limits))
            if q is None:
                return Plan("unreachable", f"{task.geometry.arm} arm: {why}", mode=mode)
            goals.append(q)
        else:
            assert task.path is not None
            goals.append(task.path[-1])
    # Enough waypoints that the straight line keeps (a little inside) the step limits.
    step = np.array(cfg.step_limits(SEED_STEP_SHARE))
    need = max(int(np.ceil(np.max(np.abs(g - t.q_start) / step))) + 1 for g, t in zip(goals, tasks))
    fixed = [t.path for t in tasks if not t.planned]
    if fixed and need > len(fixed[0]) and np.ptp(fixed[0], axis=0).max() == 0.0:  # type: ignore[arg-type]
        # An arm that stands still is the same obstacle at any number of waypoints.
        tasks = [t if t.planned else replace(t, path=np.repeat(t.path[:1], need, 0)) for t in tasks]  # type: ignore[index]
        fixed = [t.path for t in tasks if not t.planned]
    T = max(cfg.waypoints, need) if not fixed else len(fixed[0])  # type: ignore[arg-type]
    if fixed and need > T:
        return Plan("invalid", f"the move needs {need} waypoints but the fixed path has {T}", mode=mode)
    cfg = replace(cfg, waypoints=T)
    initial = [straight_line(t.q_start, g, T) if t.planned else t.path for t, g in zip(tasks, goals)]
    if mode == "centralized" or len(tasks) == 1 or fixed:
        out = _optimise(tasks, obstacles, cfg, camera_position, initial, limits)  # type: ignore[arg-type]
    else:
        # Left arm against the right's current (straight) plan, then the right against the left's result.
        first = _optimise(
            [tasks[0], replace(tasks[1], target=None, path=initial[1])],
            obstacles,
            cfg,
            camera_position,
            initial,  # type: ignore[arg-type]
            limits,
        )
        if not first.ok:
            first.mode = mode
            first.compute_s = time.perf_counter() - t0
            return first
        left_path = first.paths[tasks[0].geometry.arm]
        second = _optimise(
            [replace(tasks[0], target=None, path=left_path), tasks[1]],
            obstacles,
            cfg,
            camera_position,
            [left_path, initial[1]],  # type: ignore[list-item]
            limits,
        )
        second.iterations += first.iterations
        second.qp_solves += first.qp_solves
        out = second
    out.mode = mode
    out.compute_s = time.perf_counter() - t0
    return out


def _optimise(
    tasks: list[ArmTask],
    obstacles: list[Box],
    cfg: PlanningConfig,
    camera_position: Array,
    initial: list[Array],
    limits: JointLimits,
) -> Plan:
    problem = Problem(tasks, obstacles, cfg, initial, camera_position)
    conflict = problem.goal_conflict()
    if conflict is not None:
        return Plan(
            "unreachable",
            f"the targets put the arms {conflict * 1e3:.2f} mm apart, inside the {cfg.arm_margin_m * 1e3:.1f} mm margin",
        )
    inside = problem.goal_penetration()
    if inside is not None:
        k, depth, what = inside
        arm = tasks[k].geometry.arm
        why = f"{arm} arm: the target is {depth * 1e3:.1f} mm inside the {what}"
        return Plan("unreachable", why, inside=(arm, what, depth))
    # The straight lines; if they fail, a short optimisation from them (most problems end here);
    # only then the other seeds, and a full optimisation from the best of them.
    seeds = _seeds(tasks, initial, cfg, limits)
    straight = next(seeds)
    lin0 = problem.linearize(straight, model=False)
    if holds(problem, lin0)[0]:
        return _plan(tasks, straight, lin0, 0, 0)
    quick = optimise(problem, straight, limits, lin0, QUICK_ROUNDS, QUICK_ITERATIONS)
    if quick.ok:
        return _plan(tasks, quick.X, quick.final, quick.iterations, quick.qp_solves)
    found = _best_seed(problem, seeds)
    start, lin1, holds_now = found if found is not None else (straight, lin0, False)
    if holds_now:
        return _plan(tasks, start, lin1, quick.iterations, quick.qp_solves)
    res = optimise(problem, start, limits, lin1)
    iterations, solves = quick.iterations + res.iterations, quick.qp_solves + res.qp_solves
    if res.ok:
        return _plan(tasks, res.X, res.final, iterations, solves)
    best = min((quick, res), key=lambda r: r.final.violation())
    paths = {t.geometry.arm: X for t, X in zip(tasks, best.X)}
    return Plan("failed", best.reason, paths, iterations, solves, min_clearance_m=best.final.min_clearance)


QUICK_ROUNDS, QUICK_ITERATIONS = 2, 6  # the budget of the first, short optimisation


def _plan(tasks: list[ArmTask], X: list[Array], lin: Linearization, iterations: int, solves: int) -> Plan:
    paths = {t.geometry.arm: Xa for t, Xa in zip(tasks, X)}
    return Plan("ok", "", paths, iterations, solves, min_clearance_m=lin.min_clearance)


def _via(task: ArmTask, q_goal: Array, T: int, lift: float, cfg: PlanningConfig, limits: JointLimits) -> Array | None:
    """A path through a configuration ``lift`` above the higher of start and goal, midway between them."""
    arm, T_rcm = task.geometry.arm, task.geometry.T_world_rcm
    Ts, Tg = T_rcm @ fk(task.q_start, arm), T_rcm @ fk(q_goal, arm)
    mid = Tg.copy()
    mid[:3, 3] = 0.5 * (Ts[:3, 3] + Tg[:3, 3])
    mid[2, 3] = max(Ts[2, 3], Tg[2, 3]) + lift
    res = ik(invert(T_rcm) @ mid, arm, task.limits_or(limits), 0.5 * (task.q_start + q_goal))
    if not res.ok:
        return None
    assert res.q is not None
    m = T // 2
    path = np.vstack([straight_line(task.q_start, res.q, m + 1), straight_line(res.q, q_goal, T - m)[1:]])
    step = np.array(cfg.step_limits(SEED_STEP_SHARE))
    return path if np.all(np.abs(np.diff(path, axis=0)) <= step + 1e-12) else None


LIFTS = (0.012, 0.03)  # m: via points of the alternative starting paths
MAX_SEEDS = 6  # seeds tried before optimising from the best of them


def _seeds(
    tasks: list[ArmTask], initial: list[Array], cfg: PlanningConfig, limits: JointLimits
) -> Iterator[list[Array]]:
    """Starting paths to try, in order: straight lines, then one or both arms lifted over a via point
    (at different heights, so that crossing arms pass one over the other). Lazy: the via points
    cost an inverse kinematics each and are only made when the straight lines will not do."""
    yield initial
    options: list[list[Array]] = []
    for task, X in zip(tasks, initial):
        alts = [X]
        if task.planned and task.target is not None:
            for lift in LIFTS:
                v = _via(task, X[-1], len(X), lift, cfg, limits)
                if v is not None:
                    alts.append(v)
        options.append(alts)
    if len(options) == 1:
        yield from ([a] for a in options[0][1:])
        return
    combos = [(i, 0) for i in range(1, len(options[0]))] + [(0, j) for j in range(1, len(options[1]))]
    combos += [(i, j) for i in range(1, len(options[0])) for j in range(1, len(options[1])) if i != j]
    yield from ([options[0][i], options[1][j]] for i, j in combos)
    # Take turns: one arm makes its move (straight or lifted) while the other holds, then the other.
    if all(t.planned for t in tasks):
        for first in (0, 1):
            for alt in range(max(len(o) for o in options)):
                turns = []
                for k in (0, 1):
                    X = options[k][min(alt, len(options[k]) - 1)]
                    T = len(X)
                    half = _compress(X, T // 2 + 1)
                    if k == first:
                        turns.append(np.vstack([half, np.repeat(X[-1:], T - len(half), axis=0)]))
                    else:
                        turns.append(np.vstack([np.repeat(X[:1], T - len(half), axis=0), half]))
                if all(_within_steps(Y, cfg) for Y in turns):
                    yield turns


def _compress(X: Array, n: int) -> Array:
    """The same joint-space path resampled to n waypoints."""
    s = np.linspace(0.0, len(X) - 1, n)
    i = np.minimum(s.astype(int), len(X) - 2)
    f = (s - i)[:, None]
    return (1.0 - f) * X[i] + f * X[i + 1]


def _within_steps(X: Array, cfg: PlanningConfig) -> bool:
    step = np.array(cfg.step_limits(SEED_STEP_SHARE))
    return bool(np.all(np.abs(np.diff(X, axis=0)) <= step + 1e-12))


def shortfall(problem: Problem, lin: Linearization) -> float:
    """How far a true evaluation (``model=False``) is from holding, in the QP's scaled units: the
    clearance short of the margin (mm) and the camera rows' shortfall. (``violation`` counts the
    QP's collision rows, which such an evaluation has none of; the targets are met by every seed.)"""
    cam = float(np.maximum(-lin.cam_c, 0.0).sum()) if lin.cam_c.size else 0.0
    return COLLISION_SCALE * max(-lin.clearance_slack - problem.cfg.buffer_m, 0.0) + cam


def _best_seed(problem: Problem, seeds: Iterator[list[Array]]) -> tuple[list[Array], Linearization, bool] | None:
    """The first seed whose constraints all hold, else the one least short of holding
    (with its evaluation, and whether it holds); None when there are no seeds left."""
    best: tuple[list[Array], Linearization] | None = None
    best_v = np.inf
    for tried, X in enumerate(seeds):
        if tried == MAX_SEEDS:
            break
        lin = problem.linearize(X, model=False)
        if holds(problem, lin)[0]:
            return X, lin, True
        v = shortfall(problem, lin)
        if v < best_v:
            best, best_v = (X, lin), v
    return None if best is None else (best[0], best[1], False)
