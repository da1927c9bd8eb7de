"""One trial on the simulated Raven II: wiring, time accounting, failure labelling, metrics.

A trial is a seeded scene, a calibration of the rig (made once and cached, as a technician
would before a day of trials), and execution until the surface is clear or the time limit.
This module is the one place besides the sim where the sim's truth is read: a
:class:`TruthLabeller` listens to the trial's events and, as each happens, compares what the
robot believed with what was true, labelling the paper's nine failure modes.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, get_args

import cv2
import numpy as np

from autonomy.config import Config, ExecutionConfig, profile, with_overrides
from autonomy.estimation import CalibratedEstimator, JointErrorModel, PaperEstimator
from autonomy.events import (
    DetectionsReviewed,
    Event,
    EventSink,
    FragmentAllocated,
    JawsCommanded,
    ListSink,
    Looked,
    NullSink,
    PickupChecked,
)
from autonomy.execution.arm_task import ArmTaskMachine, Attempt, drop_pose, grasp_poses, home_pose
from autonomy.execution.coordination import FragmentAllocator, ReceptacleToken
from autonomy.execution.mpc import Estimator, ExecutionSummary, MPCExecutor
from autonomy.geometry import invert
from autonomy.kinematics import ARMS, GRASP_OPEN, ArmSide, capsules, ik_nearest, jacobian, reach_grasp
from autonomy.live import LiveFeed, Pacer
from autonomy.perception.calibration import CalibrationError, StereoCalibration
from autonomy.perception.fragments import narrow_axis
from autonomy.perception.pipeline import Perception
from autonomy.planning.collision import segment_segment
from autonomy.ports import Supervisor
from autonomy.sim.world import SimWorld
from autonomy.trajectory import time_parameterize

FailureMode = Literal[
    "fragment_false_negative",
    "fragment_false_positive",
    "pickup_false_negative",
    "pickup_false_positive",
    "grasp_failure",
    "multiple_grasp",
    "pickup_failure",
    "drop_en_route",
    "dropoff_failure",
]
FAILURE_MODES: tuple[str, ...] = get_args(FailureMode)  # the paper's nine, in its order
MATCH_M = 0.008  # a detection within this of a true fragment (or inside its outline) is that fragment
OCCLUDED_M = 0.025  # a fragment this close (x-y) to a jaw may be hidden by it: not a false negative
DEFAULT_CALIBRATION = Path("out") / "calibration.json"
LIVE_RATE_HZ = 40.0  # a paced or watched trial is looked at this often (wall): above the console's 30 Hz
# target, since ticks that come in a burst (after a planner call, say) are dropped but one

Progress = Callable[[str], None]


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


@dataclass(frozen=True)
class Failure:
    """One failure-mode occurrence: when, which arm, which true fragment (or -1), what."""

    t: float
    arm: str
    mode: str
    fragment: int
    detail: str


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
            "collisions": self.collisions,
            "min_clearance_m": None if not np.isfinite(self.min_clearance_m) else round(self.min_clearance_m, 6),
            "motion_lower_bound_s": round(self.motion_lower_bound_s, 4),
            "lower_bound_ratio": (
                round(self.sim_seconds / self.motion_lower_bound_s, 4) if self.motion_lower_bound_s > 0 else None
            ),
            "stop_reason": self.summary.reason,
            "cycles": self.summary.cycles,
            "looks": self.summary.looks,
            "wall_seconds": round(self.wall_seconds, 2),
        }


# ---- calibration ------------------------------------------------------------------------------
def load_or_calibrate(
    path: Path | str | None, config: Config, progress: Progress | None = None, poses: int | None = None
) -> StereoCalibration:
    """The rig's calibration from ``path``, or made now on an empty copy of the rig and saved there."""
    from autonomy.rig_calibration import ERROR_POSES, calibrate_error_models, calibrate_sim_rig

    say = progress or (lambda _m: None)
    p = Path(path) if path is not None else DEFAULT_CALIBRATION
    serial = f"sim-stereo-{config.sim.rig.seed}"
    size = (config.sim.camera.width, config.sim.camera.height)
    if p.exists():
        calib = StereoCalibration.load(p, serial, size)
        if all(arm in calib.models for arm in ARMS):
            return calib
        say(f"{p} has no kinematic error models: calibrating again")
    say(f"calibrating the rig (once; saved to {p}) ...")
    world = SimWorld(replace(config.sim, scene=replace(config.sim.scene, fragments=0)), seed=0)
    calib = calibrate_sim_rig(world, progress=say)
    calibrate_error_models(world, calib, ERROR_POSES if poses is None else poses, progress=say)
    p.parent.mkdir(parents=True, exist_ok=True)
    calib.save(p)
    return calib


