"""Step arithmetic on joint paths: tip travel, cutting a plan at a length, how far one step
goes (the paper's 2.5 cm, or as far as the predicted error allows), encoder commands for a
step, and the tests a plan must pass before it runs (joint limits, winding, the receptacle).

Paths are (N, 6) arrays of estimated true joints; travel is measured along the tip, chord per
waypoint [m]; a fractional waypoint index ``s`` is linear in joint space between waypoints.
"""

from __future__ import annotations

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.estimation import Estimator
from autonomy.execution.arm_task import Move
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide, JointLimits, tip_positions
from autonomy.scene import Receptacle


def tip_travel(path: Array, arm: ArmSide, T_world_rcm: Array) -> Array:
    """Cumulative tip travel along a joint path (chord per waypoint) [m], starting at 0."""
    tips = tip_positions(path, arm, T_world_rcm)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tips, axis=0), axis=1))])


def index_at_travel(path: Array, arm: ArmSide, T_world_rcm: Array, length_m: float) -> float:
    """Where along a joint path (fractional waypoint index) the tip has travelled ``length_m`` [m]."""
    travelled = tip_travel(path, arm, T_world_rcm)
    if travelled[-1] <= length_m:
        return float(len(path) - 1)
    k = int(np.searchsorted(travelled, length_m))
    return k - 1 + (length_m - travelled[k - 1]) / max(travelled[k] - travelled[k - 1], 1e-12)


def cut_at(path: Array, s: float) -> Array:
    """The path up to fractional waypoint index s (linear in joint space between waypoints)."""
    k = int(np.floor(s))
    if k >= len(path) - 1:
        return path
    f = s - k
    return path[: k + 1] if f <= 1e-12 else np.vstack([path[: k + 1], path[k] + f * (path[k + 1] - path[k])])


def truncate(path: Array, arm: ArmSide, T_world_rcm: Array, max_step_m: float) -> Array:
    """The start of a joint path up to ``max_step_m`` of tip travel (chord per waypoint) [m]."""
    return cut_at(path, index_at_travel(path, arm, T_world_rcm, max_step_m))


def step_length(path: Array, est: Estimator, commands: Array, cfg: ExecutionConfig, t: float, tol_m: float) -> float:
    """How far to travel along the plan before looking again [m].

    ``fixed``: ``max_step_m`` (the paper: 2.5 cm). ``uncertainty``: as far as the estimator
    predicts its error stays under ``step_sigma_m`` or a third of the move's tolerance,
    whichever is larger (a move to the receptacle need not be as exact as a move onto a
    fragment), at least ``min_step_m`` and at most ``max_step_m``.
    """
    if cfg.step_policy == "fixed":
        return cfg.max_step_m
    travelled = tip_travel(path, est.arm, est.T_world_rcm)
    allowed = cfg.min_step_m
    sigma_max = max(cfg.step_sigma_m, tol_m / 3.0)
    for k in range(1, len(path)):
        if est.sigma_m(commands[k - 1], t) > sigma_max:
            break
        allowed = max(allowed, float(travelled[k]))
    return min(allowed, cfg.max_step_m)


def step_cuts(
    planned: dict[ArmSide, Array],
    ests: dict[ArmSide, Estimator],
    commands: dict[ArmSide, Array],
    moves: dict[ArmSide, Move],
    cfg: ExecutionConfig,
    t: float,
    receptacle: Receptacle,
) -> dict[ArmSide, float]:
    """Where each arm's step ends along its plan (fractional waypoint index): one step's length
    (:func:`step_length`), and for a move that must stop short of the receptacle (waiting for
    the token) no nearer than ``hold_back_m`` to it."""
    cuts = {}
    for arm, path in planned.items():
        est = ests[arm]
        length = step_length(path, est, commands[arm], cfg, t, moves[arm].tol_m)
        cuts[arm] = index_at_travel(path, arm, est.T_world_rcm, length)
        if moves[arm].short_of_receptacle:
            edge = receptacle_edge(path, arm, est.T_world_rcm, receptacle, cfg.hold_back_m)
            cuts[arm] = min(cuts[arm], edge)
    return cuts


def encoder_commands(est: Estimator, waypoints: Array, q_enc: Array) -> Array:
    """Encoder commands for joint waypoints in estimated joints, each seeded by the one before,
    so that an inverse through IK stays on the branch the arm is on."""
    out, seed = [], q_enc
    for qt in waypoints:
        seed = est.command_for(qt, seed)
        out.append(seed)
    return np.array(out)


def step_commands(path: Array, step: Array, commands: Array, est: Estimator, q_enc: Array) -> Array:
    """Encoder commands for a step cut from ``path``: the plan's own (``commands``, one per
    waypoint after the start) for its whole waypoints, a new one only for a cut end."""
    n = len(step) - 1  # waypoints after the start
    if np.array_equal(step[-1], path[n]):
        return commands[:n]
    seed = commands[n - 2] if n >= 2 else q_enc
    return np.vstack([commands[: n - 1], est.command_for(step[-1], seed)])


def beyond_limits(commands: Array) -> Array:
    """How far encoder commands (N, 6) go beyond the joint limits, per joint (0 where within)."""
    lim = JointLimits()
    return np.maximum(np.maximum(lim.lo() - commands, commands - lim.hi()).max(axis=0), 0.0)


def winds(path: Array, arm: ArmSide, T_world_rcm: Array, factor: float, slack_m: float) -> bool:
    """Whether a plan's tip travels more than ``factor`` times the straight distance plus ``slack_m``."""
    tips = tip_positions(path, arm, T_world_rcm)
    travel = float(np.linalg.norm(np.diff(tips, axis=0), axis=1).sum())
    return travel > factor * float(np.linalg.norm(tips[-1] - tips[0])) + slack_m


def receptacle_edge(path: Array, arm: ArmSide, T_world_rcm: Array, receptacle: Receptacle, hold_back_m: float) -> float:
    """Where along a path (fractional waypoint index) the tip comes within ``hold_back_m`` of
    the receptacle's outline (walls included), seen from above; the path's end if it never does."""
    tips = tip_positions(path, arm, T_world_rcm)
    inside = receptacle.contains(tips, receptacle.wall_thickness + hold_back_m)
    if not inside.any():
        return float(len(path) - 1)
    return float(max(int(np.argmax(inside)) - 1, 0))
