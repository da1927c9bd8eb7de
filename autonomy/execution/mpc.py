"""Model predictive control of one or two arms (paper, Sections V-B and V-C).

Each cycle: look (one stereo frame), update the estimators of the arms that are still, ask
their tasks what next, plan every arm that wants to move together (the centralized planner: an
arm that is not moving, or is moving, is an obstacle where it stands), have the supervisor
approve each plan, travel at most one step along it, and let time pass. The paper's lockstep
(``overlap`` off) waits until both arms are still, so the trial clock is charged the camera's
time, the measured (or fixed) compute of perception and planning, and the motion; an arm whose
step ended first waits at the planner barrier, and that wait is recorded. With ``overlap``
(ours) a cycle ends as soon as one arm is still: it looks, plans and steps while the other arm
moves on, provided the swept volumes of its step and of the other arm's step keep the arms'
margin whatever their timing (``autonomy.planning.separation``); otherwise it waits for it.

Plans are made in the arms' estimated true joints and turned into encoder commands through
the estimator's inverse, so that the true jaws follow the plan despite the cable errors. The
step is ``max_step_m`` of tip travel (the paper: 2.5 cm) or, with the ``uncertainty`` policy,
as far as the estimator predicts its error stays under ``step_sigma_m``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from autonomy.config import ExecutionConfig, PlanningConfig
from autonomy.estimation import Estimator
from autonomy.events import (
    ArmWaited,
    DetectionsReviewed,
    EventSink,
    JawsCommanded,
    Looked,
    ModeChanged,
    NullSink,
    PickupChecked,
    PlanComputed,
    PlanReviewed,
    StepExecuted,
)
from autonomy.execution.arm_task import ArmTaskMachine, Beliefs, Check, Intent, Jaws, Move, Wait, fragment_box
from autonomy.execution.coordination import PlannerBarrier
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import GRASP_OPEN, ArmSide, JointLimits, fk, tip_positions
from autonomy.perception.fragments import FragmentDetection
from autonomy.perception.markers import pickup_check
from autonomy.perception.pipeline import Detections, Perception
from autonomy.planning.arm_model import ArmGeometry
from autonomy.planning.collision import Box, receptacle_walls
from autonomy.planning.planner import Plan, plan
from autonomy.planning.problem import ArmTask, Problem
from autonomy.planning.separation import swept_clearance
from autonomy.ports import (
    ArmDriver,
    ArmGroup,
    ArmMode,
    AutoSupervisor,
    Clock,
    DetectionReview,
    PlanReview,
    StereoCamera,
    StereoFrame,
    Supervisor,
)
from autonomy.scene import Receptacle

SAME_FRAGMENT_M = 0.008  # detections this close to an arm's fragment are that fragment [m]
STILL_POLL_S = 0.01  # granularity of per-arm stop times [s]
PLAN_FAILURES_BEFORE_GIVING_UP = 3
STALL_CYCLES = 40
NEAR_SURFACE_STAGES = ("descend", "lift")
HOLD_BACK_M = 0.01  # an arm waiting for the token keeps its tip this far outside the receptacle [m]
REUSE_TOL_M = 0.001  # a path planned before runs when the arm is this near its start [m]
REUSE_TOL_DEG = 2.0  # ... and turned this little from it [deg]
DETOUR_FACTOR = 2.0  # a plan whose tip travels more than this times the straight distance wanders
DETOUR_SLACK_M = 0.005  # ... and this much more [m]
EXTRA_MARGIN_MAX = np.array([0.1, 0.1, 0.01, 0.3, 0.3, 0.3])  # at most this much more (rad; insertion m)
RECEPTACLE_MARGIN_M = 0.004  # detections over the receptacle grown by this are already removed [m]
UNDER_JAWS_M = 0.012  # detections this close (horizontally) to a low arm's jaws are not trusted [m]
UNDER_JAWS_Z_M = 0.03  # jaws lower than this hide what lies under them from one camera [m]
LIMIT_MARGIN = (
    0.02,
    0.02,
    0.002,
    0.05,
    0.05,
    0.05,
)  # kept inside the limits for the correction's change along a plan (rad; insertion m)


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
    """How far to travel along the plan before looking again [m] (see the module docstring).

    With the uncertainty policy the predicted error may grow to ``step_sigma_m`` or a third of
    the move's tolerance, whichever is larger: a move to the receptacle need not be as exact
    as a move onto a fragment.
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


@dataclass
class ArmAccount:
    """Where one arm's trial time went [s], as the paper's Table I splits it, and its plans."""

    perception: float = 0.0
    planning: float = 0.0
    movement: float = 0.0
    waiting: float = 0.0
    plans: int = 0
    steps: int = 0

    def add(self, kind: str, seconds: float) -> None:
        setattr(self, kind, getattr(self, kind) + seconds)


@dataclass
class ExecutionSummary:
    """How execution ended, and its accounting."""

    reason: str  # "clear", "time limit", "stalled"
    cycles: int
    accounts: dict[ArmSide, ArmAccount]
    t_end: float
    looks: int = 0
    plan_compute_s: list[float] = field(default_factory=list)