# ---- failure labelling (reads the sim's truth) --------------------------------------------------
class TruthLabeller:
    """An event sink that labels failure modes from the sim's truth as events arrive, then
    passes every event on."""

    def __init__(self, world: SimWorld, downstream: EventSink | None = None) -> None:
        self.world = world
        self.downstream = downstream or NullSink()
        self.failures: list[Failure] = []
        self._missed: set[int] = set()
        self._closed_at: dict[str, float] = {}
        self._released: list[tuple[float, str, int]] = []

    def _add(self, t: float, arm: str, mode: str, fragment: int, detail: str) -> None:
        self.failures.append(Failure(t, arm, mode, fragment, detail))

    def emit(self, event: Event) -> None:
        truth = self.world.truth
        if isinstance(event, DetectionsReviewed):
            jaws = [truth.T_world_gripper(a)[:2, 3] for a in ARMS]
            for fs in truth.fragments():
                if fs.status != "surface" or fs.fragment.id in self._missed:
                    continue
                c = fs.T_world_fragment[:2, 3]
                if any(np.linalg.norm(c - j) < OCCLUDED_M for j in jaws) or self._hidden(fs):
                    continue
                if not any(_matches(fs, np.array(p[:2])) for p in event.positions):
                    self._missed.add(fs.fragment.id)
                    self._add(
                        event.t, event.arm, "fragment_false_negative", fs.fragment.id, "on the surface, not detected"
                    )
        elif isinstance(event, FragmentAllocated):
            p = np.array([event.x, event.y])
            if not any(fs.status == "surface" and _matches(fs, p) for fs in truth.fragments()):
                self._add(
                    event.t, event.arm, "fragment_false_positive", -1, f"allocated ({event.x:.4f}, {event.y:.4f})"
                )
        elif isinstance(event, JawsCommanded):
            if event.closed:
                self._closed_at[event.arm] = event.t
            else:
                for fs in truth.fragments():
                    if fs.carried_by == event.arm and fs.status == "carried":
                        self._released.append((event.t, event.stage, fs.fragment.id))
        elif isinstance(event, PickupChecked):
            t_close = self._closed_at.get(event.arm, -np.inf)
            grasps = [g for g in truth.grasp_events() if g.arm == event.arm and g.t >= t_close - 1e-9]
            captured = set().union(*(g.captured for g in grasps)) if grasps else set()
            held = {fs.fragment.id for fs in truth.fragments() if fs.carried_by == event.arm}
            if not captured:
                self._add(event.t, event.arm, "grasp_failure", -1, "the jaws closed on nothing")
            elif len(captured) > 1:
                self._add(event.t, event.arm, "multiple_grasp", min(captured), f"fragments {sorted(captured)}")
            if held and not event.holding:
                self._add(event.t, event.arm, "pickup_false_negative", min(held), "held, but the check saw nothing")
            if not held and event.holding:
                self._add(event.t, event.arm, "pickup_false_positive", -1, "the check saw a fragment that is not held")
        self.downstream.emit(event)

    def _hidden(self, fs: Any) -> bool:
        """Whether a tool hides the fragment's top centre from either camera (the sight line from
        the camera passes through an arm's capsule): a frame that cannot show it is no miss."""
        truth = self.world.truth
        top = fs.T_world_fragment[:3, 3] + np.array([0.0, 0.0, fs.fragment.height])
        caps = [c for a in ARMS for c in capsules(truth.T_world_rcm(a), truth.joints(a), a, truth.grasp(a))]
        a, b = np.array([c.a for c in caps]), np.array([c.b for c in caps])
        radius = np.array([c.radius for c in caps])
        for cam in (truth.rig.left, truth.rig.right):
            o = np.broadcast_to(np.asarray(cam.centre, dtype=float), a.shape)
            if (segment_segment(o, np.broadcast_to(top, a.shape), a, b)[0] < radius).any():
                return True
        return False

    def finish(self) -> list[Failure]:
        """Failures only the fragments' later history tells: slips, drops, missed receptacles."""
        over_receptacle = {(fid, round(t, 6)) for t, stage, fid in self._released if stage == "release"}
        for fs in self.world.truth.fragments():
            fid = fs.fragment.id
            for t, what in fs.history:
                if what.startswith("slipped out on lifting"):
                    self._add(t, "", "pickup_failure", fid, what)
                elif what.startswith("slipped out while carried") and "on the worksurface" in what:
                    self._add(t, "", "drop_en_route", fid, what)
                elif "landed on the worksurface" in what and (
                    what.startswith("fell off the open jaw") or (fid, round(t, 6)) in over_receptacle
                ):
                    self._add(t, "", "dropoff_failure", fid, what)
        self.failures.sort(key=lambda f: f.t)
        return self.failures


