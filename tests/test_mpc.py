"""The MPC executor on the simulated robot: look, estimate, plan, step; supervision and accounting."""

from dataclasses import replace

import numpy as np
import pytest

from autonomy.config import ExecutionConfig, PlanningConfig, SimConfig, profile
from autonomy.events import ListSink, PlanComputed, PlanReviewed
from autonomy.execution.arm_task import ArmTaskMachine
from autonomy.execution.coordination import FragmentAllocator, ReceptacleToken
from autonomy.execution.mpc import MPCExecutor
from autonomy.execution.steps import step_length, tip_travel, truncate
from autonomy.harness.trial import make_estimator, park
from autonomy.kinematics import ARMS, fk, reach_grasp
from autonomy.perception.pipeline import Perception
from autonomy.ports import ArmMode, AutoSupervisor, PlanDecision


def test_truncate_cuts_at_the_travel_limit():
    from autonomy.scene import nominal_mount

    T = nominal_mount(SimConfig().rig, "left")
    q0 = reach_grasp("left", T, -0.03, 0.0, 0.0, 0.02)[1]
    q1 = reach_grasp("left", T, 0.03, 0.04, 0.0, 0.02, q0)[1]
    path = q0 + np.linspace(0, 1, 11)[:, None] * (q1 - q0)
    cut = truncate(path, "left", T, 0.025)
    tips = np.array([(T @ fk(q, "left"))[:3, 3] for q in cut])
    # The last piece is cut in joint space, so the tip lands within a tenth of a millimetre.
    assert np.sum(np.linalg.norm(np.diff(tips, axis=0), axis=1)) == pytest.approx(0.025, abs=1e-4)
    assert len(cut) < len(path)


class _Sigma:
    """A stand-in estimator whose predicted error grows by 0.2 mm per waypoint."""

    arm = "left"

    def __init__(self, T):
        self.T_world_rcm = T

    def sigma_m(self, q, t):
        return 0.0002 * (1 + int(round(q[0] * 1000)))


def test_the_uncertainty_policy_stops_where_the_predicted_error_passes_its_bound():
    from autonomy.scene import nominal_mount

    T = nominal_mount(SimConfig().rig, "left")
    q0 = reach_grasp("left", T, -0.03, 0.0, 0.0, 0.02)[1]
    q1 = reach_grasp("left", T, 0.03, 0.04, 0.0, 0.02, q0)[1]
    path = q0 + np.linspace(0, 1, 11)[:, None] * (q1 - q0)
    commands = np.zeros((10, 6))
    commands[:, 0] = np.arange(10) / 1000  # sigma 0.2, 0.4, 0.6 ... mm
    travelled = tip_travel(path, "left", T)
    fixed = ExecutionConfig(max_step_m=0.025)
    assert step_length(path, _Sigma(T), commands, fixed, 0.0, 0.001) == 0.025
    ours = ExecutionConfig(step_policy="uncertainty", max_step_m=0.5, min_step_m=0.001, step_sigma_m=0.0005)
    # Waypoints 1 and 2 predict 0.2 and 0.4 mm: the step ends at waypoint 2.
    assert step_length(path, _Sigma(T), commands, ours, 0.0, 0.001) == pytest.approx(travelled[2])
    # A loose tolerance (drop over the receptacle, 4 mm) allows up to 4/3 mm: waypoint 6.
    assert step_length(path, _Sigma(T), commands, ours, 0.0, 0.004) == pytest.approx(travelled[6])


def executor_for(world, calib, arms=("left",), supervisor=None, sink=None, cfg=None):
    """An executor wired to a sim world with the fast profile's estimator and the real perception."""
    cfg = cfg or replace(profile("fast").execution, compute_charge="fixed")
    sink = sink if sink is not None else ListSink()
    allocator, token = FragmentAllocator(sink), ReceptacleToken(sink)
    machines = {
        a: ArmTaskMachine(a, calib.T_world_rcm[a], world.scene.receptacle, allocator, token, cfg, sink) for a in arms
    }
    for a in ARMS:
        if a not in arms:
            park(world, a)
    return MPCExecutor(
        world.arm_group(),
        world.camera,
        world.clock,
        Perception(calib, None, world.scene.receptacle),
        {a: make_estimator(a, calib, cfg) for a in ARMS},
        machines,
        world.scene.receptacle,
        cfg,
        PlanningConfig(),
        supervisor or AutoSupervisor(),
        sink,
    )


