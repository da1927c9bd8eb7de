"""The boundary between the robot's brain and a world: the sim, or a real Raven II.

Perception, estimation, planning and execution see the world only through these protocols.
The simulated world (``autonomy.sim.world``) implements them; a real driver would too. The
EventSink port lives with the events it carries (``autonomy.events``) and is re-exported here;
the Supervisor port joins these with the execution layer.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Generic, Literal, Protocol, TypeVar, get_args, runtime_checkable

import numpy as np

from autonomy.events import EventSink
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide

Mode = Literal["auto", "manual"]  # who drives an arm: autonomy, or a person
PlanAction = Literal["approve", "reject"]
FaultKind = Literal["fault", "stuck"]  # halted for a fault; backed off after failed plans
DetectionAction = Literal["approve", "reject", "edit"]
D = TypeVar("D")
D_co = TypeVar("D_co", covariant=True)

__all__ = [
    "Answered",
    "ArmsHalted",
    "ArmDriver",
    "ArmGroup",
    "ArmMode",
    "AutoSupervisor",
    "Clock",
    "DetectionDecision",
    "DetectionReview",
    "EventSink",
    "FaultDecision",
    "FaultReview",
    "PlanDecision",
    "PlanReview",
    "Question",
    "StereoCamera",
    "StereoFrame",
    "Supervisor",
]


@dataclass(frozen=True)
class StereoFrame:
    """A stereo pair: left and right images (H, W, 3) uint8 BGR, exposed at time t [s]."""

    left: np.ndarray
    right: np.ndarray
    t: float


@runtime_checkable
class ArmDriver(Protocol):
    """One arm ("left" or "right"). Poses are T_world_gripper with the driver's nominal mount."""

    name: ArmSide
    T_world_rcm: Array  # the mount the robot's software assumes (nominal, not measured)

    def calculated_pose(self) -> Array:
        """T_world_gripper from the encoders and nominal forward kinematics."""
        ...

    def joints(self) -> Array:
        """Encoder joint vector (6,): shoulder, elbow [rad], insertion [m], roll, wrist, jaw yaw [rad]."""
        ...

    def grasp(self) -> float:
        """Encoder grasp opening [rad]."""
        ...

    def move(self, q: Array) -> None:
        """Servo towards joint vector q under the speed limits (replaces any motion under way)."""
        ...

    def follow(self, path: Array, tip_speed_mps: float | None = None) -> None:
        """Servo along the piecewise-linear joint path (N, 6), ending at rest at its last point.
        ``tip_speed_mps``: a lower cap on the tip speed than the arm's own limit [m/s] (a person
        driving slowly); a cap above the limit is refused (ValueError)."""
        ...

    def set_grasp(self, closed: bool) -> None:
        """Close or open the jaws."""
        ...

    def is_moving(self) -> bool:
        """True while a motion or a jaw action is under way."""
        ...

    def remaining_s(self) -> float:
        """Seconds until the motion or jaw action under way ends, by its timing (0 when still)."""
        ...


class ArmsHalted(RuntimeError):
    """The arms are halted (an e-stop, a cancel, a lost server): raised by every motion command
    and every wait while the halt is latched, so that whatever was under way ends at once."""


@runtime_checkable
class ArmGroup(Protocol):
    """The robot's arms: each one's driver by name, the arms driven together, and the latched
    halt (the e-stop as the driver honours it, at its servo tick rather than the brain's cycle)."""

    @property
    def arms(self) -> Mapping[ArmSide, ArmDriver]: ...

    def follow_together(self, paths: dict[ArmSide, Array], tip_speed_mps: float | None = None) -> None:
        """Each arm follows its joint path (all with the same number of waypoints), every arm
        reaching each waypoint at the same instant, from rest."""
        ...

    def halt(self) -> None:
        """Latch a halt, honoured at the next servo tick: the commanded joints and jaws freeze
        where they are, the wait in progress raises :class:`ArmsHalted`, and so does every motion
        command until :meth:`clear_halt`."""
        ...

    def clear_halt(self) -> None:
        """Release the latch (the operator's reset); nothing moves until commanded again."""
        ...

    def halted(self) -> bool:
        """True while the halt is latched."""
        ...

    def halt_when(self, signal: Callable[[], bool] | None) -> None:
        """Poll ``signal()`` at every servo tick (and whenever time passes with the arms still);
        True latches the halt. The e-stop's channel into a robot process (None: no channel)."""
        ...