class MPCExecutor:
    """Runs the arms' task machines to completion by look-plan-step cycles."""

    def __init__(
        self,
        arms: ArmGroup,
        camera: StereoCamera,
        clock: Clock,
        perception: Perception,
        estimators: dict[ArmSide, Estimator],
        machines: dict[ArmSide, ArmTaskMachine],
        receptacle: Receptacle,
        execution: ExecutionConfig | None = None,
        planning: PlanningConfig | None = None,
        supervisor: Supervisor | None = None,
        sink: EventSink | None = None,
        camera_position: Array | None = None,
    ) -> None:
        drivers: dict[ArmSide, ArmDriver] = dict(arms.arms)
        self.drivers, self.camera, self.clock = drivers, camera, clock
        self.group = arms
        self.perception, self.est, self.machines = perception, estimators, machines
        self.receptacle = receptacle
        self.walls = receptacle_walls(receptacle)
        self.cfg = execution or ExecutionConfig()
        self.plan_cfg = planning or PlanningConfig()
        self.supervisor = supervisor or AutoSupervisor()
        self.sink = sink or NullSink()
        self.camera_position = camera_position if camera_position is not None else perception.calib.T_world_left[:3, 3]
        self.barrier = PlannerBarrier(self.sink)
        self.accounts = {arm: ArmAccount() for arm in machines}
        self.jaws_open = {arm: drivers[arm].grasp() > 0.5 * GRASP_OPEN for arm in drivers}
        self.modes: dict[ArmSide, str] = {arm: "auto" for arm in drivers}
        self._plan_failures = {arm: 0 for arm in drivers}
        # Per arm: (stage, extra margin) learned when a plan's commands left the real limits.
        self._extra_margin: dict[ArmSide, tuple[str, Array]] = {}
        self._busy_until: dict[ArmSide, float] = {}
        self._sweeping: dict[ArmSide, Array] = {}  # each arm's path under way (estimated true joints)
        self._blocked: set[ArmSide] = set()  # arms whose step this cycle would have come near a moving arm
        # Per arm, per stage: (target, path in estimated true joints) planned but not yet run.
        self._next: dict[ArmSide, dict[str, tuple[Array, Array]]] = {}
        self._low_jaws: dict[ArmSide, Array] = {}  # arms whose jaws hide the surface under them, at this look
        self.plan_compute_s: list[float] = []
        self.looks = 0
        self.last: Detections | None = None  # the last look's detections, and its frame (for a live view)
        self.last_frame: StereoFrame | None = None
        self.running_plans: dict[ArmSide, Array] = {}  # each arm's last plan that ran (estimated true joints)

    def under_way(self, arm: ArmSide) -> Array | None:
        """The step the arm is moving along now (estimated true joints), or None when it is still."""
        return self._sweeping.get(arm) if self.drivers[arm].is_moving() else None

    # ---- one cycle -------------------------------------------------------------------------
    def run(self, time_limit_s: float | None = None, stop: object = None) -> ExecutionSummary:
        """Cycle until every arm's task is idle with nothing left to fetch, or the time limit.

        ``stop``: an object with an ``is_set()`` method (a threading.Event) to end early.
        """
        limit = self.cfg.time_limit_s if time_limit_s is None else time_limit_s
        cycles = stalled = 0
        reason = "time limit"
        while self.clock.now() < limit:
            if stop is not None and stop.is_set():  # type: ignore[attr-defined]
                reason = "stopped"
                break
            cycles += 1
            progressed, done = self.cycle()
            if done:
                reason = "clear"
                break
            stalled = 0 if progressed else stalled + 1
            if stalled >= STALL_CYCLES and all(m == "auto" for m in self.modes.values()):
                reason = "stalled"
                break
        return ExecutionSummary(reason, cycles, self.accounts, self.clock.now(), self.looks, self.plan_compute_s)

    def cycle(self) -> tuple[bool, bool]:
        """One look-plan-step cycle of the arms that are still. Returns (something happened or
        is under way, every task is done)."""
        t0 = self.clock.now()
        ready = {arm for arm, drv in self.drivers.items() if not drv.is_moving()}
        frame, det = self._look(ready)
        t_sensed = self.clock.now()
        surface = self._surface_fragments(det)
        self._low_jaws = self._jaws_over_surface()
        fragments = tuple(d for d in surface if not self._under_jaws(d))  # the ones to choose from
        intents: dict[ArmSide, Intent] = {}
        manual: dict[ArmSide, ArmMode] = {}
        for arm in self.drivers:
            mode = self.supervisor.arm_mode(arm)
            if mode.mode != self.modes[arm]:
                self.modes[arm] = mode.mode
                self.sink.emit(ModeChanged(t_sensed, arm, mode.mode, mode.by))
                if mode.mode == "manual" and arm in self.machines:
                    jaws = self.machines[arm].hand_over(t_sensed)
                    if jaws is not None:
                        self._jaws(arm, jaws)
            if mode.mode == "manual":
                manual[arm] = mode
        for arm, mode in manual.items():
            if arm not in ready:
                continue
            if mode.closed is not None and mode.closed == self.jaws_open[arm]:
                self._jaws(arm, Jaws("manual", mode.closed))
            if mode.target is not None:
                tol = float(np.deg2rad(self.cfg.tol_deg))
                dp, dr = pose_error(self.est[arm].estimate(self.drivers[arm].joints()), mode.target)
                if dp > self.cfg.grasp_tol_m or dr > tol:  # there already (as far as the robot can tell): stay
                    intents[arm] = Move(
                        "manual", mode.target, self.cfg.grasp_tol_m, tol, None, speed_mps=mode.speed_mps
                    )
        reviewed = False
        # The token's holder goes first, so that an arm waiting for it can take it in the same look.
        order = sorted(self.machines.items(), key=lambda kv: kv[1].token.holder != kv[0])
        for arm, machine in order:
            if arm in manual or arm not in ready:
                continue
            if machine.stage in ("fetch", "idle") and not reviewed:
                fragments = self._review(arm, fragments, t_sensed)
                reviewed = True
            intents[arm] = self._intent(arm, frame, fragments, t_sensed)
        acted: set[ArmSide] = set()
        for arm, it in intents.items():
            if isinstance(it, Jaws):
                self._jaws(arm, it)
                acted.add(arm)
        moves = {arm: it for arm, it in intents.items() if isinstance(it, Move)}
        t_plan0 = self.clock.now()
        steps = self._plan_and_step(moves, surface, t_sensed, ready) if moves else {}
        t_planned = self.clock.now()
        acted |= set(steps)
        self._wait()
        t_end = self.clock.now()
        self._account(ready, intents, acted, steps, t0, t_sensed, t_plan0, t_planned, t_end)
        busy = any(drv.is_moving() for drv in self.drivers.values())
        # A person driving every arm (the human baseline) is done when the arms are still (a
        # manual arm at its target asks no step), nothing is left on the surface and no jaws
        # hold anything; otherwise autonomy is done when every task is.
        by_hand = (
            bool(self.machines)
            and set(self.machines) <= set(manual)
            and not busy
            and not steps
            and not surface
            and all(self.jaws_open[a] for a in manual)
        )
        autonomous = (
            not manual
            and not busy
            and all(m.finished for m in self.machines.values())
            and not any(isinstance(it, Move) for it in intents.values())
        )
        done = by_hand or autonomous
        return bool(acted) or busy, done

    # ---- sensing ---------------------------------------------------------------------------
    def _look(self, ready: set[ArmSide]) -> tuple[StereoFrame, Detections]:
        """One stereo frame; the estimators of the arms that are still take its gripper poses
        (a moving arm's joints, read after the latency, no longer match its pose in the frame)."""
        t0 = self.clock.now()
        frame = self.camera.capture()
        t_cam = self.clock.now() - t0
        det = self.perception.detect(frame)
        compute = det.timings["total"] if self.cfg.compute_charge == "measured" else self.cfg.fixed_perception_s
        self.clock.sleep(compute)
        self.looks += 1
        now = self.clock.now()
        seen = []
        for arm, drv in self.drivers.items():
            q = drv.joints()
            g = det.grippers[arm]
            if g.T_world_gripper is not None and arm in ready:
                self.est[arm].observe(g.T_world_gripper, q, now)
                seen.append(arm)
            else:
                self.est[arm].track(q)
        self.sink.emit(Looked(now, t_cam, compute, len(det.fragments), tuple(seen)))
        self.last, self.last_frame = det, frame
        return frame, det

    def _surface_fragments(self, det: Detections) -> tuple[FragmentDetection, ...]:
        """Detections that are fragments still to remove: not in the jaws (too high), and not over
        the receptacle (a stereo mismatch among the fragments already in it can put one above
        its floor)."""
        rec, m = self.receptacle, RECEPTACLE_MARGIN_M
        hx, hy = rec.size[0] / 2 + m, rec.size[1] / 2 + m

        def removed(d: FragmentDetection) -> bool:
            return abs(float(d.centroid[0]) - rec.centre[0]) < hx and abs(float(d.centroid[1]) - rec.centre[1]) < hy

        return tuple(d for d in det.fragments if float(d.centroid[2]) <= self.cfg.max_fragment_z_m and not removed(d))

    def _jaws_over_surface(self) -> dict[ArmSide, Array]:
        """World (x, y) of each arm's estimated jaws that are low enough to hide what lies under them."""
        out = {}
        for arm, drv in self.drivers.items():
            p = self.est[arm].estimate(drv.joints())[:3, 3]
            if p[2] < UNDER_JAWS_Z_M:
                out[arm] = p[:2]
        return out

    def _under_jaws(self, d: FragmentDetection, arms: list[ArmSide] | None = None) -> bool:
        """Whether a detection lies under an arm's low jaws (as they were at this cycle's look),
        which hide part of it from one camera, so that its stereo match, and so its place, are
        not to be trusted."""
        return any(
            float(np.hypot(*(d.centroid[:2] - p))) < UNDER_JAWS_M
            for arm, p in self._low_jaws.items()
            if arms is None or arm in arms
        )

    def _review(
        self, arm: ArmSide, fragments: tuple[FragmentDetection, ...], t: float
    ) -> tuple[FragmentDetection, ...]:
        """The supervisor's decision on the detections an arm is about to choose from."""
        positions = tuple((float(d.centroid[0]), float(d.centroid[1]), float(d.centroid[2])) for d in fragments)
        decision = self.supervisor.review_detections(DetectionReview(arm, positions, t))
        out = fragments
        if decision.action == "reject":
            out = ()
        elif decision.action == "edit":
            bad = [i for i in decision.drop if not 0 <= i < len(fragments)]
            if bad:
                raise ValueError(f"detection edit drops unknown indices {bad} of {len(fragments)} detections")
            kept = [d for i, d in enumerate(fragments) if i not in set(decision.drop)]
            out = tuple(kept) + tuple(_added_fragment(x, y) for x, y in decision.add)
        shown = tuple((float(d.centroid[0]), float(d.centroid[1]), float(d.centroid[2])) for d in out)
        self.sink.emit(DetectionsReviewed(t, arm, shown, decision.action, decision.by))
        return out

    def _intent(self, arm: ArmSide, frame: StereoFrame, fragments: tuple[FragmentDetection, ...], t: float) -> Intent:
        machine, drv, est = self.machines[arm], self.drivers[arm], self.est[arm]
        q = drv.joints()
        beliefs = Beliefs(t, est.estimate(q), q, fragments, self._limits(est.joint_estimate(q), q, arm))
        it = machine.intent(beliefs)
        if isinstance(it, Check):
            check = pickup_check(
                frame.left,
                frame.right,
                self.perception.calib,
                beliefs.T_gripper,
                drv.grasp(),
                self.perception.cfg,
            )
            self.sink.emit(PickupChecked(t, arm, check.holding, check.confidence))
            machine.pickup_checked(check.holding, t)
            it = machine.intent(beliefs)
        if isinstance(it, Move) and machine.over_budget():
            jaws = machine.move_failed(f"not at the {it.stage} pose after {self.cfg.max_plans_per_move} plans", t)
            return jaws if jaws is not None else machine.intent(beliefs)
        return it

    def _jaws(self, arm: ArmSide, it: Jaws) -> None:
        now = self.clock.now()
        self.sink.emit(JawsCommanded(now, arm, it.closed, it.stage))  # before: what the jaws held
        drv = self.drivers[arm]
        drv.set_grasp(it.closed)
        self.jaws_open[arm] = not it.closed
        self._started(arm, now, None)

    def _started(self, arm: ArmSide, now: float, path: Array | None) -> None:
        """An arm began an action at ``now``: when it will be still, and the path (estimated true
        joints) it sweeps meanwhile (its current configuration for a jaw action)."""
        drv = self.drivers[arm]
        self._busy_until[arm] = max(self._busy_until.get(arm, now), now + drv.remaining_s())
        if path is None:
            path = self.est[arm].joint_estimate(drv.joints())[None]
        self._sweeping[arm] = path

    # ---- planning and stepping -------------------------------------------------------------
    def _obstacles(self, surface: tuple[FragmentDetection, ...]) -> list[Box]:
        return self.walls + [fragment_box(d, f"fragment{i}") for i, d in enumerate(surface)]

    def _ignore(self, surface: tuple[FragmentDetection, ...], move: Move, arm: ArmSide) -> frozenset[str]:
        """The obstacles an arm's move may touch: its own fragment, seen where it was chosen or
        (part hidden, so misplaced) under the arm's own jaws."""
        if move.fragment is None:
            return frozenset()
        x, y = move.fragment
        return frozenset(
            f"fragment{i}"
            for i, d in enumerate(surface)
            if (float(d.centroid[0]) - x) ** 2 + (float(d.centroid[1]) - y) ** 2 <= SAME_FRAGMENT_M**2
            or self._under_jaws(d, [arm])
        )

    def _geometry(self, arm: ArmSide) -> ArmGeometry:
        opening = GRASP_OPEN if self.jaws_open[arm] else self.drivers[arm].grasp()
        return ArmGeometry(arm, self.est[arm].T_world_rcm, opening)

    def _task(
        self, arm: ArmSide, surface: tuple[FragmentDetection, ...], move: Move | None, q_true: Array, q_enc: Array
    ) -> ArmTask:
        if move is None:
            return ArmTask(self._geometry(arm), q_true, path=np.repeat(q_true[None], self.plan_cfg.waypoints, 0))
        limits = self._limits(q_true, q_enc, arm)
        return ArmTask(self._geometry(arm), q_true, move.target, ignore=self._ignore(surface, move, arm), limits=limits)

    def _limits(self, q_true: Array, q_enc: Array, arm: ArmSide | None = None) -> JointLimits:
        """One arm's joint limits in estimated true joints, so that its encoder commands keep the real ones.

        Commands are q_true minus the estimator's correction, so the limits move by the
        correction and shrink by a margin for its change along the path; they always contain
        where the arm is now.
        """
        base = JointLimits()
        corr = q_true - q_enc
        margin = np.asarray(LIMIT_MARGIN) + (self._extra_margin.get(arm, (None, 0.0))[1] if arm else 0.0)
        lo = np.minimum(base.lo() + corr + margin, q_true - 1e-6)
        hi = np.maximum(base.hi() + corr - margin, q_true + 1e-6)
        return JointLimits(tuple(lo), tuple(hi))

    def _planning_config(self, q_enc: dict) -> PlanningConfig:
        """The planner's settings for this cycle: the arms kept apart by ``margin_sigmas`` times
        their combined predicted tip error more than the margin (an estimator without one adds
        nothing), at most ``max_margin_growth_m``. Near the surface and the fragments the
        margin stays: the jaws must reach them, and the last look before a grasp is close by."""
        k = self.cfg.margin_sigmas
        if k <= 0:
            return self.plan_cfg
        now = self.clock.now()
        sigmas = [self.est[arm].sigma_m(q, now) for arm, q in q_enc.items()]
        growth = k * float(np.sqrt(sum(s * s for s in sigmas if np.isfinite(s))))
        growth = min(growth, self.cfg.max_margin_growth_m)
        return replace(self.plan_cfg, arm_extra_m=self.plan_cfg.arm_extra_m + growth)

    def _plan(
        self,
        moving: list[ArmSide],
        moves: dict[ArmSide, Move],
        surface: tuple[FragmentDetection, ...],
        obstacles: list[Box],
        q_true: dict,
        q_enc: dict,
        fixed: dict[ArmSide, Array] | None = None,
    ) -> Plan:
        """Plan the ``moving`` arms; the others stand where they are, or follow their ``fixed`` path."""
        fixed = fixed or {}
        tasks = [
            ArmTask(self._geometry(arm), q_true[arm], path=fixed[arm])
            if arm in fixed and arm not in moving
            else self._task(arm, surface, moves.get(arm) if arm in moving else None, q_true[arm], q_enc[arm])
            for arm in self.drivers
        ]
        if len(moving) == 1 and len(tasks) == 2:
            tasks.sort(key=lambda t: t.path is not None)  # the planned arm first
        return self._run_planner(moving, tasks, obstacles, q_enc)

    def _run_planner(self, arms: list[ArmSide], tasks: list[ArmTask], obstacles: list[Box], q_enc: dict) -> Plan:
        """One call of the planner, its compute charged to the clock and reported for ``arms``."""
        t0 = time.perf_counter()
        result = plan(tasks, obstacles, self._planning_config(q_enc), self.camera_position)
        measured = time.perf_counter() - t0
        compute = measured if self.cfg.compute_charge == "measured" else self.cfg.fixed_planning_s
        self.clock.sleep(compute)
        self.plan_compute_s.append(compute)
        for arm in arms:
            self.sink.emit(
                PlanComputed(
                    self.clock.now(), arm, result.status, result.compute_s, result.iterations, result.min_clearance_m
                )
            )
        return result

    def _plan_and_step(
        self, moves: dict[ArmSide, Move], surface: tuple[FragmentDetection, ...], t: float, ready: set[ArmSide]
    ) -> dict[ArmSide, float]:
        """Plan the arms that ask together (one at a time if that fails; an arm still moving is
        an obstacle where it stands now), step, return their travel [m]."""
        q_enc = {arm: drv.joints() for arm, drv in self.drivers.items()}
        q_true = {arm: self.est[arm].joint_estimate(q) for arm, q in q_enc.items()}
        obstacles = self._obstacles(surface)
        reused: dict[ArmSide, Array] = {}
        if self.cfg.overlap:
            for arm, mv in moves.items():
                path = self._reusable(arm, mv, q_true, q_enc, surface, obstacles)
                if path is not None:
                    reused[arm] = path
        to_plan = {arm: mv for arm, mv in moves.items() if arm not in reused}
        order = sorted(to_plan)
        planned: dict[ArmSide, Array] = {}
        coplanned = False  # the fresh plan was made around the other arm's kept path
        if order:
            result = self._plan(order, to_plan, surface, obstacles, q_true, q_enc, reused)
            coplanned = bool(reused) and result.ok
            if reused and not result.ok:  # against the other arm standing instead: it may wait
                result = self._plan(order, to_plan, surface, obstacles, q_true, q_enc)
            if result.ok:
                planned = {arm: result.paths[arm] for arm in order}
            else:
                for arm in order:
                    self._plan_failures[arm] += 1
                if len(order) == 2:  # each alone, the other holding still; the first that works moves
                    for arm in order:
                        solo = self._plan([arm], to_plan, surface, obstacles, q_true, q_enc)
                        if solo.ok:
                            planned = {arm: solo.paths[arm]}
                            break
                reason = f"{result.status}: {result.reason}"
                for arm in order:
                    if arm not in planned and self._plan_failures[arm] >= PLAN_FAILURES_BEFORE_GIVING_UP:
                        self._give_up(arm, reason, t)
        for arm in [a for a in planned if moves[a].stage in NEAR_SURFACE_STAGES and self._winds(a, planned[a])]:
            # A short move by the surface that wanders off is a poor local optimum, where the
            # error model is least sure and the jaws are nearest the surface: do not run it.
            del planned[arm]
            self._plan_failures[arm] += 1
            if self._plan_failures[arm] >= PLAN_FAILURES_BEFORE_GIVING_UP:
                self._give_up(arm, f"the {moves[arm].stage} plan wanders by the surface", t)
        fresh = set(planned)
        for arm in fresh:
            self._next[arm] = {}  # a new plan replaces whatever was left of the last one
        planned.update(reused)
        busy = [arm for arm in self.drivers if arm not in ready]
        travel = self._step(planned, moves, q_enc, busy, set(reused), coplanned) if planned else {}
        for arm in fresh & set(travel):
            then = moves[arm].then
            if then is not None and self.cfg.overlap:
                self._plan_then(arm, then, planned[arm][-1], surface, obstacles, q_true, q_enc)
        return travel

    def _reusable(
        self,
        arm: ArmSide,
        move: Move,
        q_true: dict,
        q_enc: dict,
        surface: tuple[FragmentDetection, ...],
        obstacles: list[Box],
    ) -> Array | None:
        """The path already planned for this move (the rest of a cut step, or the move planned
        with the one before), when the arm is where that path begins, within ``REUSE_TOL_M``
        and ``REUSE_TOL_DEG``, and the path still keeps every clearance from what is seen now.
        It then runs without planning again: better estimates need fewer plans."""
        entry = self._next.get(arm, {}).get(move.stage)
        if entry is None:
            return None
        target, path = entry
        est, q_now = self.est[arm], q_true[arm]
        ok = len(path) >= 2 and np.allclose(target, move.target, atol=1e-9)
        if ok:
            dp, dr = pose_error(est.T_world_rcm @ fk(q_now, arm), est.T_world_rcm @ fk(path[0], arm))
            ok = dp <= REUSE_TOL_M and dr <= np.deg2rad(REUSE_TOL_DEG)
        if ok:
            path = np.vstack([q_now[None], path[1:]])
            limits = self._limits(q_now, q_enc[arm], arm)
            ok = not any(limits.violations(q, tol=1e-6) for q in path[1:])
        if ok:
            task = ArmTask(
                self._geometry(arm), q_now, move.target, ignore=self._ignore(surface, move, arm), limits=limits
            )
            cfg = replace(self._planning_config(q_enc), waypoints=len(path))
            ok = Problem([task], obstacles, cfg, [path], self.camera_position).clearance([path])[1] >= 0.0
        if not ok:
            del self._next[arm][move.stage]
            return None
        return path  # kept until it runs: a step held back for the other arm may run at the next look

    def _plan_then(
        self,
        arm: ArmSide,
        then: Move,
        start: Array,
        surface: tuple[FragmentDetection, ...],
        obstacles: list[Box],
        q_true: dict,
        q_enc: dict,
    ) -> None:
        """Plan the moves after this one from where this one ends, while the arm moves, and keep
        them for when the arm arrives (the other arm an obstacle where it stands now). They are
        part of this look's plan: a plan counts once however many moves it covers."""
        limits = self._limits(q_true[arm], q_enc[arm], arm)
        if limits.violations(start, tol=1e-6):
            return
        task = ArmTask(self._geometry(arm), start, then.target, ignore=self._ignore(surface, then, arm), limits=limits)
        others = [self._task(o, surface, None, q_true[o], q_enc[o]) for o in self.drivers if o != arm]
        result = self._run_planner([arm], [task, *others], obstacles, q_enc)
        if not result.ok:
            return
        path = result.paths[arm]
        if then.stage in NEAR_SURFACE_STAGES and self._winds(arm, path):
            return
        self._next.setdefault(arm, {})[then.stage] = (then.target, path)
        if then.then is not None:  # and the move after that (the carry, then home), from the same look
            self._plan_then(arm, then.then, path[-1], surface, obstacles, q_true, q_enc)

    def _receptacle_edge(self, arm: ArmSide, path: Array) -> float:
        """Where along a path (fractional waypoint index) the tip comes within ``HOLD_BACK_M``
        of the receptacle's outline, seen from above; the path's end if it never does."""
        est, rec = self.est[arm], self.receptacle
        tips = tip_positions(path, arm, est.T_world_rcm)
        hx, hy = rec.size[0] / 2 + rec.wall_thickness + HOLD_BACK_M, rec.size[1] / 2 + rec.wall_thickness + HOLD_BACK_M
        inside = (np.abs(tips[:, 0] - rec.centre[0]) < hx) & (np.abs(tips[:, 1] - rec.centre[1]) < hy)
        if not inside.any():
            return float(len(path) - 1)
        k = int(np.argmax(inside))
        return float(max(k - 1, 0))

    def _winds(self, arm: ArmSide, path: Array) -> bool:
        """Whether a plan's tip travels more than ``DETOUR_FACTOR`` times the straight distance."""
        tips = tip_positions(path, arm, self.est[arm].T_world_rcm)
        travel = float(np.linalg.norm(np.diff(tips, axis=0), axis=1).sum())
        return travel > DETOUR_FACTOR * float(np.linalg.norm(tips[-1] - tips[0])) + DETOUR_SLACK_M

    def _step(
        self,
        planned: dict[ArmSide, Array],
        moves: dict[ArmSide, Move],
        q_enc: dict,
        busy: list[ArmSide],
        reused: set[ArmSide] | None = None,
        coplanned: bool = False,
    ) -> dict[ArmSide, float]:
        """Have the plans reviewed, cut them and run them.

        A plan made for two arms is safe only as a whole: both arms are cut at the same point
        along it and follow it in step (``ArmGroup``); if either arm's part is rejected or
        cannot be commanded, neither moves this cycle. With ``overlap``, steps whose swept
        volumes keep the arms' margin from each other (and from a moving arm's path) run each
        at its own pace and length; a step that would come nearer a moving arm waits for it.
        A ``reused`` path (planned before) is reviewed again but not counted as a plan, and
        runs only where it keeps the margin from the other arm whatever either does, or in step
        with a plan made around it (``coplanned``). Returns each arm's planned tip travel [m].
        """
        reused = reused or set()
        now = self.clock.now()
        commands: dict[ArmSide, Array] = {}
        ok = True
        for arm, path in planned.items():
            if arm in self._extra_margin and self._extra_margin[arm][0] != moves[arm].stage:
                del self._extra_margin[arm]  # a new move starts from the usual margin
            machine = self.machines.get(arm)
            if machine is not None and arm not in reused:
                machine.planned()
            if arm in self.accounts and arm not in reused:
                self.accounts[arm].plans += 1
            est = self.est[arm]
            decision = self.supervisor.review_plan(
                PlanReview(arm, path, est.estimate(q_enc[arm]), moves[arm].target, now)
            )
            self.sink.emit(PlanReviewed(now, arm, decision.action, decision.by))
            if decision.action != "approve":
                ok = False
                if machine is not None:
                    why = f"plan rejected by {decision.by}" + (f": {decision.note}" if decision.note else "")
                    jaws = machine.move_failed(why, now, rejected=True)
                    if jaws is not None:
                        self._jaws(arm, jaws)
                continue
            commands[arm] = _commands(est, path[1:], q_enc[arm])
            excess = _beyond_limits(commands[arm])
            if excess.max() > 0:
                # The correction changed along the plan more than the margin allowed for: plan
                # again with limits pulled in by what the commands overshot.
                ok = False
                _, extra = self._extra_margin.get(arm, (moves[arm].stage, np.zeros(6)))
                grown = np.minimum(extra + excess + 0.01 * (excess > 0), EXTRA_MARGIN_MAX)
                self._extra_margin[arm] = (moves[arm].stage, grown)
                self._plan_failures[arm] += 1
                if self._plan_failures[arm] >= PLAN_FAILURES_BEFORE_GIVING_UP:
                    self._give_up(arm, "the plan's commands leave the joint limits", now)
        if not ok:
            return {}
        cuts = {
            arm: index_at_travel(
                path,
                arm,
                self.est[arm].T_world_rcm,
                step_length(path, self.est[arm], commands[arm], self.cfg, now, moves[arm].tol_m),
            )
            for arm, path in planned.items()
        }
        for arm in [a for a in planned if moves[a].short_of_receptacle]:
            cuts[arm] = min(cuts[arm], self._receptacle_edge(arm, planned[arm]))
            if cuts[arm] <= 0.0:  # at the edge already: it waits there for the token, path kept
                self._next.setdefault(arm, {})[moves[arm].stage] = (moves[arm].target, planned[arm])
                del planned[arm], commands[arm], cuts[arm]
        if not planned:
            return {}
        together = len(planned) > 1
        if self.cfg.overlap:
            own = {arm: cut_at(path, cuts[arm]) for arm, path in planned.items()}
            margin = self._planning_config(q_enc).arm_margin_m
            near = []
            for arm in planned:
                for other in self.drivers:
                    if other == arm:
                        continue
                    if other in busy:
                        swept = self._sweeping[other]
                    elif arm in reused and other not in planned:  # planned before the other arm last moved
                        swept = self.est[other].joint_estimate(q_enc[other])[None]
                    else:
                        continue
                    if swept_clearance(self._geometry(arm), own[arm], self._geometry(other), swept) < margin:
                        near.append(arm)
                        if other not in busy:  # it stands in the way: plan around it at the next look
                            self._next.get(arm, {}).pop(moves[arm].stage, None)
            if near:
                self._blocked |= set(near)
                return {}
            if together:
                (a, pa), (b, pb) = own.items()
                together = swept_clearance(self._geometry(a), pa, self._geometry(b), pb) < margin
                if together and reused and not coplanned:
                    # Paths not planned together cannot run in step: the reused one waits, and
                    # both arms are planned together at the next look.
                    self._blocked |= reused
                    for arm in reused:
                        del planned[arm], commands[arm], cuts[arm]
                        self._next.get(arm, {}).pop(moves[arm].stage, None)
                    together = False
                    if not planned:
                        return {}
        if together:  # one cut for all: the shortest step any arm may take, as a fraction along the plan
            s = min(cuts.values())
            cuts = {arm: s for arm in planned}
        if min(cuts.values()) <= 0.0:
            return {}
        steps = {arm: cut_at(path, cuts[arm]) for arm, path in planned.items()}
        if self.cfg.overlap:
            for arm, path in planned.items():
                k = int(np.floor(cuts[arm]))
                ahead = self._next.setdefault(arm, {})
                if k < len(path) - 1:  # the rest of this plan, for the next look to continue
                    ahead[moves[arm].stage] = (moves[arm].target, np.vstack([steps[arm][-1:], path[k + 1 :]]))
                else:
                    ahead.pop(moves[arm].stage, None)
        cmds = {
            arm: _step_commands(planned[arm], steps[arm], commands[arm], self.est[arm], q_enc[arm]) for arm in planned
        }
        caps = {arm: moves[arm].speed_mps for arm in cmds}
        try:
            if together:  # in step, so the slowest cap holds for both
                assert self.group is not None
                self.group.follow_together(cmds, min((c for c in caps.values() if c is not None), default=None))
            else:
                for arm, cmd in cmds.items():
                    self.drivers[arm].follow(cmd, caps[arm])
        except ValueError as e:  # the driver refuses commands outside the joint limits
            for arm in cmds:
                self._give_up(arm, f"the arm refused the step: {e}", now)
            return {}
        self.running_plans.update(planned)
        for arm, step in steps.items():
            self._started(arm, now, step)
        travel: dict[ArmSide, float] = {}
        for arm, step in steps.items():
            self._plan_failures[arm] = 0
            machine = self.machines.get(arm)
            if machine is not None:
                machine.moved()
            travel[arm] = float(tip_travel(step, arm, self.est[arm].T_world_rcm)[-1])
        return travel

    def _give_up(self, arm: ArmSide, reason: str, t: float) -> None:
        self._plan_failures[arm] = 0
        self._next.pop(arm, None)
        self._extra_margin.pop(arm, None)
        machine = self.machines.get(arm)
        if machine is None:
            return
        jaws = machine.move_failed(reason, t)
        if jaws is not None:
            self._jaws(arm, jaws)

    def _wait(self) -> None:
        """Let time pass until every arm is still (the paper) or, with ``overlap``, until the
        first moving arm is still. Each action's timing says when; the drivers confirm it."""
        t_start = self.clock.now()
        moving = {arm for arm, drv in self.drivers.items() if drv.is_moving()}
        if not moving:
            return
        ends = [self._busy_until.get(arm, t_start) for arm in moving]
        target = min(ends) if self.cfg.overlap else max(ends)
        if target > t_start:
            self.clock.sleep(target - t_start)
        still = [not self.drivers[arm].is_moving() for arm in moving]
        while not (any(still) if self.cfg.overlap else all(still)):
            self.clock.sleep(STILL_POLL_S)
            now = self.clock.now()
            for arm in moving:  # ran longer than its timing said: it ends no earlier than now
                if self.drivers[arm].is_moving():
                    self._busy_until[arm] = max(self._busy_until.get(arm, now), now + self.drivers[arm].remaining_s())
            still = [not self.drivers[arm].is_moving() for arm in moving]
            if now - t_start > 120.0:
                raise RuntimeError("an arm kept moving for two minutes: the servo is stuck")

    def _account(
        self,
        ready: set[ArmSide],
        intents: dict[ArmSide, Intent],
        acted: set[ArmSide],
        travel: dict[ArmSide, float],
        t0: float,
        t_sensed: float,
        t_plan0: float,
        t_planned: float,
        t_end: float,
    ) -> None:
        """Split this cycle's time per arm into perception, planning, movement and waiting.

        An arm that was still at the cycle's start is charged the look and the planning, then
        its motion until it is still and the wait after it (at the barrier, in the paper's
        lockstep); an arm that was moving throughout is charged movement until it is still."""
        if not self.cfg.overlap:
            for arm in acted:
                self.barrier.arrive(arm, min(self._busy_until.get(arm, t_planned), t_end))
            if acted:
                self.barrier.release(t_end)
        for arm, acc in self.accounts.items():
            it = intents.get(arm)
            machine = self.machines[arm]
            attempt = machine.attempt
            until = min(self._busy_until.get(arm, t0), t_end)
            parts: dict[str, float]
            if arm not in ready:
                parts = {"movement": max(until - t0, 0.0), "waiting": t_end - max(until, t0)}
            elif arm in acted:
                parts = {
                    "perception": t_sensed - t0,
                    "planning": t_planned - t_plan0,
                    "movement": max(until - t_planned, 0.0),
                    "waiting": (t_plan0 - t_sensed) + (t_end - max(until, t_planned)),
                }
                acc.steps += 1
                if isinstance(it, Move) and arm in travel:
                    duration = max(self._busy_until.get(arm, t_planned) - t_planned, 0.0)
                    self.sink.emit(StepExecuted(t_end, arm, it.stage, travel[arm], duration, t_planned))
            elif isinstance(it, Wait) or it is None:
                parts = {"waiting": t_end - t0}
            else:  # wanted to move but got no plan this cycle, or its step would have come near the moving arm
                parts = {"perception": t_sensed - t0, "planning": t_planned - t_plan0, "waiting": t_end - t_planned}
                if arm in self._blocked and t_end > t_planned:
                    self.sink.emit(ArmWaited(t_end, arm, t_end - t_planned, "other arm in the way"))
            for kind, sec in parts.items():
                acc.add(kind, sec)
                if attempt is not None:
                    setattr(attempt, f"{kind}_s", getattr(attempt, f"{kind}_s") + sec)
        self._blocked.clear()


