"""The safety monitor: its distances against python-fcl, and collisions it stops in the sim
(true contacts) when the planner's own checks are switched off."""

import fcl
import numpy as np
import pytest

from autonomy.config import SafetyConfig, SimConfig
from autonomy.harness.rig_calibration import KNOWN_RIGS
from autonomy.harness.trial import TrialSpec, run_trial
from autonomy.perception.calibration import StereoCalibration
from autonomy.safety.distance import box_gap, segment_box_distances, segment_distances

RIG_2014 = KNOWN_RIGS / "sim-stereo-2014-1280x960.json"  # the default rig's calibration, as a paper trial makes it


def _capsule(p, q, r):
    """An fcl capsule from p to q (fcl's capsules lie along their local z axis)."""
    axis = q - p
    length = float(np.linalg.norm(axis))
    z = axis / length
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return fcl.CollisionObject(fcl.Capsule(r, length), fcl.Transform(R, (p + q) / 2))


def test_segment_distances_match_fcl_capsules():
    rng = np.random.default_rng(7)
    a0, a1, b0, b1 = (rng.normal(size=(300, 3)) * 0.02 for _ in range(4))
    b1[:20] = b0[:20] + 1e-3 * (a1[:20] - a0[:20])  # short and parallel to the other
    b1[20:40] = b0[20:40] + 0.5 * (a1[20:40] - a0[20:40])  # parallel, half as long
    got = segment_distances(a0, a1, b0, b1)
    r = 0.0005
    for k in range(len(got)):
        res = fcl.DistanceResult()
        fcl.distance(_capsule(a0[k], a1[k], r), _capsule(b0[k], b1[k], r), fcl.DistanceRequest(), res)
        if res.min_distance > 0:  # fcl reports 0 for capsules that overlap
            assert got[k] - 2 * r == pytest.approx(res.min_distance, abs=1e-9)
        else:
            assert got[k] <= 2 * r + 1e-9


def test_segment_distances_to_a_point_are_the_closed_form():
    a0, a1 = np.array([[0.0, 0.0, 0.0]] * 3), np.array([[1.0, 0.0, 0.0]] * 3)
    pts = np.array([[0.5, 1.0, 0.0], [-1.0, 0.0, 0.0], [2.0, 0.0, 2.0]])
    want = [1.0, 1.0, np.hypot(1.0, 2.0)]
    assert segment_distances(a0, a1, pts, pts) == pytest.approx(want)  # the second a point
    assert segment_distances(pts, pts, a0, a1) == pytest.approx(want)  # the first a point
    assert segment_distances(pts[:1], pts[:1], pts[1:2], pts[1:2]) == pytest.approx([np.hypot(1.5, 1.0)])


def test_segment_box_distances_are_a_tight_lower_bound_and_box_gap_is_exact():
    rng = np.random.default_rng(3)
    centre, size = np.array([[0.0, 0.0, 0.01]]), np.array([[0.02, 0.004, 0.012]])
    p0, p1 = rng.normal(size=(200, 3)) * 0.02, rng.normal(size=(200, 3)) * 0.02
    got = segment_box_distances(p0, p1, centre, size)[:, 0]
    box = fcl.CollisionObject(fcl.Box(*size[0]), fcl.Transform(centre[0]))
    for k in range(len(got)):
        res = fcl.DistanceResult()
        fcl.distance(_capsule(p0[k], p1[k], 1e-6), box, fcl.DistanceRequest(), res)
        truth = max(res.min_distance, 0.0) + 1e-6
        assert truth - 0.0005 - 1e-6 <= got[k] <= truth + 1e-6
    assert box_gap(np.zeros(3), np.ones(3), np.array([4.0, 5.0, 0.5]), np.array([5.0, 6.0, 0.6])) == pytest.approx(5.0)


def test_a_safety_config_refuses_what_cannot_work():
    with pytest.raises(ValueError, match="horizon_s"):
        SafetyConfig(horizon_s=0.0)
    with pytest.raises(ValueError, match="margin_m"):
        SafetyConfig(margin_m=-0.001)


