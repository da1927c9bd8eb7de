"""One trial on the simulated Raven II: wiring, time accounting, metrics.

A trial is a seeded scene, a calibration of the rig (made once and cached, as a technician
would before a day of trials), and execution until the surface is clear or the time limit.
The brain is wired to the world through narrow ports (an arm group, a camera, a clock) and
emits its events on a bus; the :class:`~autonomy.harness.labelling.TruthLabeller` is one of
the bus's listeners, so the brain never holds anything that can read the truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from autonomy.config import Config, ExecutionConfig, profile, with_overrides
from autonomy.estimation import CalibratedEstimator, Estimator, JointErrorModel, PaperEstimator
from autonomy.events import (
    ArmFaulted,
    BackedOff,
    EstimateReset,
    Event,
    EventBus,
    EventSink,
    FrameStale,
    ListSink,
    Looked,
    PlanComputed,
    SafetyTripped,
    SightDoubted,
)
from autonomy.execution.arm_task import ArmTaskMachine, Attempt
from autonomy.execution.charges import ComputeCharges
from autonomy.execution.coordination import ReceptacleToken, allocator_for
from autonomy.execution.mpc import ExecutionSummary, MPCExecutor
from autonomy.harness.labelling import FAILURE_MODES, Failure, TruthLabeller
from autonomy.harness.live import LiveFeed, Pacer
from autonomy.harness.lower_bound import motion_lower_bound, planned_lower_bound
from autonomy.harness.snapshots import LiveMessage
from autonomy.kinematics import ARMS, ArmSide, reach_grasp
from autonomy.perception.calibration import CalibrationError, StereoCalibration
from autonomy.perception.pipeline import Perception
from autonomy.ports import Supervisor
from autonomy.safety.monitor import SafetyMonitor
from autonomy.safety.shadow import Shadowed, monitor_estimator
from autonomy.sim.world import SimWorld

RECORD_RATE_HZ = 5.0  # a recorded trial's belief and truth are taken this often (trial time)
LIVE_RATE_HZ = 40.0  # a paced or watched trial is looked at this often (wall): above the console's 30 Hz
# target, since ticks that come in a burst (after a planner call, say) are dropped but one

__all__ = [
    "FAILURE_MODES",
    "TISSUE_COUNTS",
    "TISSUE_LABELS",
    "Failure",
    "TrialResult",
    "TrialSpec",
    "make_estimator",
    "park",
    "run_trial",
]


class Recorder(Protocol):
    """What records a trial: every event, and the live feed's messages (``server.recording``),
    a look's images at most every ``image_gap_s`` of trial time (they are encoded for it)."""

    image_gap_s: float

    def emit(self, event: Event) -> None: ...

    def live(self, msg: LiveMessage) -> None: ...


@dataclass(frozen=True)
class TrialSpec:
    """What a researcher asks for: arms (1: the left arm alone), fragments, seed, profile, overrides."""

    arms: int = 2
    fragments: int = 6
    seed: int = 0
    profile: str = "paper"
    overrides: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.arms not in (1, 2):
            raise ValueError(f"arms must be 1 or 2, got {self.arms}")
        if not 0 <= self.fragments <= 12:
            raise ValueError(f"fragments must be between 0 and 12, got {self.fragments}")

    def config(self) -> Config:
        base = with_overrides(profile(self.profile), list(self.overrides))
        return replace(base, sim=replace(base.sim, scene=replace(base.sim.scene, fragments=self.fragments)))