@pytest.mark.slow
def test_one_arm_clears_two_fragments_left_most_first_with_no_contact(calibrated_rig, make_world):
    from conftest import rect

    from autonomy.events import FragmentAllocated
    from autonomy.scene import Fragment

    frags = [
        Fragment(0, rect(0.010, 0.007), 0.004, -0.035, 0.035, 0.4),
        Fragment(1, rect(0.008, 0.008), 0.005, -0.01, 0.01, 1.1),
    ]
    world = make_world(frags, seed=14)
    sink = ListSink()
    ex = executor_for(world, calibrated_rig, sink=sink)
    summary = ex.run(300.0)
    assert summary.reason == "clear"
    assert all(f.status == "receptacle" for f in world.truth.fragments())
    assert world.truth.contacts() == []
    firsts = [e.x for e in sink.of(FragmentAllocated)]
    assert firsts[:2] == [pytest.approx(-0.035, abs=0.002), pytest.approx(-0.01, abs=0.002)]
    # Every second of the trial is accounted to exactly one of the four kinds.
    acc = summary.accounts["left"]
    assert acc.perception + acc.planning + acc.movement + acc.waiting == pytest.approx(
        world.t - ex_start(sink), abs=1e-6
    )


def ex_start(sink):
    """Trial time at the first event of the run (the first look)."""
    from autonomy.events import Looked

    first = sink.of(Looked)[0]
    return first.t - first.camera_s - first.compute_s


@pytest.mark.slow
def test_a_rejected_plan_is_not_run_and_the_arm_gives_the_fragment_up(calibrated_rig, make_world):
    from conftest import rect

    from autonomy.events import AttemptEnded
    from autonomy.scene import Fragment

    class Surgeon(AutoSupervisor):
        def __init__(self):
            self.seen = []

        def review_plan(self, review):
            self.seen.append(review)
            return PlanDecision("reject", "surgeon", "too close to the vessel")

    world = make_world([Fragment(0, rect(0.010, 0.007), 0.004, -0.03, 0.03, 0.4)], seed=13)
    sink, surgeon = ListSink(), Surgeon()
    ex = executor_for(world, calibrated_rig, supervisor=surgeon, sink=sink)
    q_before = world.truth.motor_joints("left")
    for _ in range(3):
        ex.cycle()
    np.testing.assert_allclose(world.truth.motor_joints("left"), q_before, atol=1e-12)  # no motor moved
    assert len(surgeon.seen) == 3 and surgeon.seen[0].path.shape[1] == 6
    assert [e.action for e in sink.of(PlanReviewed)] == ["reject"] * 3
    assert len(sink.of(PlanComputed)) == 3
    (ended,) = sink.of(AttemptEnded)  # the third rejection in a row ends the attempt
    assert not ended.removed and "rejected by surgeon: too close" in ended.reason
    with pytest.raises(ValueError, match="approve"):
        PlanDecision("maybe")


@pytest.mark.slow
def test_a_manual_arm_goes_where_the_person_points_while_the_other_works(calibrated_rig, make_world):
    from conftest import rect

    from autonomy.events import ModeChanged, StepExecuted
    from autonomy.geometry import pose_error
    from autonomy.scene import Fragment

    target = reach_grasp("right", calibrated_rig.T_world_rcm["right"], 0.05, 0.045, np.pi / 2, 0.03)[0]
    slow = 0.02  # the person's tip-speed cap [m/s], below the arm's 0.05

    class Teleop(AutoSupervisor):
        def arm_mode(self, arm):
            return ArmMode("manual", target, None, "surgeon", slow) if arm == "right" else ArmMode()

    world = make_world([Fragment(0, rect(0.010, 0.007), 0.004, -0.035, 0.03, 0.4)], seed=15)
    sink = ListSink()
    ex = executor_for(world, calibrated_rig, arms=ARMS, supervisor=Teleop(), sink=sink)
    for _ in range(8):
        ex.cycle()
    dp, _ = pose_error(world.truth.T_world_gripper("right"), target)
    assert dp < 0.003  # the manual arm reached the person's target through the cameras
    assert [(e.arm, e.mode) for e in sink.of(ModeChanged)] == [("right", "manual")]
    steps = [e for e in sink.of(StepExecuted) if e.arm == "right"]
    assert steps and all(e.duration_s >= e.travel_m / slow for e in steps)  # never faster than the cap
    assert ex.machines["left"].stage not in ("fetch",)  # the left arm kept working meanwhile
    assert world.truth.contacts() == []