# Fast, two arms, four fragments packed in the middle, the planner and schedule blind to the
# other arm and to the receptacle: the scene where blind arms met.
BLIND = (
    "sim.scene.fragment_area_m=[-0.02,0.02,0.005,0.06]",
    "planning.avoid_arms=false",
    "planning.avoid_walls=false",
    "execution.compute_charge=fixed",
)


def _rig_2014() -> StereoCalibration:
    sim = SimConfig()
    return StereoCalibration.load(RIG_2014, f"sim-stereo-{sim.rig.seed}", (sim.camera.width, sim.camera.height))


@pytest.mark.slow
def test_the_monitor_stops_the_arms_meeting_when_the_planner_ignores_the_other_arm():
    """Fast, two arms, four fragments packed in the middle (seed 1), the planner and the
    schedule blind to the other arm and to the receptacle: without the monitor the arms meet
    (in the sim's truth); with it they do not, and each halt is reported with its clearance."""
    calib = _rig_2014()
    blind = (*BLIND, "execution.token_per_side=false")  # one token: the scene where blind arms met
    off = run_trial(TrialSpec(2, 4, 1, "fast", (*blind, "safety.monitor=false")), calib).metrics()
    on = run_trial(TrialSpec(2, 4, 1, "fast", blind), calib)
    assert off["contacts_by_kind"]["arm_arm"] > 0 and off["monitor_trips"] == 0
    m = on.metrics()
    assert m["contacts_by_kind"]["arm_arm"] == 0 and m["contacts_by_kind"]["receptacle"] == 0
    trips = [e for e in on.events if type(e).__name__ == "SafetyTripped"]
    assert m["monitor_trips"] == len(trips) > 0 and all(e.clearance_m < SafetyConfig().margin_m for e in trips)


@pytest.mark.slow
def test_the_monitor_keeps_blind_arms_apart_with_a_receptacle_token_per_side():
    """The same blind planner and schedule with ``fast``'s own token per side: with the monitor,
    no arm on arm and none on the receptacle either (a test of its own, so that the suite's two
    workers can run it beside the one above)."""
    sides = run_trial(TrialSpec(2, 4, 1, "fast", BLIND), _rig_2014()).metrics()
    assert sides["contacts_by_kind"]["arm_arm"] == 0 and sides["contacts_by_kind"]["receptacle"] == 0


