"""Where the trial's time goes (the paper's Table I): each arm's perception, planning,
movement and waiting, the plans it needed, and the centralized planner's barrier.

Every second of the trial clock is charged to exactly one of the four kinds for each working
arm: an arm still at a cycle's start is charged the look and the planning, then its motion
until it is still, then the wait after it; an arm moving throughout is charged movement.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from autonomy.events import ArmWaited, EventSink, NullSink, StepExecuted
from autonomy.execution.arm_task import Move, Wait
from autonomy.kinematics import ARMS, ArmSide

TimeKind = str  # "perception", "planning", "movement" or "waiting"


@dataclass
class ArmAccount:
    """Where one arm's trial time went [s], as the paper's Table I splits it, and its plans."""

    perception: float = 0.0
    planning: float = 0.0
    movement: float = 0.0
    waiting: float = 0.0
    plans: int = 0
    steps: int = 0
    waits: dict[str, float] = field(default_factory=dict)  # the waiting [s] by what it waited for

    def add(self, kind: TimeKind, seconds: float) -> None:
        setattr(self, kind, getattr(self, kind) + seconds)


@dataclass
class ExecutionSummary:
    """How execution ended, and its accounting."""

    reason: str  # "clear", "halted" (done, but a person kept an arm halted), "time limit", "stalled", "stopped"
    cycles: int
    accounts: dict[ArmSide, ArmAccount]
    t_end: float
    looks: int = 0
    plan_compute_s: list[float] = field(default_factory=list)


@dataclass(frozen=True)
class CycleTimes:
    """The instants of one cycle [s]: its start, the look's results in, planning begun and
    ended, and the cycle's end (after the wait)."""

    start: float
    sensed: float
    plan_start: float
    planned: float
    end: float


def charge_cycle(
    slots: dict, ready: set, intents: dict, acted: set, travel: dict, t: CycleTimes, sink: EventSink
) -> None:
    """Split one cycle's time per working arm into perception, planning, movement and waiting
    (and each arm's attempt under way), and report the steps that ran.

    ``slots``: each arm's :class:`~autonomy.execution.slots.ArmSlot`; ``ready``: the arms that
    were still at the start; ``acted``: those that stepped or worked their jaws; ``travel``:
    tip travel of each step [m]."""
    for arm, slot in slots.items():
        acc, machine = slot.account, slot.machine
        if acc is None or machine is None:
            continue
        it = intents.get(arm)
        attempt = machine.attempt
        until = min(slot.busy_until if slot.busy_until is not None else t.start, t.end)
        parts: dict[str, float]
        waits: dict[str, float] = {}  # the waiting, by what it waited for
        if arm not in ready:
            parts = {"movement": max(until - t.start, 0.0)}
            waits = {"cycle end": t.end - max(until, t.start)}  # still, until the cycle ends
        elif arm in acted:
            parts = {
                "perception": t.sensed - t.start,
                "planning": t.planned - t.plan_start,
                "movement": max(until - t.planned, 0.0),
            }
            waits = {"planner": t.plan_start - t.sensed, "cycle end": t.end - max(until, t.planned)}
            acc.steps += 1
            if isinstance(it, Move) and arm in travel:
                end = slot.busy_until if slot.busy_until is not None else t.planned
                duration = max(end - t.planned, 0.0)
                sink.emit(StepExecuted(t.end, arm, it.stage, travel[arm], duration, t.planned))
        elif isinstance(it, Wait) or it is None:
            parts = {}
            waits = {it.reason if isinstance(it, Wait) else "nothing to do": t.end - t.start}
        else:  # wanted to move but got no plan this cycle, or its step would have come near the moving arm
            parts = {
                "perception": t.sensed - t.start,
                "planning": t.planned - t.plan_start,
            }
            waits = {"other arm in the way" if slot.blocked else "no plan": t.end - t.planned}
            if slot.blocked and t.end > t.planned:
                sink.emit(ArmWaited(t.end, arm, t.end - t.planned, "other arm in the way"))
        parts["waiting"] = sum(waits.values())  # one sum, as the accounts always added it
        for kind, sec in parts.items():
            acc.add(kind, sec)
            if attempt is not None:
                setattr(attempt, f"{kind}_s", getattr(attempt, f"{kind}_s") + sec)
        for why, sec in waits.items():
            if sec > 0:
                acc.waits[why] = acc.waits.get(why, 0.0) + sec
    for slot in slots.values():
        slot.blocked = False


class PlannerBarrier:
    """The centralized planner's rendezvous: it plans once every working arm has asked.

    ``arrive(arm, t)`` records when an arm finished its step and asked for a plan;
    ``release(t)`` (when the planner runs) charges each arrived arm the time it stood waiting
    for the others, records it, and empties the barrier for the next round.
    """

    def __init__(self, sink: EventSink | None = None) -> None:
        self._sink = sink or NullSink()
        self._arrived: dict[ArmSide, float] = {}
        self.waited_s: dict[ArmSide, float] = {arm: 0.0 for arm in ARMS}
        self._lock = threading.Lock()

    def arrive(self, arm: ArmSide, t: float) -> None:
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}: choose 'left' or 'right'")
        with self._lock:
            if arm in self._arrived:
                raise ValueError(f"the {arm} arm already waits at the planner")
            self._arrived[arm] = t

    def waiting(self) -> list[ArmSide]:
        with self._lock:
            return list(self._arrived)

    def release(self, t: float) -> dict[ArmSide, float]:
        """Plan now: the wait of each arm that had arrived [s]."""
        with self._lock:
            arrived, self._arrived = self._arrived, {}
            if any(t < a - 1e-9 for a in arrived.values()):
                raise ValueError("the planner cannot run before an arm has asked")
            waits = {arm: t - a for arm, a in arrived.items()}
            for arm, w in waits.items():
                self.waited_s[arm] += w
        for arm, w in waits.items():
            if w > 0:
                self._sink.emit(ArmWaited(t, arm, w, "planner barrier"))
        return waits