@pytest.mark.slow
def test_with_overlap_an_arm_steps_while_the_other_moves_and_every_second_is_accounted(calibrated_rig, make_world):
    from conftest import rect

    from autonomy.events import StepExecuted
    from autonomy.scene import Fragment

    frags = [
        Fragment(0, rect(0.010, 0.007), 0.004, -0.045, 0.035, 0.4),
        Fragment(1, rect(0.008, 0.008), 0.005, 0.045, 0.02, 1.1),
    ]
    world = make_world(frags, seed=16)
    sink = ListSink()
    ex = executor_for(world, calibrated_rig, arms=ARMS, sink=sink)
    assert ex.cfg.overlap
    summary = ex.run(300.0)
    assert summary.reason == "clear"
    assert all(f.status == "receptacle" for f in world.truth.fragments())
    assert world.truth.contacts() == []
    steps = sink.of(StepExecuted)
    spans = {arm: [(e.t_start, e.t_start + e.duration_s) for e in steps if e.arm == arm] for arm in ARMS}
    # Some step of one arm began strictly inside a step of the other: they did not move in lockstep.
    overlapped = [
        (a, s)
        for a in ARMS
        for s, _ in spans[a]
        for b in ARMS
        if b != a
        for s2, e2 in spans[b]
        if s2 + 1e-6 < s < e2 - 1e-6
    ]
    assert overlapped
    t0 = ex_start(sink)
    for arm in ARMS:
        acc = summary.accounts[arm]
        assert acc.perception + acc.planning + acc.movement + acc.waiting == pytest.approx(world.t - t0, abs=1e-6)
        # Movement is the arm's own motion: the sum of its steps' and jaw actions' times, no more.
        assert acc.movement >= sum(e - s for s, e in spans[arm]) - 1e-6


@pytest.mark.slow
def test_every_path_that_runs_is_reviewed_and_a_reused_one_is_not_counted_as_a_plan(calibrated_rig, make_world):
    from conftest import rect

    from autonomy.events import StepExecuted
    from autonomy.scene import Fragment

    class Counting(AutoSupervisor):
        def __init__(self):
            self.reviews = 0

        def review_plan(self, review):
            self.reviews += 1
            return super().review_plan(review)

    world = make_world([Fragment(0, rect(0.010, 0.007), 0.004, -0.035, 0.03, 0.4)], seed=18)
    sink, sup = ListSink(), Counting()
    ex = executor_for(world, calibrated_rig, supervisor=sup, sink=sink)
    summary = ex.run(300.0)
    assert summary.reason == "clear"
    steps = len(sink.of(StepExecuted))
    assert sup.reviews >= steps  # nothing ran unreviewed
    # Approach and descent, lift and carry (and home after it) were each planned once.
    assert summary.accounts["left"].plans < steps
    assert summary.accounts["left"].plans == 2


