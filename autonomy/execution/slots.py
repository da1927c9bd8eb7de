"""One arm as the executor holds it: its driver, estimator and task, and what the loop keeps
about it between cycles (when it will be still, the path it sweeps, paths kept for later, a
question waiting for a person). One slot per arm replaces parallel per-arm dictionaries."""

from __future__ import annotations

from dataclasses import dataclass, field

from autonomy.config import ExecutionConfig
from autonomy.estimation import Estimator
from autonomy.execution.accounting import ArmAccount
from autonomy.execution.arm_task import ArmTaskMachine
from autonomy.execution.vigilance import PoseGate
from autonomy.geometry import Array
from autonomy.kinematics import GRASP_OPEN, ArmSide
from autonomy.planning.arm_model import ArmGeometry
from autonomy.ports import ArmDriver, Mode


@dataclass
class KeptPath:
    """A path planned but not yet run, for one stage's move: the rest of a cut step, or a move
    planned ahead. ``approved``: a person approved it already (it runs without asking again);
    two approved halves of one plan for both arms run together, as planned."""

    target: Array
    path: Array
    approved: bool = False
    plan: int = 0  # the plan for both arms it is one half of (0: a plan for this arm alone)


@dataclass
class ArmSlot:
    """Everything the executor knows and keeps about one arm."""

    name: ArmSide
    driver: ArmDriver
    est: Estimator
    machine: ArmTaskMachine | None  # None: the arm sits the trial out (or is only ever driven by hand)
    jaws_open: bool
    account: ArmAccount | None = None
    mode: Mode = "auto"  # as last reported by the supervisor
    mode_by: str = "auto"  # who set it
    plan_failures: int = 0
    plan_timeouts: int = 0  # plans in a row that ran out of the planning budget
    extra_margin: tuple[str, Array] | None = None  # (stage, margin) learned when commands left the limits
    busy_until: float | None = None  # when the action under way ends, by its timing [s]
    sweeping: Array | None = None  # the path under way (estimated true joints)
    kept: dict[str, KeptPath] = field(default_factory=dict)  # per stage
    running_plan: Array | None = None  # the last plan that ran (estimated true joints), for a live view
    blocked: bool = False  # its step this cycle would have come near a moving arm
    question: object | None = None  # a :class:`~autonomy.execution.review.Held` question, while it waits
    gate: PoseGate = field(default_factory=lambda: PoseGate(ExecutionConfig()))  # its detections, checked
    fault: str | None = None  # why the arm halted for a fault (it stays still until a person lets it go on)
    fault_kind: str = "fault"  # ``fault``, or ``stuck``: backed off after failed plans (nothing wrong with it)
    probation: int = 0  # short steps until this many looks after a step agree (an arm let go on after a fault)
    off_path_m: list[tuple[float, float]] = field(
        default_factory=list
    )  # (t [s], off its path [m]) per watch of a motion
    marks_doubted: bool = False  # the last look saw it, by its marks alone, beyond the fault's bound
    stepped: bool = False  # a step ran since the last look that counted towards the probation
    fault_question: object | None = None  # the :class:`~autonomy.ports.Question` put to a person about it
    tripped: dict[str, tuple[str, float]] = field(default_factory=dict)  # per monitor trip kind: (stage, extra [m])
    lead_next: bool = False  # the monitor's belief leads this arm from the next cycle's planning
    closed_on: object | None = None  # the look its jaws closed on (it may lift without a new one), or None

    @property
    def held(self) -> bool:
        """Waiting for a person's answer: the arm stands still, the rest goes on."""
        return self.question is not None

    def under_way(self) -> Array | None:
        """The step the arm is moving along now (estimated true joints), or None when it is still."""
        return self.sweeping if self.driver.is_moving() else None

    def geometry(self) -> ArmGeometry:
        """The arm's collision geometry as the planner sees it (open jaws at full opening)."""
        opening = GRASP_OPEN if self.jaws_open else self.driver.grasp()
        return ArmGeometry(self.name, self.est.T_world_rcm, opening)

    def started(self, now: float, path: Array | None) -> None:
        """An action began at ``now``: when the arm will be still, and the path (estimated true
        joints) it sweeps meanwhile (where it stands, for a jaw action)."""
        commanded = getattr(self.driver, "commanded", None)
        if commanded is not None:  # its encoder guard: a still arm's readings may change now
            commanded()
        self.gate.doubted = None  # a doubt was about the pose it leaves
        end = now + self.driver.remaining_s()
        self.busy_until = end if self.busy_until is None else max(self.busy_until, end)
        if path is None:
            path = self.est.joint_estimate(self.driver.joints())[None]
        self.sweeping = path

    def count_plan(self) -> None:
        """One more plan made for the arm's move (its task's budget, and Table I's count)."""
        if self.machine is not None:
            self.machine.planned()
        if self.account is not None:
            self.account.plans += 1

    def trip_margin(self, kind: str) -> float:
        """How much farther than the planner's margin this arm's plans keep from what the safety
        monitor halted it near (``receptacle``: the walls; ``arm``: the other arm) [m], for the
        rest of the stage it was halted in; 0 once that stage is over."""
        kept = self.tripped.get(kind)
        if kept is None:
            return 0.0
        if self.machine is None or self.machine.stage != kept[0]:
            del self.tripped[kind]
            if kind == "arm" and hasattr(self.est, "lead"):
                self.est.lead = False  # the trial's own estimator answers again
            return 0.0
        return kept[1]

    def refresh_trips(self) -> None:
        """Forget the monitor's halts of a stage that is over (before a cycle plans: which
        estimator answers must not change within it)."""
        for kind in list(self.tripped):
            self.trip_margin(kind)
        if self.lead_next and "arm" in self.tripped:
            self.est.lead = True  # type: ignore[attr-defined]
        self.lead_next = False

    def note_trip(self, kind: str, wanted_m: float, most: int) -> None:
        """The safety monitor halted the arm near the walls (``receptacle``) or the other arm
        (``arm``): for the rest of this stage its plans keep ``wanted_m`` more from them, added
        at each trip up to ``most`` trips' worth; from a second trip near the other arm, the
        monitor's own belief leads the arm (a :class:`~autonomy.safety.shadow.Shadowed` estimator)."""
        if kind in ("receptacle", "arm") and self.machine is not None:
            before = self.trip_margin(kind)
            self.tripped[kind] = (self.machine.stage, min(before + wanted_m, most * wanted_m))
            if kind == "arm" and before > 0 and hasattr(self.est, "lead"):
                # Halted near the other arm again in this stage: the trial's estimator and the
                # monitor's disagree by more than the margin, so until the stage is over the arm
                # is planned and commanded in the monitor's belief (else the same plan, halted
                # again and again: seen, the paper's estimator 3 mm off a carrying arm). From
                # the next cycle's planning on: never within a step or a cycle.
                self.lead_next = True

    def forget_plans(self) -> None:
        """A move given up: nothing kept, the usual margins again."""
        self.plan_failures = self.plan_timeouts = 0
        self.kept.clear()
        self.extra_margin = None
