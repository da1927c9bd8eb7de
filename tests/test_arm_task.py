"""The arm's task state machine through each stage, each failure and its recovery (constructed cases)."""

import numpy as np
import pytest

from autonomy.config import ExecutionConfig, SimConfig
from autonomy.events import AttemptEnded, ListSink, StageEntered
from autonomy.execution.arm_task import ArmTaskMachine, Beliefs, Check, Jaws, Move, Wait
from autonomy.execution.coordination import FragmentAllocator, ReceptacleToken
from autonomy.perception.fragments import FragmentDetection
from autonomy.scene import nominal_mount
from autonomy.sim.scene_gen import generate_scene
from autonomy.sim.world import home_joints

CFG = ExecutionConfig()
REC = generate_scene(SimConfig().scene, 0).receptacle


def det(x, y, top=0.005, angle=0.3):
    h = 0.005
    outline = np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]])
    return FragmentDetection(
        np.array([x, y, top]), np.array([x, y, top / 2]), angle, outline, (0.01, 0.01), np.zeros(2), np.zeros(2)
    )


def machine(arm="left", allocator=None, token=None, sink=None):
    sink = sink if sink is not None else ListSink()
    return ArmTaskMachine(
        arm,
        nominal_mount(SimConfig().rig, arm),
        REC,
        allocator or FragmentAllocator(sink),
        token or ReceptacleToken(sink),
        CFG,
        sink,
    )


Q0 = {arm: home_joints(arm, SimConfig()) for arm in ("left", "right")}


def at(T, t, frags=(), q=None, arm="left"):
    """Beliefs with the jaws exactly at pose T (the executor reports where the estimate is)."""
    return Beliefs(t, T, Q0[arm] if q is None else q, tuple(frags))


def far(t, frags=(), arm="left"):
    T = np.eye(4)
    T[:3, 3] = (-0.1 if arm == "left" else 0.1, 0.1, 0.1)
    return Beliefs(t, T, Q0[arm], tuple(frags))


def test_the_whole_task_in_order_and_the_token_goes_back_after_release():
    sink = ListSink()
    token = ReceptacleToken(sink)
    m = machine(token=token, sink=sink)
    frags = [det(-0.03, 0.03)]
    it = m.intent(far(0.0, frags))
    assert isinstance(it, Move) and it.stage == "approach" and it.fragment is None
    it = m.intent(at(it.target, 1.0, frags))
    assert isinstance(it, Move) and it.stage == "descend" and it.fragment == pytest.approx((-0.03, 0.03))
    assert it.target[2, 3] < 0.01  # jaws around the fragment, just above the surface
    it = m.intent(at(it.target, 2.0, frags))
    assert isinstance(it, Jaws) and it.closed
    it = m.intent(at(it.target if isinstance(it, Move) else m._poses.down, 3.0, frags))
    assert isinstance(it, Move) and it.stage == "lift"
    it = m.intent(at(it.target, 4.0, frags))
    assert isinstance(it, Check)
    m.pickup_checked(True, 4.0)
    it = m.intent(at(m._poses.lift, 4.0, frags))
    assert isinstance(it, Move) and it.stage == "carry" and token.holder == "left"
    assert REC.contains(it.target[:2, 3])
    it = m.intent(at(it.target, 6.0, frags))
    assert isinstance(it, Jaws) and not it.closed and it.stage == "release"
    assert token.holder == "left"  # still over the receptacle as the jaws open
    (ended,) = sink.of(AttemptEnded)
    assert ended.removed
    # Nothing left on the surface: the token goes back and the arm heads home, then idles.
    it = m.intent(far(7.0))
    assert token.holder is None
    assert isinstance(it, Move) and it.stage == "home"
    it = m.intent(at(it.target, 9.0))
    assert isinstance(it, Wait) and it.reason == "idle" and m.finished
    stages = [e.stage for e in sink.of(StageEntered)]
    assert stages == [
        "approach",
        "descend",
        "close",
        "lift",
        "check",
        "token",
        "carry",
        "release",
        "fetch",
        "home",
        "idle",
    ]