def _commands(est: Estimator, waypoints: Array, q_enc: Array) -> Array:
    """Encoder commands for joint waypoints in estimated joints, each seeded by the one before,
    so that an inverse through IK stays on the branch the arm is on."""
    out, seed = [], q_enc
    for qt in waypoints:
        seed = est.command_for(qt, seed)
        out.append(seed)
    return np.array(out)


def _step_commands(path: Array, step: Array, commands: Array, est: Estimator, q_enc: Array) -> Array:
    """Encoder commands for a step cut from ``path``: the plan's own (``commands``, one per
    waypoint after the start) for its whole waypoints, a new one only for a cut end."""
    n = len(step) - 1  # waypoints after the start
    if np.array_equal(step[-1], path[n]):
        return commands[:n]
    seed = commands[n - 2] if n >= 2 else q_enc
    return np.vstack([commands[: n - 1], est.command_for(step[-1], seed)])


def _beyond_limits(commands: Array) -> Array:
    """How far encoder commands (N, 6) go beyond the joint limits, per joint (0 where within)."""
    lim = JointLimits()
    return np.maximum(np.maximum(lim.lo() - commands, commands - lim.hi()).max(axis=0), 0.0)


def _added_fragment(x: float, y: float, size: float = 0.01, height: float = 0.005) -> FragmentDetection:
    """A fragment a person marked by position: a square of ``size`` at (x, y), jaws along x."""
    h = size / 2
    outline = np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]])
    c = np.array([x, y, height])
    return FragmentDetection(c, np.array([x, y, height / 2]), 0.0, outline, (size, size), np.zeros(2), np.zeros(2))