@dataclass
class TrialResult:
    """Everything a trial measured; ``metrics()`` is the stable JSON of ``debride trial --json``."""

    spec: TrialSpec
    config: Config
    summary: ExecutionSummary
    sim_seconds: float
    fragments_removed: int
    failures: list[Failure]
    collisions: int
    contacts: list[dict[str, Any]]
    min_clearance_m: float
    motion_lower_bound_s: float
    attempts: list[Attempt]
    wall_seconds: float
    events: list[Event] = field(default_factory=list)
    min_clearances: dict[str, float] = field(default_factory=dict)  # the least true clearance per kind [m]
    watchdog_holds: int = 0  # times the robot's watchdog held the arms (a server that went quiet)
    attempt_fragments: list[int] = field(default_factory=list)  # each attempt's true fragment id (-1: none)
    recording_wall_s: float = 0.0  # wall seconds the recorder's feed and events took inside the trial
    tissue: dict[str, int] = field(default_factory=dict)  # ``TISSUE_LABELS`` and ``healthy_total``, from the truth

    def attempt_rows(self) -> list[dict[str, Any]]:
        """Each attempt as a plain row with ``fragment_id``, the true fragment it went for (the
        id that failures and the scene use; -1 when it went for none)."""
        ids = self.attempt_fragments or [-1] * len(self.attempts)
        return [
            {"fragment_id": int(f), **{k: _plain(v) for k, v in asdict(a).items()}} for a, f in zip(self.attempts, ids)
        ]

    def contacts_by_kind(self) -> dict[str, int]:
        """Contacts counted by kind: the arms on each other, on the receptacle, the shaft or
        wrist on the worksurface, the jaws on it outside a grasp or deeper than the grasp
        tolerance (all collisions), and apart the grasps' touches (``grasp_touch``)."""
        out = dict.fromkeys((*CONTACT_KINDS, "grasp_touch"), 0)
        for c in self.contacts:
            out[c["classification"]] += 1
        return out

    def grasp_touches(self) -> list[float]:
        """The depth of each grasp's touch of the surface [m]: jaws closing on a fragment."""
        return [c["depth_m"] for c in self.contacts if c["classification"] == "grasp_touch"]

    def fault_labels(self) -> dict[str, int]:
        """What the brain met of faults, from its events, apart from the paper's nine modes:
        holds on stale frames (episodes), plans out of time, doubted looks, estimates reset,
        arms halted for a fault, arms backed off after failed plans."""
        out = dict.fromkeys(FAULT_LABELS, 0)
        stale = False
        for e in self.events:
            if isinstance(e, FrameStale):
                out["frame_stale"] += not stale
                stale = True
            elif isinstance(e, Looked):
                stale = False
            elif isinstance(e, PlanComputed) and e.status == "timeout":
                out["plan_timeout"] += 1
            elif isinstance(e, SightDoubted):
                out["sight_doubted"] += 1
            elif isinstance(e, EstimateReset):
                out["estimate_reset"] += 1
            elif isinstance(e, ArmFaulted):
                out["arm_fault"] += 1
            elif isinstance(e, BackedOff):
                out["backed_off"] += 1
        return out

    def monitor_trips(self) -> int:
        """How often the safety monitor halted an arm."""
        return sum(isinstance(e, SafetyTripped) for e in self.events)

    def breakdown(self) -> dict[str, float]:
        """Shares of trial time per working arm, averaged over the arms (sums to 1)."""
        kinds = ("perception", "planning", "movement", "waiting")
        accs = list(self.summary.accounts.values())
        total = sum(sum(getattr(a, k) for k in kinds) for a in accs)
        if total <= 0:
            return {k: 0.0 for k in kinds}
        return {k: sum(getattr(a, k) for a in accs) / total for k in kinds}

    def compute_share(self) -> float:
        """Measured perception and planning compute as a share of trial time (camera time excluded)."""
        looks = [e for e in self.events if isinstance(e, Looked)]
        compute = sum(e.compute_s for e in looks) + sum(self.summary.plan_compute_s)
        return compute / self.sim_seconds if self.sim_seconds > 0 else 0.0

    def metrics(self) -> dict[str, Any]:
        counts = {m: 0 for m in FAILURE_MODES}
        for f in self.failures:
            counts[f.mode] += 1
        plans = sum(a.plans for a in self.summary.accounts.values())
        n = self.spec.fragments
        per_fragment = self.sim_seconds / self.fragments_removed if self.fragments_removed else None
        return {
            "seed": self.spec.seed,
            "profile": self.spec.profile,
            "arms": self.spec.arms,
            "overrides": list(self.spec.overrides),
            "fragments_total": n,
            "fragments_removed": self.fragments_removed,
            "sim_seconds": round(self.sim_seconds, 4),
            "per_fragment_s": None if per_fragment is None else round(per_fragment, 4),
            "breakdown": {k: round(v, 5) for k, v in self.breakdown().items()},
            "compute_share": round(self.compute_share(), 5),
            "replans_per_fragment": round(plans / max(self.fragments_removed, 1), 3) if n else 0.0,
            "failures": counts,
            "tissue": {k: int(self.tissue.get(k, 0)) for k in TISSUE_COUNTS},
            "fault_labels": self.fault_labels(),
            "collisions": self.collisions,
            "grasp_touches": len(self.grasp_touches()),
            "grasp_touch_max_depth_m": round(max(self.grasp_touches(), default=0.0), 6),
            "contacts_by_kind": self.contacts_by_kind(),
            "monitor_trips": self.monitor_trips(),
            "min_clearance_m": None if not np.isfinite(self.min_clearance_m) else round(self.min_clearance_m, 6),
            "min_clearance_by_kind_m": {
                k: None if not np.isfinite(v) else round(v, 6) for k, v in sorted(self.min_clearances.items())
            },
            "motion_lower_bound_s": round(self.motion_lower_bound_s, 4),
            "lower_bound_ratio": (
                round(self.sim_seconds / self.motion_lower_bound_s, 4) if self.motion_lower_bound_s > 0 else None
            ),
            "stop_reason": self.summary.reason,
            "cycles": self.summary.cycles,
            "looks": self.summary.looks,
            "wall_seconds": round(self.wall_seconds, 2),
            "watchdog_holds": self.watchdog_holds,
        }