def run_to_check(m, frags, t=0.0):
    it = m.intent(far(t, frags))
    for _ in range(4):
        if isinstance(it, Check):
            return it
        target = it.target if isinstance(it, Move) else m._poses.down
        it = m.intent(at(target, t, frags))
    return it


def test_an_empty_pickup_opens_the_jaws_and_the_fragment_is_tried_again():
    sink = ListSink()
    m = machine(sink=sink)
    frags = [det(-0.03, 0.03)]
    assert isinstance(run_to_check(m, frags), Check)
    m.pickup_checked(False, 5.0)  # grasp failure, pickup failure or a false detection
    it = m.intent(at(m._poses.lift, 5.0, frags))
    assert isinstance(it, Jaws) and not it.closed and it.stage == "put back"
    (ended,) = sink.of(AttemptEnded)
    assert not ended.removed and ended.stage == "pickup"
    it = m.intent(far(6.0, frags))  # the fragment is still seen: a new attempt at it
    assert isinstance(it, Move) and it.stage == "approach" and m.attempt is not None


def test_a_place_that_keeps_failing_is_left_and_the_arm_goes_home():
    m = machine()
    frags = [det(-0.03, 0.03)]
    for k in range(CFG.attempts_per_spot):
        assert isinstance(run_to_check(m, frags, float(k)), Check)
        m.pickup_checked(False, float(k))
        assert isinstance(m.intent(far(float(k), frags)), Jaws)
    it = m.intent(far(10.0, frags))
    assert isinstance(it, Move) and it.stage == "home"


def test_a_dropped_fragment_is_seen_again_and_fetched_again():
    m = machine()
    frags = [det(-0.03, 0.03)]
    assert isinstance(run_to_check(m, frags), Check)
    m.pickup_checked(True, 1.0)
    it = m.intent(at(m._poses.lift, 1.0, frags))
    it = m.intent(at(it.target, 2.0))  # over the receptacle: open
    assert isinstance(it, Jaws) and it.stage == "release"
    # It fell on the way (drop en route) or missed the receptacle: the next look shows it again.
    it = m.intent(far(3.0, [det(0.02, -0.005)]))
    assert isinstance(it, Move) and it.stage == "approach" and m.attempt.x == pytest.approx(0.02)


def test_the_token_under_contention_the_second_arm_waits_then_carries():
    sink = ListSink()
    alloc, token = FragmentAllocator(sink), ReceptacleToken(sink)
    left, right = machine("left", alloc, token, sink), machine("right", alloc, token, sink)
    frags = [det(-0.03, 0.03), det(0.03, 0.03)]
    for m, arm in ((left, "left"), (right, "right")):
        it = m.intent(Beliefs(0.0, far(0.0, arm=arm).T_gripper, Q0[arm], tuple(frags)))
        for _ in range(4):
            if isinstance(it, Check):
                break
            target = it.target if isinstance(it, Move) else m._poses.down
            it = m.intent(Beliefs(0.0, target, Q0[arm], tuple(frags)))
        assert isinstance(it, Check)
    assert alloc.held("left").x < 0 < alloc.held("right").x  # each its own side
    left.pickup_checked(True, 1.0)
    right.pickup_checked(True, 1.0)
    assert isinstance(left.intent(at(left._poses.lift, 1.0)), Move)
    it = right.intent(Beliefs(1.0, right._poses.lift, Q0["right"], ()))
    assert isinstance(it, Wait) and it.reason == "token"
    drop = left._poses.drop
    assert isinstance(left.intent(at(drop, 3.0)), Jaws)
    left.intent(far(4.0))  # leaves: the token goes back
    it = right.intent(Beliefs(4.0, right._poses.lift, Q0["right"], ()))
    assert isinstance(it, Move) and it.stage == "carry" and token.holder == "right"
    assert token.waited_s["right"] == pytest.approx(3.0)


def test_rejected_plans_are_replanned_until_the_limit_then_the_fragment_goes_back():
    sink = ListSink()
    m = machine(sink=sink)
    it = m.intent(far(0.0, [det(-0.03, 0.03)]))
    assert isinstance(it, Move)
    for k in range(CFG.max_rejections - 1):
        assert m.move_failed("rejected", float(k), rejected=True) is None
        assert m.stage == "approach"
    jaws = m.move_failed("rejected", 5.0, rejected=True)
    assert isinstance(jaws, Jaws) and not jaws.closed and m.stage == "fetch"
    assert sink.of(AttemptEnded)[0].reason == "rejected"