@pytest.mark.slow
def test_a_person_driving_every_arm_is_a_timed_trial_that_ends_when_the_surface_is_clear(calibrated_rig, make_world):
    """The paper's human baseline: both arms by hand (here a scripted person who sees the truth)."""
    from conftest import rect

    from autonomy.execution.poses import drop_pose, grasp_poses
    from autonomy.perception.fragments import narrow_axis
    from autonomy.scene import Fragment

    frag = Fragment(0, rect(0.010, 0.006), 0.004, 0.02, 0.01, 0.3)
    world = make_world([frag], seed=21)
    cfg = replace(profile("fast").execution, compute_charge="fixed")
    T_rcm = calibrated_rig.T_world_rcm["left"]
    seed_q = world.truth.joints("left")
    (above, _), (down, _), lifted = grasp_poses(
        "left", T_rcm, frag.x, frag.y, narrow_axis(np.asarray(frag.outline))[0] + frag.yaw, frag.height, cfg, seed_q
    )
    drop = drop_pose("left", T_rcm, world.scene.receptacle, np.pi / 2, cfg, seed_q)[0]
    script = [(above, False), (down, False), (down, True), (lifted, True), (drop, True), (drop, False)]

    class Person(AutoSupervisor):
        """Goes to each pose of the script in turn, once the true jaws are there."""

        step = 0

        def arm_mode(self, arm):
            if arm == "right":
                return ArmMode("manual", None, None, "person")
            target, closed = script[min(self.step, len(script) - 1)]
            dp = np.linalg.norm(world.truth.T_world_gripper("left")[:3, 3] - target[:3, 3])
            if dp < 0.0025 and not world.arms["left"].is_moving() and self.step < len(script) - 1:
                self.step += 1
                target, closed = script[self.step]
            return ArmMode("manual", target, closed, "person")

    sink = ListSink()
    ex = executor_for(world, calibrated_rig, arms=ARMS, supervisor=Person(), sink=sink, cfg=cfg)
    summary = ex.run(120.0)
    assert summary.reason == "clear"  # ended by itself, not by the time limit
    assert [fs.status for fs in world.truth.fragments()] == ["receptacle"]
    assert 0 < summary.t_end < 120.0 and world.truth.contacts() == []


@pytest.mark.slow
def test_a_question_about_one_arm_holds_that_arm_only(calibrated_rig, make_world):
    """The left arm's plan waits for a person; time goes on, the right arm follows its person's
    target meanwhile, and once the answer comes the left arm runs the plan it was asked about."""
    from conftest import rect
    from fakes import FakeSupervisor

    from autonomy.events import ModeChanged, StepExecuted
    from autonomy.geometry import pose_error
    from autonomy.ports import PlanDecision
    from autonomy.scene import Fragment

    target = reach_grasp("right", calibrated_rig.T_world_rcm["right"], 0.05, 0.045, np.pi / 2, 0.03)[0]
    sup = FakeSupervisor(auto_detections=True)
    sup.modes["right"] = ArmMode("manual", target, None, "operator")
    world = make_world([Fragment(0, rect(0.010, 0.007), 0.004, -0.035, 0.03, 0.4)], seed=15)
    sink = ListSink()
    ex = executor_for(world, calibrated_rig, arms=ARMS, supervisor=sup, sink=sink)
    t0 = world.t
    for _ in range(12):
        ex.cycle()
    plans = [q for q in sup.asked if hasattr(q.review, "path")]
    assert len(plans) == 1 and plans[0].review.arm == "left" and ex.slots["left"].held
    assert not [e for e in sink.of(StepExecuted) if e.arm == "left"]  # held: the left arm has not moved
    right = [e for e in sink.of(StepExecuted) if e.arm == "right"]
    assert right and all(e.stage == "manual" for e in right) and world.t > t0 + 1.0
    assert [(e.arm, e.mode) for e in sink.of(ModeChanged)] == [("right", "manual")]
    assert pose_error(world.truth.T_world_gripper("right"), target)[0] < 0.003  # it got there meanwhile
    plans[0].answer(PlanDecision("approve", "surgeon"))
    for _ in range(4):
        ex.cycle()
    left = [e for e in sink.of(StepExecuted) if e.arm == "left"]
    assert left and left[0].stage == "approach"  # the approved plan ran, not asked about again
    later = [q.review for q in sup.asked if hasattr(q.review, "path")][1:]
    assert all(not np.allclose(r.T_target, plans[0].review.T_target) for r in later)  # only the next moves ask
    assert world.truth.contacts() == []


@pytest.mark.slow
def test_both_arms_take_one_answer_about_the_detections_and_the_trial_ends_when_it_comes(calibrated_rig, make_world):
    """One question about the detections at a time, whichever arm asks: the other arm waits for
    the same answer, and a surface left clear ends the trial once the person has said so."""
    from fakes import FakeSupervisor

    from autonomy.ports import DetectionDecision

    sup = FakeSupervisor(auto_plans=True)
    world = make_world([], seed=19)
    ex = executor_for(world, calibrated_rig, arms=ARMS, supervisor=sup)
    most = 0
    for _ in range(200):
        progressed, done = ex.cycle()
        if done:
            break
        most = max(most, len(sup.waiting()))
        for q in sup.waiting():
            q.answer(DetectionDecision("approve", "surgeon"))
    assert done and most == 1 and all(not s.held for s in ex.slots.values())