CONTACT_KINDS = ("arm_arm", "receptacle", "surface_shaft_wrist", "surface_jaws")  # the collisions' kinds


def _plain(v: Any) -> Any:
    return v.item() if isinstance(v, np.generic) else v


def _contact_rows(contacts: Iterable[Any], tol_m: float) -> list[dict[str, Any]]:
    """The sim's contact episodes as rows, each classified (``contact_class``)."""
    return [
        {"t_start": c.t_start, "t_end": c.t_end, "a": c.a, "b": c.b, "kind": c.kind, "depth_m": c.depth}
        | {"classification": contact_class(c.kind, c.a, c.b, c.depth, c.at_fragment, tol_m)}
        for c in contacts
    ]


def contact_class(kind: str, a: str, b: str, depth_m: float, at_fragment: bool, tol_m: float) -> str:
    """What a contact was: one of ``CONTACT_KINDS`` (a collision), or ``grasp_touch``: jaws on the
    worksurface while a fragment lay between them, no deeper than ``tol_m`` [m]. The paper's
    "no collisions" is about its planner's margin; a closing jaw 0.3-0.8 mm above the foam touches
    it when the grasp is a fraction of a millimetre low, which it does not count."""
    if kind == "arm":
        return "arm_arm"
    if kind != "surface":
        return "receptacle"
    link = next(n for n in (a, b) if n != "worksurface").split(".")[-1]
    if not link.startswith("jaw"):
        return "surface_shaft_wrist"
    return "grasp_touch" if at_fragment and depth_m <= tol_m else "surface_jaws"


FAULT_LABELS = ("frame_stale", "plan_timeout", "sight_doubted", "estimate_reset", "arm_fault", "backed_off")


# ---- one trial ----------------------------------------------------------------------------------
def make_estimator(
    arm: ArmSide, calib: StereoCalibration, cfg: ExecutionConfig, paper_reading: str = "tool_frame"
) -> Estimator:
    """The profile's estimator for one arm: the paper's adjustment matrices (in the reading of
    Eq. 1-4 that ``estimation.paper_reading`` names), or our calibrated filter."""
    if cfg.estimator == "adjustment":
        return PaperEstimator(arm, calib.T_world_rcm[arm], cfg.adjustment_alpha, paper_reading)
    if arm not in calib.models:
        raise CalibrationError(f"the calibration has no kinematic error model for the {arm} arm: recalibrate")
    return CalibratedEstimator(JointErrorModel.from_dict(calib.models[arm]), calib.T_world_rcm[arm])  # type: ignore[arg-type]


def park(world: SimWorld, arm: ArmSide, tip: tuple[float, float, float] = (0.085, 0.07, 0.07)) -> None:
    """Move an arm that sits the trial out to the back corner of its side."""
    x, y, z = tip
    drv = world.arms[arm]
    found = reach_grasp(arm, drv.T_world_rcm, x if arm == "right" else -x, y, np.pi / 2, z, drv.joints())
    if found is None:
        raise RuntimeError(f"the {arm} arm cannot reach its parking pose")
    drv.move(found[1])
    world.clock.wait_until_still()