class ServoController(Protocol):
    """The arms' servo controller as a safety layer sees it: a call at every servo tick while
    an arm moves, the setpoint the servo commands a moment ahead, and a halt."""

    def on_servo_tick(self, fn: Callable[[float], None] | None) -> None:
        """Call ``fn(t)`` after every servo tick while an arm moves (None: no more)."""
        ...

    def setpoint_ahead(self, arm: ArmSide, dt: float) -> Array:
        """The joint setpoint (encoder joints, no noise) the servo commands ``dt`` seconds from now."""
        ...

    def halt_arm(self, arm: ArmSide, jaws: bool = False) -> None:
        """Stop the arm's motion at once where it is, and jaws that open where they are (not
        latched: the arm may be commanded again at once). ``jaws``: closing jaws stop too (they
        close into the other arm; the grasp is given up)."""
        ...

    def grasp_target(self, arm: ArmSide) -> float:
        """The jaw opening the servo drives the jaws to [rad] (their opening now when still)."""
        ...

    def revision(self, arm: ArmSide) -> int:
        """A count that changes whenever the arm's commanded motion does (a new path, a halt)."""
        ...


@runtime_checkable
class StereoCamera(Protocol):
    serial: str  # identifies the camera pair, so a calibration is never used on another rig
    image_size: tuple[int, int]  # (width, height) [px]

    def capture(self) -> StereoFrame:
        """The next stereo pair (waits for the next frame and its transfer latency)."""
        ...


@runtime_checkable
class Clock(Protocol):
    """Time as the robot lives it: wall time on hardware, simulated time in the sim."""

    def now(self) -> float:
        """Seconds since the start of the trial."""
        ...

    def sleep(self, seconds: float) -> None:
        """Let time pass (the arms keep moving meanwhile)."""
        ...

    def wait_until_still(self, timeout_s: float = 60.0) -> float:
        """Let time pass until no arm moves; returns the time waited [s]."""
        ...


@dataclass(frozen=True)
class PlanReview:
    """A plan waiting for approval: which arm, its joint waypoints (T, 6) in estimated true
    joints, and the poses it starts from and goes to (T_world_gripper). ``stage``: the task's
    move it is for (approach, descend, lift, carry, home, ...); ``toward``: the world (x, y) of
    the fragment the arm's attempt is about [m], None for a move about none (home)."""

    arm: ArmSide
    path: Array
    T_start: Array
    T_target: Array
    t: float
    stage: str = ""
    toward: tuple[float, float] | None = None


@dataclass(frozen=True)
class PlanDecision:
    """``approve`` runs the plan; ``reject`` stops the move (the caller decides what next)."""

    action: PlanAction
    by: str = "auto"
    note: str = ""

    def __post_init__(self) -> None:
        if self.action not in get_args(PlanAction):
            raise ValueError(f"a plan decision is 'approve' or 'reject', not {self.action!r}")


@dataclass(frozen=True)
class DetectionReview:
    """Fragment detections an arm is about to choose from: world (x, y, z) of each [m]; with
    each one's outline (N, 2) in world x-y at its height [m], and the stereo pair's images (BGR)
    they were seen in, so that a person sees them where the cameras did."""

    arm: ArmSide
    positions: tuple[tuple[float, float, float], ...]
    t: float
    outlines: tuple[Array, ...] = ()
    images: tuple[Array, Array] | None = None
    p_diseased: tuple[float, ...] = ()  # each one's probability of being diseased tissue (its class and confidence)
    fetch_p: float = 0.9  # the probability of disease from which an arm fetches a fragment (below: left)


@dataclass(frozen=True)
class DetectionDecision:
    """``approve`` the detections as they are; ``reject`` them all (look again); ``edit``:
    ``drop`` lists detection indices that are not fragments, ``add`` world (x, y) points of
    fragments the cameras missed [m] (diseased tissue, to remove), ``diseased`` and ``healthy``
    indices whose tissue a person names (over what the colour said)."""

    action: DetectionAction
    by: str = "auto"
    drop: tuple[int, ...] = ()
    add: tuple[tuple[float, float], ...] = ()
    note: str = ""
    diseased: tuple[int, ...] = ()
    healthy: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if self.action not in get_args(DetectionAction):
            raise ValueError(f"a detection decision is 'approve', 'reject' or 'edit', not {self.action!r}")
        both = sorted(set(self.diseased) & set(self.healthy))
        if both:
            raise ValueError(f"detections {both} are named both diseased and healthy")
        if self.action != "edit" and (self.drop or self.add or self.diseased or self.healthy):
            raise ValueError("drop, add, diseased and healthy go with action 'edit'")