def _matches(fs: Any, p: np.ndarray) -> bool:
    """A detected point belongs to a true fragment: near its centre or inside its outline."""
    T = fs.T_world_fragment
    if np.linalg.norm(T[:2, 3] - p) <= MATCH_M:
        return True
    local = np.linalg.inv(T[:2, :2]) @ (p - T[:2, 3])
    return cv2.pointPolygonTest(fs.fragment.outline.astype(np.float32), (float(local[0]), float(local[1])), False) >= 0


# ---- the motion lower bound ---------------------------------------------------------------------
def motion_lower_bound(world: SimWorld, arms: tuple[ArmSide, ...], cfg: ExecutionConfig) -> float:
    """Seconds the arms would need with perfect knowledge and no stops but at the jaws [s].

    Each arm moves straight in joint space through the same poses the task uses (over the
    fragment, down, lift, over the receptacle, and at the end home, where a trial ends) at the
    servo's limits, stopping only to close and open the jaws; fragments are shared out
    greedily as the allocator would (the arm that is free first takes its left-most or
    right-most), and the receptacle token is ignored.
    """
    sv = world.config.servo
    rec = world.scene.receptacle
    clocks = {arm: 0.0 for arm in arms}
    q_now = {arm: world.truth.joints(arm) for arm in arms}
    left = [fs.fragment for fs in world.truth.fragments() if fs.status == "surface"]
    jaw_s = GRASP_OPEN / sv.grasp_speed_rps

    def duration(arm: ArmSide, path: np.ndarray) -> float:
        def gain(q: np.ndarray, d: np.ndarray) -> float:
            return float(np.linalg.norm(jacobian(q, arm)[:3] @ d))

        traj = time_parameterize(
            path, np.asarray(sv.velocity_max), np.asarray(sv.accel_max), sv.tip_speed_mps, gain, sv.corner_blend_s
        )
        return float(traj.duration)

    while left:
        arm = min(arms, key=lambda a: clocks[a])
        f = min(left, key=lambda f: f.x) if arm == "left" else max(left, key=lambda f: f.x)
        left.remove(f)
        T_rcm = world.truth.T_world_rcm(arm)
        a, _ = narrow_axis(f.outline_world())  # the jaw angle perception would give, from the true outline
        poses = grasp_poses(arm, T_rcm, f.x, f.y, a, f.height, cfg, q_now[arm])
        drop = None if poses is None else drop_pose(arm, T_rcm, rec, a, cfg, poses[1][1])
        if poses is None or drop is None:
            continue
        above, down, T_lift = poses
        q_lift = ik_nearest(invert(T_rcm) @ T_lift, arm, down[1])
        clocks[arm] += duration(arm, np.array([q_now[arm], above[1], down[1]])) + jaw_s
        clocks[arm] += duration(arm, np.array([down[1], q_lift, drop[1]])) + jaw_s
        q_now[arm] = drop[1]
    for arm in arms:  # and back home, where the task ends
        home = home_pose(arm, world.truth.T_world_rcm(arm), cfg, q_now[arm])
        if home is not None and not np.allclose(home[1], q_now[arm]):
            clocks[arm] += duration(arm, np.array([q_now[arm], home[1]]))
    return max(clocks.values()) if clocks else 0.0