def _brain(
    world: SimWorld,
    calib: StereoCalibration,
    cfg: Config,
    active: tuple[ArmSide, ...],
    bus: EventSink,
    supervisor: Supervisor | None,
) -> MPCExecutor:
    """The robot's brain for one trial, wired to the world's ports only (never to its truth)."""
    estimators = {arm: make_estimator(arm, calib, cfg.execution, cfg.estimation.paper_reading) for arm in ARMS}
    own = cfg.safety.monitor and cfg.safety.estimator == "calibrated" and cfg.execution.estimator != "calibrated"
    if own and all(arm in calib.models for arm in ARMS):  # the monitor's own belief, the learned model
        calibrated = replace(cfg.execution, estimator="calibrated")
        estimators = {arm: Shadowed(est, make_estimator(arm, calib, calibrated)) for arm, est in estimators.items()}
    perception = Perception(calib, cfg.perception, world.scene.receptacle)
    allocator = allocator_for(cfg.execution, world.scene.receptacle, active, bus)
    token = ReceptacleToken(bus, per_side=cfg.execution.token_per_side)
    machines = {
        arm: ArmTaskMachine(arm, calib.T_world_rcm[arm], world.scene.receptacle, allocator, token, cfg.execution, bus)
        for arm in active
    }
    return MPCExecutor(
        world.arm_group(),
        world.camera,
        world.clock,
        perception,
        estimators,
        machines,
        world.scene.receptacle,
        cfg.execution,
        cfg.planning,
        supervisor,
        bus,
        charges=ComputeCharges(cfg.execution, world.seed),
    )


def _watch(
    world: SimWorld,
    executor: MPCExecutor,
    pace: float | None,
    live: Callable[[LiveMessage], None] | None,
    record: Callable[[LiveMessage], None] | None = None,
    record_image_gap_s: float = 0.0,
) -> LiveFeed | None:
    """Hold the trial to ``pace`` x the wall clock and feed ``live`` snapshots (at most
    ``LIVE_RATE_HZ`` per wall second) and ``record`` ones (``RECORD_RATE_HZ`` per trial second,
    the same on any computer), as sim time passes. Returns the recorded feed (None without
    ``record``)."""
    watchers: list[Callable[[float], None]] = []
    recorded = None
    if pace is not None:
        watchers.append(Pacer(pace))
    for publish, rate, clock in ((live, LIVE_RATE_HZ, None), (record, RECORD_RATE_HZ, lambda: world.t)):
        if publish is None:
            continue
        feed = (
            LiveFeed(world, executor, publish, rate)
            if clock is None
            else LiveFeed(world, executor, publish, rate, clock, image_gap_s=record_image_gap_s)
        )
        publish(feed.static())
        watchers.append(feed)
        if publish is record:
            recorded = feed
    if not watchers:
        return recorded

    def look(t: float) -> None:
        for w in watchers:
            w(t)

    world.watch(look, (pace or 1.0) / LIVE_RATE_HZ)
    return recorded


def _monitor(world: SimWorld, executor: MPCExecutor, cfg: Config, bus: EventSink) -> SafetyMonitor | None:
    """The safety monitor, attached to the servo (None when ``safety.monitor`` is off); it tells
    the brain of each halt."""
    if not cfg.safety.monitor:
        return None
    ests = {arm: monitor_estimator(slot.est) for arm, slot in executor.slots.items()}
    group = world.arm_group()
    monitor = SafetyMonitor(group, group.arms, ests, world.scene.receptacle, cfg.safety, bus, executor.safety_tripped)
    executor.looker.told_relief.append(lambda relief: setattr(monitor, "relief", relief))
    monitor.attach()
    return monitor


def _result(
    spec: TrialSpec,
    cfg: Config,
    world: SimWorld,
    executor: MPCExecutor,
    labeller: TruthLabeller,
    summary: ExecutionSummary,
    t_start: float,
    bound: float,
    wall0: float,
    record: ListSink,
    stop: object,
) -> TrialResult:
    """What the trial measured, read off the brain's accounts and the sim's truth at its end."""
    failures = labeller.finish()
    truth = world.truth
    tissue = tissue_outcomes(world)
    contacts = _contact_rows(truth.contacts(), cfg.execution.grasp_touch_tol_m)
    attempts = sorted((a for m in executor.machines.values() for a in m.attempts), key=lambda a: a.t_start)
    return TrialResult(
        spec,
        cfg,
        summary,
        summary.t_end - t_start,
        int(sum(fs.status == "receptacle" and fs.fragment.tissue == "diseased" for fs in truth.fragments())),
        failures,
        sum(c["classification"] != "grasp_touch" for c in contacts),
        contacts,
        float(min(truth.min_clearance().values())),
        bound,
        attempts,
        time.perf_counter() - wall0,
        record.events,
        dict(truth.min_clearance()),
        int(getattr(stop, "trips", 0)),  # a robot process's channel counts its watchdog's holds
        [labeller.fragment_of(a.arm, a.t_start) for a in attempts],
        tissue=tissue,
    )


