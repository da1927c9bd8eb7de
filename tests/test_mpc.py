"""Model predictive control on the simulated arm: look, estimate, plan, step, until there."""

from dataclasses import replace

import numpy as np
import pytest

from autonomy.config import ExecutionConfig, PerceptionConfig, SimConfig
from autonomy.estimation import CalibratedEstimator, JointErrorModel
from autonomy.execution.mpc import MPCMover, truncate
from autonomy.geometry import pose_error
from autonomy.kinematics import GRASP_OPEN, fk, reach_grasp
from autonomy.perception.pipeline import Perception
from autonomy.planning.collision import receptacle_walls
from autonomy.sim.world import SimWorld


@pytest.fixture(scope="module")
def calibrated():
    from autonomy.rig_calibration import calibrate_error_models, calibrate_sim_rig

    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=0)
    calib = calibrate_sim_rig(world)
    calibrate_error_models(world, calib, poses=30, frames=1)
    return calib


def mover_for(world, calib, arm="left", obstacles=(), **kw):
    """An MPC mover for one arm of a sim world, with the learned model and the real perception."""
    est = CalibratedEstimator(JointErrorModel.from_dict(calib.models[arm]), calib.T_world_rcm[arm])
    perception = Perception(calib, PerceptionConfig(), world.scene.receptacle)
    return MPCMover(world.arms[arm], world.camera, world.clock, perception, est, list(obstacles), **kw)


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


@pytest.mark.slow
def test_mpc_brings_the_true_jaws_to_a_target_seen_only_through_the_cameras(calibrated):
    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=11)
    arm = "left"
    mover = mover_for(
        world,
        calibrated,
        arm,
        receptacle_walls(world.scene.receptacle),
        execution=ExecutionConfig(max_step_m=0.05),
        grasp_opening=GRASP_OPEN,
    )
    world.arms[arm].set_grasp(False)
    T_target, _ = reach_grasp(arm, calibrated.T_world_rcm[arm], -0.02, 0.03, np.pi / 3, 0.012)
    result = mover.move_to(T_target)
    assert result.reached, result.reason
    dp, dr = pose_error(world.truth.T_world_gripper(arm), T_target)
    raw = pose_error(calibrated.T_world_rcm[arm] @ fk(world.arms[arm].joints(), arm), T_target)[0]
    assert dp < 0.0015 and np.degrees(dr) < 2.0, (dp, np.degrees(dr))
    assert raw > 3 * dp  # the encoders alone would be far off: the cameras and the model did it
    assert 1 <= result.replans <= 10


@pytest.mark.slow
def test_one_arm_removes_a_detected_fragment_into_the_receptacle(calibrated, make_world):
    from conftest import rect

    from autonomy.execution.arm_task import remove_fragment
    from autonomy.scene import Fragment

    world = make_world([Fragment(0, rect(0.010, 0.007), 0.004, -0.03, 0.03, 0.4)], seed=12)
    from autonomy.rig_calibration import park_arms

    park_arms(world)
    mover = mover_for(world, calibrated, execution=ExecutionConfig(max_step_m=0.05))
    (det,) = mover.perception.detect(world.camera.capture()).fragments
    outcome = remove_fragment(mover, det, "fragment0", [], world.scene.receptacle)
    assert outcome.removed, (outcome.stage, outcome.reason)
    (state,) = world.truth.fragments()
    assert state.status == "receptacle"
    assert world.truth.contacts() == []  # no touch of the surface, the walls or the other arm


def test_a_rejected_plan_is_not_run_and_both_plan_and_decision_are_recorded(calibrated):
    from autonomy.events import ListSink, PlanComputed, PlanReviewed
    from autonomy.ports import PlanDecision

    class Surgeon:
        def __init__(self):
            self.seen = []

        def review_plan(self, review):
            self.seen.append(review)
            return PlanDecision("reject", "surgeon", "too close to the vessel")

    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=13)
    arm = "left"
    sink, surgeon = ListSink(), Surgeon()
    mover = mover_for(world, calibrated, arm, supervisor=surgeon, sink=sink)
    q_before = world.truth.joints(arm)
    T_target, _ = reach_grasp(arm, calibrated.T_world_rcm[arm], -0.02, 0.03, 0.0, 0.015)
    result = mover.move_to(T_target)
    assert not result.reached and "rejected by surgeon: too close" in result.reason
    np.testing.assert_allclose(world.truth.joints(arm), q_before, atol=1e-9)  # nothing moved
    assert len(surgeon.seen) == 1 and surgeon.seen[0].path.shape[1] == 6
    assert [type(e) for e in sink.events] == [PlanComputed, PlanReviewed]
    assert sink.events[1].action == "reject" and sink.events[1].by == "surgeon"
    with pytest.raises(ValueError, match="approve"):
        PlanDecision("maybe")


@pytest.mark.slow
def test_one_arm_clears_the_surface(calibrated, make_world):
    from conftest import rect

    from autonomy.events import FragmentAllocated, ListSink
    from autonomy.execution.arm_task import clear_surface
    from autonomy.execution.coordination import FragmentAllocator
    from autonomy.scene import Fragment

    frags = [
        Fragment(0, rect(0.010, 0.007), 0.004, -0.035, 0.035, 0.4),
        Fragment(1, rect(0.008, 0.008), 0.005, -0.01, 0.01, 1.1),
    ]
    world = make_world(frags, seed=14)
    mover = mover_for(world, calibrated, execution=ExecutionConfig(max_step_m=0.05))
    sink = ListSink()
    outcomes = clear_surface(mover, FragmentAllocator(sink), world.scene.receptacle)
    assert [o.removed for o in outcomes] == [True, True], [(o.stage, o.reason) for o in outcomes]
    assert all(f.status == "receptacle" for f in world.truth.fragments())
    assert world.truth.contacts() == []
    # Greedy for the left arm: the left-most fragment first (x = -35 mm, then -10 mm).
    firsts = [e.x for e in sink.of(FragmentAllocated)]
    assert firsts[0] == pytest.approx(-0.035, abs=0.002) and firsts[1] == pytest.approx(-0.01, abs=0.002)