@pytest.mark.slow
def test_a_small_safety_campaign_with_jittered_compute_finds_no_collision(capsys):
    """``debride bench safety`` on 12 fast trials of two fragments (every layout, one and two arms), compute
    charges jittered: no arm on arm, none on the receptacle, none crashed. (Both profiles and
    every compute charge: the campaign itself, ``debride bench safety --trials 1000``.)"""
    import json

    from bench import safety

    calib = RIG_2014
    args = ["--trials", "12", "--jobs", "2", "--compute", "jitter", "--profile", "fast", "--fragments", "2", "--json"]
    assert safety.main([*args, "--calibration", str(calib)]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["trials"] == 12 and out["crashed"] == 0
    assert out["collisions_arm_arm"] == 0 and out["collisions_receptacle"] == 0 and out["collisions_total"] == 0
    assert out["fragments_total"] == 24 and out["tuning"]["trials"] == 6 and out["held_out"]["trials"] == 6


def _believed_clearance(world, ests):
    """The least clearance between the two arms' believed capsules, by python-fcl [m]."""
    from autonomy.kinematics import capsules

    objs = {}
    for arm, drv in world.arms.items():
        q = world.servo.setpoint_ahead(arm, 0.0)
        objs[arm] = [(_capsule(c.a, c.b, c.radius)) for c in capsules(ests[arm].T_world_rcm, q, arm, drv.grasp())]
    best = np.inf
    for a in objs["left"]:
        for b in objs["right"]:
            res = fcl.DistanceResult()
            best = min(best, fcl.distance(a, b, fcl.DistanceRequest(), res))
    return best


def test_the_monitor_halts_an_arm_driven_at_the_other_and_lets_it_back_away():
    """The left arm is sent straight at the right arm's jaws (no planner): it is halted while
    the arms' believed clearance, by fcl, still keeps the margin; sent home again, it goes."""
    from fakes import FakeEstimator

    from autonomy.events import ListSink, SafetyTripped
    from autonomy.kinematics import reach_grasp
    from autonomy.safety.monitor import SafetyMonitor
    from autonomy.sim.world import SimWorld

    world = SimWorld(SimConfig(), seed=0)
    group = world.arm_group()
    ests = {arm: FakeEstimator(arm, drv.T_world_rcm) for arm, drv in group.arms.items()}
    sink, cfg = ListSink(), SafetyConfig()
    monitor = SafetyMonitor(group, group.arms, ests, world.scene.receptacle, cfg, sink)
    monitor.attach()
    left = group.arms["left"]
    q_home = left.joints()
    tip = ests["right"].estimate(group.arms["right"].joints())[:3, 3]
    q_at = reach_grasp("left", left.T_world_rcm, float(tip[0]), float(tip[1]), np.pi / 2, float(tip[2]))[1]
    left.follow(np.linspace(q_home, q_at, 8))
    while left.is_moving():
        world.advance(0.05)
    trips = [e for e in sink.events if isinstance(e, SafetyTripped)]
    assert [(e.arm, e.kind) for e in trips] == [("left", "arm")] and trips[0].clearance_m < cfg.margin_m
    assert np.linalg.norm(left.joints()[:2] - q_at[:2]) > 0.01  # stopped well short of the right arm
    assert _believed_clearance(world, ests) >= cfg.margin_m - 1e-4
    # (In truth they may touch: these estimators believe the raw encoders, millimetres off. The
    # trial test above shows the truth with the profile's own estimator.)
    left.follow(np.linspace(world.servo.setpoint_ahead("left", 0.0), q_home, 4))  # back away: not held
    while left.is_moving():
        world.advance(0.05)
    assert len([e for e in sink.events if isinstance(e, SafetyTripped)]) == 1
    assert np.allclose(world.servo.setpoint_ahead("left", 0.0), q_home, atol=1e-9)


def test_a_shadow_estimator_is_told_everything_and_answers_nothing():
    """The monitor's own belief is fed the trial estimator's encoder readings and detections;
    every answer the trial gets is its own estimator's."""
    from fakes import FakeEstimator

    from autonomy.safety.shadow import Shadowed, monitor_estimator
    from autonomy.scene import nominal_mount

    T = nominal_mount(SimConfig().rig, "left")
    primary, shadow = FakeEstimator("left", T), FakeEstimator("left", T)
    shadow.estimate = lambda q: np.eye(4)  # type: ignore[method-assign]
    est = Shadowed(primary, shadow)
    est.observe(np.eye(4), np.zeros(6), 1.5)
    assert primary.observed == shadow.observed == [1.5]
    q = np.array([0.5, 1.5, 0.1, 0.0, 0.0, 0.0])
    assert np.allclose(est.estimate(q), primary.estimate(q)) and not np.allclose(est.estimate(q), np.eye(4))
    assert monitor_estimator(est) is shadow and monitor_estimator(primary) is primary
    est.lead = True  # the monitor kept halting the arm: its belief answers until the stage is over
    assert np.allclose(est.estimate(q), np.eye(4)) and est.joint_estimate(q) is not None
    est.observe(np.eye(4), np.zeros(6), 2.5)
    assert primary.observed == shadow.observed == [1.5, 2.5]  # both still told everything
    est.lead = False
    assert np.allclose(est.estimate(q), primary.estimate(q))
    with pytest.raises(ValueError, match="safety.estimator"):
        SafetyConfig(estimator="truth")