TISSUE_LABELS = ("healthy_removed", "diseased_left")  # beside the paper's nine: the tissue's outcomes
TISSUE_COUNTS = ("healthy_total", *TISSUE_LABELS)  # the metrics' ``tissue`` and the CSVs' columns
MOVED_M = 0.001  # a healthy fragment this far from where it lay was taken, even if it fell back


def tissue_outcomes(world: SimWorld) -> dict[str, int]:
    """From the sim's truth at the trial's end: healthy fragments taken (in the receptacle, in the
    jaws, or moved from where they lay: the worst outcome), diseased ones not in the receptacle
    (on the surface, still held, or dropped on the way)."""
    start = {f.id: f for f in world.scene.fragments}
    out = dict.fromkeys(TISSUE_COUNTS, 0)
    for fs in world.truth.fragments():
        f = fs.fragment
        if f.tissue == "healthy":
            out["healthy_total"] += 1
            xy = np.asarray(fs.T_world_fragment)[:2, 3]
            moved = float(np.hypot(xy[0] - start[f.id].x, xy[1] - start[f.id].y)) > MOVED_M
            out["healthy_removed"] += int(fs.status != "surface" or moved)
        elif fs.status != "receptacle":
            out["diseased_left"] += 1
    return out


def run_trial(
    spec: TrialSpec,
    calib: StereoCalibration,
    sink: EventSink | None = None,
    supervisor: Supervisor | None = None,
    stop: object = None,
    config: Config | None = None,
    pace: float | None = None,
    live: Callable[[LiveMessage], None] | None = None,
    tap: Callable[[SimWorld, float], None] | None = None,
    recorder: Recorder | None = None,
) -> TrialResult:
    """Run one trial; events go to ``sink`` (after truth labelling) as they happen.

    ``stop``: has ``is_set()``, polled at every servo tick: True halts the arms there and ends the
    trial ``stopped``; a ``bind(arm_group)`` method, if it has one, is handed the arms first.
    ``pace``: hold sim time to this multiple of real time (a console trial a person follows);
    None runs as fast as the computer allows. ``live``: called with snapshots of belief and
    truth (:class:`autonomy.harness.live.LiveFeed`), the first being the static scene. ``tap``:
    called with the world and sim time after every servo tick (a benchmark watching the truth).
    ``recorder``: told every event and ``RECORD_RATE_HZ`` snapshots per trial second (a
    recording of the trial; ``server.recording``).
    """
    wall0 = time.perf_counter()
    cfg = config or spec.config()
    world = SimWorld(cfg.sim, seed=spec.seed, faults=cfg.faults)
    active: tuple[ArmSide, ...] = ("left",) if spec.arms == 1 else ARMS
    for arm in ARMS:
        if arm not in active:
            park(world, arm)
    record = ListSink()
    labeller = TruthLabeller(world)
    bus = EventBus(labeller, record, sink, recorder)
    executor = _brain(world, calib, cfg, active, bus, supervisor)
    if supervisor is not None and hasattr(supervisor, "bind"):  # a changing supervision records its changes
        supervisor.bind(bus, world.clock)
    # the bound of the allocation the profile uses: the paper's greedy one, or the best split
    lower_bound = planned_lower_bound if cfg.execution.allocation == "planned" else motion_lower_bound
    bound = lower_bound(world, active, cfg.execution)
    if stop is not None:  # polled by the servo at every tick: a stop halts the arms there
        group = world.arm_group()
        if hasattr(stop, "bind"):  # a channel that also holds the arms itself (a server's watchdog)
            stop.bind(group)
        group.halt_when(stop.is_set)  # type: ignore[attr-defined]
    if recorder is None:
        feed = _watch(world, executor, pace, live)
    else:
        feed = _watch(world, executor, pace, live, recorder.live, recorder.image_gap_s)
    if tap is not None:
        world.tap = lambda t: tap(world, t)
    monitor = _monitor(world, executor, cfg, bus)
    t_start = world.t
    try:
        summary = executor.run(t_start + cfg.execution.time_limit_s, stop)
    finally:
        world.watch(None)
        if monitor is not None:
            monitor.detach()
    result = _result(spec, cfg, world, executor, labeller, summary, t_start, bound, wall0, record, stop)
    if feed is not None:
        result.recording_wall_s = feed.busy_s + float(getattr(recorder, "emit_s", 0.0))
    return result
