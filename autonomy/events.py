"""The typed events a trial emits, and simple sinks.

Every step of execution reports what happened as one of these frozen dataclasses, with the
trial time ``t`` [s] at which it happened; the server persists them as they come, the console
draws from them, and the trial's report is computed from them. They carry beliefs (what the
robot saw and decided), never the sim's truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from autonomy.kinematics import ArmSide


@dataclass(frozen=True)
class Event:
    """Something that happened at trial time t [s]."""

    t: float


@dataclass(frozen=True)
class FragmentAllocated(Event):
    """The allocator gave an arm a fragment to remove (by the fragment's detection index)."""

    arm: ArmSide
    fragment: int
    x: float  # world x of the fragment when allocated [m]
    y: float


@dataclass(frozen=True)
class FragmentReleased(Event):
    """An arm gave a fragment back: ``removed`` when it went into the receptacle."""

    arm: ArmSide
    fragment: int
    removed: bool


@dataclass(frozen=True)
class TokenAcquired(Event):
    """An arm took the receptacle token, after waiting ``waited_s`` for it."""

    arm: ArmSide
    waited_s: float


@dataclass(frozen=True)
class TokenReleased(Event):
    arm: ArmSide


@dataclass(frozen=True)
class ArmWaited(Event):
    """An arm stood idle for ``seconds`` because of the other (token, planner barrier)."""

    arm: ArmSide
    seconds: float
    reason: str


@runtime_checkable
class EventSink(Protocol):
    """Where a trial's events go: a list in tests, the database in the server."""

    def emit(self, event: Event) -> None: ...


@dataclass
class ListSink:
    """Keeps every event in order (tests, offline runs)."""

    events: list[Event] = field(default_factory=list)

    def emit(self, event: Event) -> None:
        self.events.append(event)

    def of(self, kind: type[Event]) -> list[Event]:
        """The events of one type, in order."""
        return [e for e in self.events if isinstance(e, kind)]


class NullSink:
    """Drops every event."""

    def emit(self, event: Event) -> None:
        return None


class EventBus:
    """Hands every event to each of its listeners in turn (None listeners are left out).

    The brain is given the bus, not the listeners: a listener that reads the sim's truth (the
    failure labeller) hears every event but is never within the brain's reach through it."""

    def __init__(self, *listeners: EventSink | None) -> None:
        emits = tuple(s.emit for s in listeners if s is not None)

        def emit(event: Event) -> None:
            for fn in emits:
                fn(event)

        self._emit = emit

    def emit(self, event: Event) -> None:
        self._emit(event)


@dataclass(frozen=True)
class PlanComputed(Event):
    """A plan for one arm's next move: how long it took to compute [s] and its clearance [m]."""

    arm: ArmSide
    status: str
    compute_s: float
    iterations: int
    min_clearance_m: float


@dataclass(frozen=True)
class PlanReviewed(Event):
    """The supervisor's decision on a plan ("approve" or "reject"), and who made it."""

    arm: ArmSide
    action: str
    by: str


@dataclass(frozen=True)
class Looked(Event):
    """One stereo frame sensed: camera time (wait for the frame and its latency) and compute [s]."""

    camera_s: float
    compute_s: float
    fragments: int
    grippers_seen: tuple[ArmSide, ...]


@dataclass(frozen=True)
class SurfaceSurveyed(Event):
    """The worksurface's relief measured by dense stereo (``measured``: its lowest and highest
    heights [m]), or not (``failed``, and why: the plane is kept); set-up compute [s], not
    charged to the clock. A flat surface, measured flat, is not reported."""

    outcome: str
    compute_s: float
    low_m: float
    high_m: float
    note: str = ""


@dataclass(frozen=True)
class DetectionsReviewed(Event):
    """A set of fragment detections the supervisor decided on, before an arm was given one.

    ``positions``: world (x, y, z) of each detection as approved [m]; ``action``: approve,
    reject or edit; ``by``: who decided.
    """

    arm: ArmSide
    positions: tuple[tuple[float, float, float], ...]
    action: str
    by: str


@dataclass(frozen=True)
class StageEntered(Event):
    """An arm's task moved to a new stage (approach, descend, close, lift, check, token, carry, release, home, idle)."""

    arm: ArmSide
    stage: str


@dataclass(frozen=True)
class JawsCommanded(Event):
    arm: ArmSide
    closed: bool
    stage: str


@dataclass(frozen=True)
class PickupChecked(Event):
    """The cameras' verdict after lifting: something between the jaws, or not."""

    arm: ArmSide
    holding: bool
    confidence: float


@dataclass(frozen=True)
class StepExecuted(Event):
    """An MPC step: planned tip travel [m], the arm's own motion time [s] and when it began
    (with overlap an arm's step may begin while the other arm's is under way)."""

    arm: ArmSide
    stage: str
    travel_m: float
    duration_s: float
    t_start: float


@dataclass(frozen=True)
class AttemptEnded(Event):
    """One attempt at one fragment ended: removed, or where and why it stopped."""

    arm: ArmSide
    x: float
    y: float
    removed: bool
    stage: str
    reason: str
    replans: int


@dataclass(frozen=True)
class ModeChanged(Event):
    """An arm was switched between autonomy and manual control."""

    arm: ArmSide
    mode: str
    by: str


@dataclass(frozen=True)
class SafetyTripped(Event):
    """The safety monitor halted an arm: its predicted ``clearance_m`` to ``kind`` ("arm",
    "receptacle" or "surface") a moment ahead fell below the safety margin [m]."""

    arm: ArmSide
    kind: str
    clearance_m: float


@dataclass(frozen=True)
class FrameStale(Event):
    """A look whose frame is not to act on (``why``: repeated, too old, a camera out): the still
    arms held instead of moving on old sight."""

    why: str
    frame_t: float


@dataclass(frozen=True)
class SightDoubted(Event):
    """A detected gripper ``error_m`` from its estimate, beyond the estimate's ``bound_m``: not
    taken, and the arm held for the next look to confirm it [m]."""

    arm: ArmSide
    error_m: float
    bound_m: float


@dataclass(frozen=True)
class EstimateReset(Event):
    """Two looks in a row put the gripper ``error_m`` from its estimate: the estimate starts
    again from the detection (a cable that slipped) [m]."""

    arm: ArmSide
    error_m: float


@dataclass(frozen=True)
class ArmFaulted(Event):
    """An arm halted for a fault seen through the ports (a stalled joint, an encoder glitch):
    it stays still, gives its fragment up, and waits for a person; the other arm goes on."""

    arm: ArmSide
    why: str


@dataclass(frozen=True)
class SupervisionChanged(Event):
    """A person changed the trial's supervision mode or its approval corridor's width [m]."""

    supervision: str
    corridor_m: float
    by: str


@dataclass(frozen=True)
class BackedOff(Event):
    """An arm gave its move up after its plans kept failing (``why``): it opens its jaws, goes
    to its safe pose (home, above the surface) and asks a person whether it may go on."""

    arm: ArmSide
    why: str


@dataclass(frozen=True)
class FaultAnswered(Event):
    """A person's word on an arm halted for a fault, or backed off after failed plans:
    ``approve`` (it goes on) or ``reject`` (it stays halted)."""

    arm: ArmSide
    action: str
    by: str
    kind: str = "fault"  # "fault" (halted for one) or "stuck" (backed off after failed plans)