@pytest.mark.slow
def test_two_halves_of_one_plan_approved_later_run_together_in_lockstep(calibrated_rig, make_world):
    """The paper's lockstep plans both arms at once; both halves wait for a person, both are
    approved, and the plan runs as it was made: in step, without being planned or asked again."""
    from conftest import rect
    from fakes import FakeSupervisor

    from autonomy.events import StepExecuted
    from autonomy.ports import PlanDecision
    from autonomy.scene import Fragment

    frags = [
        Fragment(0, rect(0.010, 0.007), 0.004, -0.045, 0.035, 0.4),
        Fragment(1, rect(0.008, 0.008), 0.005, 0.045, 0.02, 1.1),
    ]
    world = make_world(frags, seed=16)
    sup, sink = FakeSupervisor(auto_detections=True), ListSink()
    cfg = replace(profile("paper").execution, compute_charge="fixed", estimator="calibrated")
    ex = executor_for(world, calibrated_rig, arms=ARMS, supervisor=sup, sink=sink, cfg=cfg)
    assert not ex.schedule.keeps_paths  # lockstep
    for _ in range(6):
        ex.cycle()
        if len(sup.waiting()) == 2:
            break
    plans = sup.waiting()
    assert sorted(q.review.arm for q in plans) == ["left", "right"] and not sink.of(StepExecuted)
    for q in plans:
        q.answer(PlanDecision("approve", "surgeon"))
    computed = len(sink.of(PlanComputed))
    ex.cycle()
    steps = sink.of(StepExecuted)
    assert sorted(e.arm for e in steps) == ["left", "right"] and len({e.t_start for e in steps}) == 1  # in step
    assert len(sink.of(PlanComputed)) == computed and len(sup.asked) == len(plans) + 1  # nothing planned or asked again


@pytest.mark.slow
def test_the_lift_is_planned_from_the_look_before_the_jaws_closed(calibrated_rig, make_world):
    """``fast`` (``look_after_close`` off) lifts without a new frame after the jaws close: the
    arm stood still through the closing. Every fragment is still held at the pickup check and
    removed with no contact; the paper's way looks once in between, and lifts that much later."""
    from conftest import rect

    from autonomy.events import JawsCommanded, Looked, PickupChecked, StepExecuted
    from autonomy.scene import Fragment

    frags = [
        Fragment(0, rect(0.010, 0.007), 0.004, -0.035, 0.035, 0.4),
        Fragment(1, rect(0.008, 0.008), 0.005, -0.01, 0.01, 1.1),
    ]
    gaps = {}
    for look in (False, True):
        world = make_world(frags, seed=14)
        sink = ListSink()
        cfg = replace(profile("fast").execution, compute_charge="fixed", look_after_close=look)
        assert executor_for(world, calibrated_rig, sink=sink, cfg=cfg).run(300.0).reason == "clear"
        assert all(f.status == "receptacle" for f in world.truth.fragments()) and world.truth.contacts() == []
        assert [c.holding for c in sink.of(PickupChecked)] == [True, True]
        closes = [e.t for e in sink.of(JawsCommanded) if e.stage == "close"]
        lifts = [e.t_start for e in sink.of(StepExecuted) if e.stage == "lift"]
        assert len(closes) == 2 and len(lifts) >= 2
        for tc in closes:
            gaps.setdefault(look, []).append(min(t for t in lifts if t > tc) - tc)
        between, count = [], None  # the looks from each closing to the lift's plan, in the order they came
        for e in sink.events:
            if isinstance(e, JawsCommanded) and e.stage == "close":
                count = 0
            elif isinstance(e, Looked) and count is not None:
                count += 1
            elif isinstance(e, PlanComputed) and count is not None:
                between.append(count)
                count = None
        assert between == ([1, 1] if look else [0, 0])
    latency = make_world(frags, seed=14).config.camera.latency_s
    assert all(a + latency < b for a, b in zip(gaps[False], gaps[True]))