def test_too_many_plans_for_one_move_is_reported():
    m = machine()
    m.intent(far(0.0, [det(-0.03, 0.03)]))
    for _ in range(CFG.max_plans_per_move):
        assert not m.over_budget()
        m.planned()
    assert m.over_budget()


def test_taking_an_arm_over_by_hand_ends_its_attempt_and_frees_its_fragment():
    alloc = FragmentAllocator()
    m = machine(allocator=alloc)
    m.intent(far(0.0, [det(-0.03, 0.03)]))
    assert alloc.held("left") is not None
    jaws = m.hand_over(1.0)
    assert isinstance(jaws, Jaws) and alloc.held("left") is None and m.attempt is None


def test_a_pickup_check_outside_the_check_stage_is_refused():
    m = machine()
    with pytest.raises(ValueError, match="pickup check"):
        m.pickup_checked(True, 0.0)


def test_the_grasp_pose_is_straight_below_the_pose_over_the_fragment_turned_the_same_way():
    """Over and down differ only in height wherever both can be reached: the wrist does not turn
    on the way down (it once turned 2.5 rad, which a tool-frame estimator reads as centimetres)."""
    from autonomy.execution.poses import grasp_poses
    from autonomy.kinematics import JAW_RADIUS, fk

    cfg = ExecutionConfig()
    rng = np.random.default_rng(7)
    checked = 0
    for arm in ("left", "right"):
        T = nominal_mount(SimConfig().rig, arm)
        seed = home_joints(arm, SimConfig())
        for _ in range(40):
            x, y, a = rng.uniform(-0.05, 0.05), rng.uniform(0.01, 0.05), rng.uniform(-np.pi, np.pi)
            poses = grasp_poses(arm, T, x, y, a, 0.005, cfg, seed)
            if poses is None:
                continue
            (T_above, q_above), (T_down, q_down), _ = poses
            for Tp, q in ((T_above, q_above), (T_down, q_down)):
                assert np.allclose(T @ fk(q, arm), Tp, atol=1e-6)  # each pose is what its joints reach
            assert np.allclose(T_down[:3, :3], T_above[:3, :3], atol=1e-9)
            assert np.allclose(T_down[:2, 3], T_above[:2, 3], atol=1e-9)
            assert np.isclose(
                T_above[2, 3] - T_down[2, 3], 0.005 + cfg.approach_m - cfg.grasp_tip_z_m - JAW_RADIUS, atol=1e-9
            )
            assert np.abs(q_down[3:] - q_above[3:]).max() < 0.5  # the wrist turns little on the way down
            checked += 1
    assert checked >= 40


def test_only_a_surely_diseased_fragment_is_fetched_and_doubtful_tissue_is_left():
    """Three fragments: healthy (p 0.02), doubtful (0.6, below ``tissue_min_p``) and diseased
    (0.97). The arm goes for the diseased one though the others lie nearer; with only the
    healthy and doubtful ones left, it goes home."""
    from dataclasses import replace

    healthy, doubtful, diseased = (
        replace(det(-0.02, 0.03), p_diseased=0.02),
        replace(det(-0.03, 0.03), p_diseased=0.6),
        replace(det(0.03, 0.03), p_diseased=0.97),
    )
    assert (healthy.tissue, doubtful.tissue, diseased.tissue) == ("healthy", "diseased", "diseased")
    assert doubtful.tissue_confidence == pytest.approx(0.6) and healthy.tissue_confidence == pytest.approx(0.98)
    sink = ListSink()
    m = machine(sink=sink)
    it = m.intent(far(0.0, [healthy, doubtful, diseased]))
    assert isinstance(it, Move) and it.stage == "approach" and m.attempt.x == pytest.approx(0.03)
    m2 = machine()
    it = m2.intent(far(0.0, [healthy, doubtful]))
    assert m2.attempt is None and m2.stage in ("home", "idle")
