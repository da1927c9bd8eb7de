"""Halves of a plan for both arms: one arm's half is safe only while the other arm moves as
planned beside it. When the other's half does not run (it wound by the surface, it waits at
the receptacle's edge for the token, its kept path was dropped), the half left alone is
planned again at once, around that arm standing where it is (issue 24: a lone half ran into
the standing arm's wrist, 3.8 mm deep)."""

from __future__ import annotations

from autonomy.execution.arm_task import Move
from autonomy.execution.kept import wanders
from autonomy.execution.look import Look
from autonomy.execution.requests import Joints, PlanRequests
from autonomy.execution.slots import ArmSlot, KeptPath
from autonomy.execution.steps import receptacle_edge
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide
from autonomy.planning.collision import Box
from autonomy.scene import Receptacle


def planned_with(
    fresh: dict[ArmSide, Array], reused: dict[ArmSide, KeptPath], coplanned: bool
) -> dict[ArmSide, set[ArmSide]]:
    """For each path about to run, the other arms it was planned to move beside: the arms
    planned together with it (and the kept paths it was planned around, when ``coplanned``),
    or for a kept path, the other halves of the same plan for both arms."""
    out: dict[ArmSide, set[ArmSide]] = {}
    for arm in fresh:
        out[arm] = (set(fresh) | (set(reused) if coplanned else set())) - {arm}
    for arm, kept in reused.items():
        out[arm] = {o for o, k in reused.items() if o != arm and kept.plan != 0 and k.plan == kept.plan}
    return out


def at_edge(slot: ArmSlot, move: Move, path: Array, receptacle: Receptacle, hold_back_m: float) -> bool:
    """An arm that must stop short of the receptacle and is at its edge already: it waits there
    for the token and does not move this cycle."""
    if not move.short_of_receptacle:
        return False
    return receptacle_edge(path, slot.name, slot.est.T_world_rcm, receptacle, hold_back_m) <= 0.0


def wait_at_edge(
    slots: dict[ArmSide, ArmSlot],
    planned: dict[ArmSide, Array],
    moves: dict[ArmSide, Move],
    reused: dict[ArmSide, KeptPath],
    fresh: set[ArmSide],
    receptacle: Receptacle,
    hold_back_m: float,
    among: set[ArmSide] | None = None,
) -> None:
    """Take the arms at the receptacle's edge (of ``among``, or all) out of ``planned``: they
    wait there for the token, their paths kept (a fresh one counted as a plan made)."""
    for arm in [a for a in planned if among is None or a in among]:
        if at_edge(slots[arm], moves[arm], planned[arm], receptacle, hold_back_m):
            approved = arm in reused and reused[arm].approved
            slots[arm].kept[moves[arm].stage] = KeptPath(moves[arm].target, planned.pop(arm), approved)
            reused.pop(arm, None)
            if arm in fresh:
                slots[arm].count_plan()


def replan_alone(
    requests: PlanRequests,
    slot: ArmSlot,
    move: Move,
    look: Look,
    obstacles: list[Box],
    q_true: Joints,
    q_enc: Joints,
) -> Array | None:
    """The arm's move planned alone, every other arm an obstacle where it stands; None when
    that fails or winds by the surface (one more plan failure, counted by the caller)."""
    result = requests.plan([slot.name], {slot.name: move}, look, obstacles, q_true, q_enc)
    if not result.ok:
        return None
    path = result.paths[slot.name]
    return None if wanders(requests, slot, move.stage, path) else path