@dataclass(frozen=True)
class FaultReview:
    """An arm halted for a fault the brain saw (``why``), still where it stopped; or, of kind
    ``stuck``, an arm that gave a move up after its plans kept failing and backed off to its
    safe pose (jaws open, nothing held)."""

    arm: ArmSide
    why: str
    t: float
    kind: FaultKind = "fault"

    def __post_init__(self) -> None:
        if self.kind not in get_args(FaultKind):
            raise ValueError(f"a fault review's kind is 'fault' or 'stuck', not {self.kind!r}")


@dataclass(frozen=True)
class FaultDecision:
    """``approve``: the arm goes on (its estimate starts again from the next look, its task
    from the next fragment); ``reject``: it stays halted for the rest of the trial."""

    action: PlanAction
    by: str = "auto"
    note: str = ""

    def __post_init__(self) -> None:
        if self.action not in get_args(PlanAction):
            raise ValueError(f"a fault decision is 'approve' or 'reject', not {self.action!r}")


@dataclass(frozen=True)
class ArmMode:
    """``auto``: the arm's task runs; ``manual``: a person drives it. ``target`` (T_world_gripper)
    is where the person wants the jaws, ``closed`` the jaws' state; the planner moves a manual
    arm there under the same limits, and plans the other arm around it."""

    mode: Mode = "auto"
    target: Array | None = None
    closed: bool | None = None
    by: str = "auto"
    speed_mps: float | None = None  # the person's tip-speed cap [m/s]; None: the arm's own limit

    def __post_init__(self) -> None:
        if self.mode not in ("auto", "manual"):
            raise ValueError(f"an arm mode is 'auto' or 'manual', not {self.mode!r}")
        if self.speed_mps is not None and not self.speed_mps > 0:
            raise ValueError(f"a tip-speed cap is positive, not {self.speed_mps!r} m/s")


class Question(Protocol[D_co]):
    """A question put to a person, answered in their own time: the executor looks at it each
    cycle (the arm it is about stands still meanwhile; the rest of the robot goes on)."""

    def decision(self) -> D_co | None:
        """The person's answer, or None while they have not given one (never blocks)."""
        ...

    def withdraw(self) -> None:
        """The question no longer stands (the trial stopped, the arm was taken by hand)."""
        ...


@dataclass(frozen=True)
class Answered(Generic[D]):
    """A question answered as it was asked (a script, a corridor, auto supervision)."""

    answer: D

    def decision(self) -> D:
        return self.answer

    def withdraw(self) -> None:
        return None


@runtime_checkable
class Supervisor(Protocol):
    """Asked about every set of detections and every plan before it runs, and which arms a
    person drives: a script approves everything, the console asks a surgeon. A question holds
    only the arm it is about, until it is answered."""

    def ask_detections(self, review: DetectionReview) -> Question[DetectionDecision]: ...

    def ask_plan(self, review: PlanReview) -> Question[PlanDecision]: ...

    def ask_fault(self, review: FaultReview) -> Question[FaultDecision]:
        """Whether an arm halted for a fault may go on (asked whatever the supervision mode)."""
        ...

    def arm_mode(self, arm: ArmSide) -> ArmMode:
        """The person's word on the arm now (the newest)."""
        ...

    def passed_modes(self, arm: ArmSide) -> tuple[ArmMode, ...]:
        """The arm's modes since the last ``arm_mode`` before the newest, oldest first: a person
        who took an arm and handed it back between two looks is still seen (and recorded)."""
        ...


class AutoSupervisor:
    """Approves everything at once and leaves both arms to autonomy (scripted trials). A
    scripted supervisor overrides ``review_detections`` or ``review_plan`` and answers at once."""

    def review_detections(self, review: DetectionReview) -> DetectionDecision:
        return DetectionDecision("approve", "auto")

    def review_plan(self, review: PlanReview) -> PlanDecision:
        return PlanDecision("approve", "auto")

    def ask_detections(self, review: DetectionReview) -> Question[DetectionDecision]:
        return Answered(self.review_detections(review))

    def ask_plan(self, review: PlanReview) -> Question[PlanDecision]:
        return Answered(self.review_plan(review))

    def review_fault(self, review: FaultReview) -> FaultDecision:
        if review.kind == "stuck":  # nothing is wrong with the arm: a script goes on with the next fragment
            return FaultDecision("approve", "auto", "no person to ask: the arm goes on with the next fragment")
        return FaultDecision("reject", "auto", "no person to look at the arm: it stays halted")

    def ask_fault(self, review: FaultReview) -> Question[FaultDecision]:
        return Answered(self.review_fault(review))

    def arm_mode(self, arm: ArmSide) -> ArmMode:
        return ArmMode()

    def passed_modes(self, arm: ArmSide) -> tuple[ArmMode, ...]:
        return ()
