"""Kept paths: a path planned in an earlier cycle that runs now without planning again.

Two kinds are kept (with ``Overlap``): the rest of a plan whose step was cut, and the moves
after this one, planned ahead from where this one ends while the arm moves (the descent after
the approach; the carry and home after the lift). A plan a person approved while the arm was
held is kept too, in either schedule. A kept path runs only when the arm is where it begins,
within ``reuse_tol_m`` and ``reuse_tol_deg``, its waypoints keep the joint limits, and it still
keeps every clearance from what the cameras see now: better estimates need fewer plans.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from autonomy.execution.arm_task import Move
from autonomy.execution.look import Look
from autonomy.execution.requests import Joints, PlanRequests
from autonomy.execution.slots import ArmSlot, KeptPath
from autonomy.execution.steps import winds
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import ArmSide, fk
from autonomy.planning.collision import Box
from autonomy.planning.problem import Problem
from autonomy.planning.task import ArmTask

NEAR_SURFACE_STAGES = ("descend", "lift")  # short moves by the surface, where a winding plan is not run


def wanders(requests: PlanRequests, slot: ArmSlot, stage: str, path: Array) -> bool:
    """A short move by the surface that wanders off is a poor local optimum, where the error
    model is least sure and the jaws are nearest the surface: it is not run."""
    cfg = requests.cfg
    return stage in NEAR_SURFACE_STAGES and winds(
        path, slot.name, slot.est.T_world_rcm, cfg.detour_factor, cfg.detour_slack_m
    )


def reusable(
    requests: PlanRequests,
    slot: ArmSlot,
    move: Move,
    q_true: Joints,
    q_enc: Joints,
    look: Look,
    obstacles: list[Box],
) -> KeptPath | None:
    """The path kept for this move, from where the arm is now, when it may still run (see the
    module docstring); one that may not is dropped."""
    entry = slot.kept.get(move.stage)
    if entry is None:
        return None
    cfg, arm = requests.cfg, slot.name
    est, q_now = slot.est, q_true[arm]
    path = entry.path
    ok = len(path) >= 2 and np.allclose(entry.target, move.target, atol=1e-9)
    if ok:
        dp, dr = pose_error(est.T_world_rcm @ fk(q_now, arm), est.T_world_rcm @ fk(path[0], arm))
        ok = dp <= cfg.reuse_tol_m and dr <= np.deg2rad(cfg.reuse_tol_deg)
    if ok:
        path = np.vstack([q_now[None], path[1:]])
        limits = requests.limits(slot, q_now, q_enc[arm])
        ok = not any(limits.violations(q, tol=1e-6) for q in path[1:])
    if ok:
        task = ArmTask(slot.geometry(), q_now, move.target, ignore=requests.ignore(look, move, arm), limits=limits)
        settings = replace(requests.settings(q_enc), waypoints=len(path))
        ok = Problem([task], obstacles, settings, [path], requests.camera_position).clearance([path])[1] >= 0.0
    if not ok:
        del slot.kept[move.stage]
        return None
    return KeptPath(
        entry.target, path, entry.approved, entry.plan
    )  # kept until it runs: a step held back may run at the next look


def runnable(
    requests: PlanRequests,
    moves: dict[ArmSide, Move],
    q_true: Joints,
    q_enc: Joints,
    look: Look,
    obstacles: list[Box],
    keeps_paths: bool,
) -> dict[ArmSide, KeptPath]:
    """The kept paths that may run now, for the arms' moves (only those a person approved when
    the schedule keeps no paths of its own)."""
    out = {}
    for arm, move in moves.items():
        slot = requests.slots[arm]
        if keeps_paths or move.stage in slot.kept:
            kept = reusable(requests, slot, move, q_true, q_enc, look, obstacles)
            if kept is not None:
                out[arm] = kept
    return out


def plan_ahead(
    requests: PlanRequests,
    slot: ArmSlot,
    then: Move,
    start: Array,
    look: Look,
    obstacles: list[Box],
    q_true: Joints,
    q_enc: Joints,
) -> None:
    """Plan the moves after this one from where this one ends, while the arm moves, and keep
    them for when the arm arrives (the other arm an obstacle where it stands now). They are
    part of this look's plan: a plan counts once however many moves it covers."""
    arm = slot.name
    limits = requests.limits(slot, q_true[arm], q_enc[arm])
    if limits.violations(start, tol=1e-6):
        return
    task = ArmTask(slot.geometry(), start, then.target, ignore=requests.ignore(look, then, arm), limits=limits)
    others = [requests.task(other, look, None, q_true[o], q_enc[o]) for o, other in requests.slots.items() if o != arm]
    result = requests.run([arm], [task, *others], obstacles, q_enc)
    if not result.ok:
        return
    path = result.paths[arm]
    if wanders(requests, slot, then.stage, path):
        return
    slot.kept[then.stage] = KeptPath(then.target, path)
    if then.then is not None:  # and the move after that (the carry, then home), from the same look
        plan_ahead(requests, slot, then.then, path[-1], look, obstacles, q_true, q_enc)


def keep_rest(
    slots: dict[ArmSide, ArmSlot],
    planned: dict[ArmSide, Array],
    steps: dict[ArmSide, Array],
    cuts: dict[ArmSide, float],
    moves: dict[ArmSide, Move],
    reused: dict[ArmSide, KeptPath],
    keeps_paths: bool,
) -> None:
    """After a step is cut from each plan: keep the rest for the next look to continue (with
    ``keeps_paths``); otherwise a kept path (one a person approved) is used up once it runs."""
    for arm, path in planned.items():
        stage, kept = moves[arm].stage, slots[arm].kept
        k = int(np.floor(cuts[arm]))
        if keeps_paths and k < len(path) - 1:
            approved = arm in reused and reused[arm].approved
            kept[stage] = KeptPath(moves[arm].target, np.vstack([steps[arm][-1:], path[k + 1 :]]), approved)
        else:
            kept.pop(stage, None)