# ---- one trial ----------------------------------------------------------------------------------
def make_estimator(arm: ArmSide, calib: StereoCalibration, cfg: ExecutionConfig) -> Estimator:
    """The profile's estimator for one arm: the paper's adjustment matrices, or our calibrated filter."""
    if cfg.estimator == "adjustment":
        return PaperEstimator(arm, calib.T_world_rcm[arm], cfg.adjustment_alpha)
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


def run_trial(
    spec: TrialSpec,
    calib: StereoCalibration,
    sink: EventSink | None = None,
    supervisor: Supervisor | None = None,
    stop: object = None,
    config: Config | None = None,
    pace: float | None = None,
    live: Callable[[dict[str, Any]], None] | None = None,
) -> TrialResult:
    """Run one trial; events go to ``sink`` (after truth labelling) as they happen.

    ``pace``: hold sim time to this multiple of real time (a console trial a person follows);
    None runs as fast as the computer allows. ``live``: called with snapshots of belief and
    truth (:class:`autonomy.live.LiveFeed`), the first being the static scene.
    """
    wall0 = time.perf_counter()
    cfg = config or spec.config()
    world = SimWorld(cfg.sim, seed=spec.seed)
    active: tuple[ArmSide, ...] = ("left",) if spec.arms == 1 else ARMS
    for arm in ARMS:
        if arm not in active:
            park(world, arm)
    record = ListSink()
    labeller = TruthLabeller(world, _Tee(record, sink))
    estimators = {arm: make_estimator(arm, calib, cfg.execution) for arm in ARMS}
    perception = Perception(calib, cfg.perception, world.scene.receptacle)
    allocator = FragmentAllocator(labeller, attempts_per_spot=cfg.execution.attempts_per_spot)
    token = ReceptacleToken(labeller)
    machines = {
        arm: ArmTaskMachine(
            arm, calib.T_world_rcm[arm], world.scene.receptacle, allocator, token, cfg.execution, labeller
        )
        for arm in active
    }
    bound = motion_lower_bound(world, active, cfg.execution)
    executor = MPCExecutor(
        dict(world.arms),  # type: ignore[arg-type]
        world.camera,
        world.clock,
        perception,
        estimators,
        machines,
        world.scene.receptacle,
        cfg.execution,
        cfg.planning,
        supervisor,
        labeller,
        group=world,
    )
    watchers: list[Callable[[float], None]] = []
    if pace is not None:
        watchers.append(Pacer(pace))
    if live is not None:
        feed = LiveFeed(world, executor, live, LIVE_RATE_HZ)
        live(feed.static())
        watchers.append(feed)
    if watchers:

        def look(t: float) -> None:
            for w in watchers:
                w(t)

        world.watch(look, (pace or 1.0) / LIVE_RATE_HZ)
    t_start = world.t
    summary = executor.run(t_start + cfg.execution.time_limit_s, stop)
    world.watch(None)
    failures = labeller.finish()
    removed = sum(fs.status == "receptacle" for fs in world.truth.fragments())
    contacts = [
        {"t_start": c.t_start, "t_end": c.t_end, "a": c.a, "b": c.b, "kind": c.kind, "depth_m": c.depth}
        for c in world.truth.contacts()
    ]
    clearance = min(world.truth.min_clearance().values())
    attempts = sorted((a for m in machines.values() for a in m.attempts), key=lambda a: a.t_start)
    return TrialResult(
        spec,
        cfg,
        summary,
        summary.t_end - t_start,
        int(removed),
        failures,
        len(contacts),
        contacts,
        float(clearance),
        bound,
        attempts,
        time.perf_counter() - wall0,
        record.events,
    )


class _Tee:
    def __init__(self, *sinks: EventSink | None) -> None:
        self.sinks = [s for s in sinks if s is not None]

    def emit(self, event: Event) -> None:
        for s in self.sinks:
            s.emit(event)
