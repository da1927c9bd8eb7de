"""The paper's adjustment estimator (hand-computed cases) and ours (against the cable model)."""

import numpy as np
import pytest

from autonomy.config import CableConfig, RigConfig
from autonomy.estimation import AdjustmentEstimator, CalibratedEstimator, PaperEstimator, fit_joint_error_model
from autonomy.geometry import exp_so3, invert, make, pose_error
from autonomy.kinematics import fk, random_grasp, reach_grasp
from autonomy.sim.cables import CableErrorModel
from autonomy.sim.scene_gen import true_mounts


def pose(rng, scale=0.05):
    return make(exp_so3(rng.normal(0, 0.5, 3)), rng.normal(0, scale, 3))


def test_identity_when_calculated_equals_detected():
    rng = np.random.default_rng(0)
    est = AdjustmentEstimator(0.5)
    for _ in range(5):
        T = pose(rng)
        est.observe(T, T)
    assert np.allclose(est.T_AL, np.eye(4)) and np.allclose(est.T_AR, np.eye(4))
    T = pose(rng)
    assert np.allclose(est.estimate(T), T)


def test_a_constant_base_offset_is_reproduced_exactly():
    rng = np.random.default_rng(1)
    offset = pose(rng, 0.01)
    est = AdjustmentEstimator(0.3)
    for _ in range(4):
        T = pose(rng)
        est.observe(offset @ T, T)
    T = pose(rng)
    assert np.allclose(est.estimate(T), offset @ T, atol=1e-12)


def test_updates_alternate_left_then_right_as_derived_from_eq1():
    rng = np.random.default_rng(2)
    A, B = pose(rng, 0.01), pose(rng, 0.01)
    Ks = [pose(rng) for _ in range(3)]
    Cs = [Ks[0]]
    for k in range(1, 3):  # detected deltas follow dT_c = A dT_K B exactly
        Cs.append(Cs[-1] @ A @ invert(Ks[k - 1]) @ Ks[k] @ B)
    est = AdjustmentEstimator(1.0)
    est.observe(Cs[0], Ks[0])
    assert np.allclose(est.T_AL, np.eye(4)) and np.allclose(est.T_AR, np.eye(4))
    est.observe(Cs[1], Ks[1])
    dK1, dC1 = invert(Ks[0]) @ Ks[1], invert(Cs[0]) @ Cs[1]
    assert np.allclose(est.T_AL, dC1 @ invert(dK1))  # left first, with T_AR = I
    assert np.allclose(est.T_AR, np.eye(4))
    T_AL = est.T_AL.copy()
    est.observe(Cs[2], Ks[2])
    dK2, dC2 = invert(Ks[1]) @ Ks[2], invert(Cs[1]) @ Cs[2]
    assert np.allclose(est.T_AL, T_AL)  # then right, with the new T_AL
    assert np.allclose(est.T_AR, invert(T_AL @ dK2) @ dC2)


def test_interpolation_takes_a_fraction_of_the_update():
    est = AdjustmentEstimator(0.25)
    T0 = np.eye(4)
    est.observe(T0, T0)
    est.observe(make(np.eye(3), [0.004, 0, 0]), T0)  # detection moved 4 mm, calculated did not
    assert np.allclose(est.T_AL[:3, 3], [0.001, 0, 0])


def test_inverse_control_reaches_the_desired_pose():
    rng = np.random.default_rng(3)
    est = AdjustmentEstimator(0.5)
    for _ in range(3):
        T = pose(rng)
        est.observe(pose(rng, 0.005) @ T @ pose(rng, 0.002), T)
    T_des = pose(rng)
    assert np.allclose(est.estimate(est.command_for(T_des)), T_des, atol=1e-12)


def test_bad_alpha_and_estimates_before_a_detection_are_refused():
    with pytest.raises(ValueError, match="alpha"):
        AdjustmentEstimator(0.0)
    with pytest.raises(ValueError, match="no detection"):
        AdjustmentEstimator(0.5).estimate(np.eye(4))


# ---- the paper's estimator in a trial, in each reading of Eq. 1-4 ----------------------------

READING_T_RCM = make(np.eye(3), [0.0, 0.0, 0.25])


def _two_looks(reading):
    """A paper estimator of the left arm that saw two detections, and what it saw: each with
    the calculated pose moved by a known tool-frame offset (the cable's error)."""
    rng = np.random.default_rng(7)
    q1 = np.array([0.3, 1.2, 0.12, 0.2, 0.1, 0.6])
    q2 = q1 + np.array([0.05, -0.04, 0.01, 0.1, -0.05, 0.0])
    est = PaperEstimator("left", READING_T_RCM, 0.5, reading)
    Ks = [READING_T_RCM @ fk(q, "left") for q in (q1, q2)]
    Cs = [Ks[0] @ pose(rng, 0.004), Ks[1] @ pose(rng, 0.004)]
    est.observe(Cs[0], q1, 0.0)
    est.observe(Cs[1], q2, 1.0)
    return est, q2, Ks, Cs


def test_the_tool_frame_reading_carries_the_last_offset_and_is_the_detection_at_zero_travel():
    est, q2, Ks, Cs = _two_looks("tool_frame")
    assert np.allclose(est.estimate(q2), Cs[1], atol=1e-12)  # zero travel: the detection itself
    q3 = q2 + np.array([0.04, 0.03, -0.01, 0.0, 0.05, 0.0])
    K3 = READING_T_RCM @ fk(q3, "left")
    E = invert(Ks[1]) @ Cs[1]  # by hand: T_c,1 E^-1 (T_K,1^-1 T_K) E = T_K E
    assert np.allclose(est.estimate(q3), K3 @ E, atol=1e-12)
    assert np.allclose(est.estimate(q3), Cs[1] @ invert(E) @ invert(Ks[1]) @ K3 @ E, atol=1e-12)


def test_the_printed_reading_is_eq_2_as_printed_off_at_zero_travel():
    est, q2, Ks, Cs = _two_looks("printed")
    A = AdjustmentEstimator(0.5)  # the same looks, by hand through Eq. 1-3
    A.observe(Cs[0], Ks[0])
    A.observe(Cs[1], Ks[1])
    assert np.allclose(est.estimate(q2), Cs[1] @ A.T_AL @ A.T_AR, atol=1e-12)
    assert not np.allclose(est.estimate(q2), Cs[1], atol=1e-4)  # T_AL T_AR is not I


def test_the_world_frame_reading_composes_the_changes_on_the_left():
    est, q2, Ks, Cs = _two_looks("world_frame")
    dC, dK = Cs[1] @ invert(Cs[0]), Ks[1] @ invert(Ks[0])
    T_AL = np.eye(4)  # by hand: the first update is the left one, towards dC dK^-1 by half
    from autonomy.geometry import interp

    T_AL = interp(T_AL, dC @ invert(dK), 0.5)
    q3 = q2 + np.array([0.02, 0.01, 0.0, 0.0, 0.0, 0.0])
    K3 = READING_T_RCM @ fk(q3, "left")
    assert np.allclose(est.estimate(q3), T_AL @ (K3 @ invert(Ks[1])) @ Cs[1], atol=1e-12)


@pytest.mark.parametrize("reading", ["printed", "tool_frame", "world_frame"])
def test_each_reading_commands_the_joints_whose_estimate_is_the_goal(reading):
    est, q2, _, _ = _two_looks(reading)
    goal = q2 + np.array([0.03, -0.02, 0.005, 0.05, 0.02, 0.0])
    q_cmd = est.command_for(goal, q2)
    dp, dr = pose_error(est.estimate(q_cmd), READING_T_RCM @ fk(goal, "left"))
    assert dp < 1e-6 and dr < 1e-5


def test_an_unknown_reading_is_refused_by_name():
    with pytest.raises(ValueError, match="paper_reading"):
        PaperEstimator("left", READING_T_RCM, 0.5, "sideways")


# ---- ours, against the sim's cable model directly (no rendering: fast) ---------------------

ARM = "left"


def _samples(model, T_rcm, rng, n, noise=0.0):
    step = np.array([0.02, 0.02, 0.003, 0.05, 0.05, 0.05])
    qe, qo, ap = [], [], []
    while len(qe) < 2 * n:
        _, q = random_grasp(ARM, T_rcm, rng, (-0.06, 0.02, -0.06, 0.06), (0.005, 0.05))
        s = rng.choice([-1.0, 1.0], 6)
        for sign in (1.0, -1.0):
            model.update_motor(q - sign * s * step)
            model.update_motor(q)
            qe.append(q.copy())
            qo.append(model.true_joints(q) + rng.normal(0, noise, 6))
            ap.append(sign * s)
    return np.array(qe), np.array(qo), np.array(ap)


@pytest.fixture(scope="module")
def learned():
    cfg, rig = CableConfig(), RigConfig()
    T_rcm = true_mounts(rig)[ARM]
    cable = CableErrorModel(cfg, np.random.default_rng([rig.seed, 21]), np.random.default_rng([0, 31]))
    rng = np.random.default_rng(5)
    qe, qo, ap = _samples(cable, T_rcm, rng, 60, noise=0.0005)
    return fit_joint_error_model(ARM, qe, qo, ap), T_rcm, cfg, rig


def test_backlash_is_read_from_opposite_approaches(learned):
    model, _, cfg, _ = learned
    assert np.allclose(model.backlash_rad, cfg.hysteresis_rad, rtol=0.25, atol=2e-4)


def test_the_model_predicts_held_out_poses_far_better_than_raw_kinematics(learned):
    model, T_rcm, cfg, rig = learned
    # Same rig (same systematic error), a new trial (new offsets): a fresh cable model.
    cable = CableErrorModel(cfg, np.random.default_rng([rig.seed, 21]), np.random.default_rng([0, 31]))
    rng = np.random.default_rng(6)
    raw, ours = [], []
    for _ in range(40):
        found = reach_grasp(ARM, T_rcm, rng.uniform(-0.05, 0.02), rng.uniform(-0.05, 0.05), rng.uniform(0, np.pi), 0.02)
        if found is None:
            continue
        q = found[1]
        cable.reset_backlash(q)
        cable.update_motor(q)
        truth = T_rcm @ fk(cable.true_joints(q), ARM)
        raw.append(pose_error(T_rcm @ fk(q, ARM), truth)[0])
        ours.append(pose_error(T_rcm @ fk(q + model.predict(q) - model.backlash_rad, ARM), truth)[0])
    assert np.mean(ours) < 0.25 * np.mean(raw)


def test_filter_absorbs_a_new_trial_offset_and_its_uncertainty_covers_its_error(learned):
    model, T_rcm, cfg, rig = learned
    cable = CableErrorModel(cfg, np.random.default_rng([rig.seed, 21]), np.random.default_rng([7, 31]))
    rng = np.random.default_rng(8)
    est = CalibratedEstimator(model, T_rcm)
    found = reach_grasp(ARM, T_rcm, -0.02, 0.02, 0.5, 0.02)
    q0 = found[1]
    cable.reset_backlash(q0)
    cable.update_motor(q0)
    est.track(q0)
    for k in range(3):
        est.observe(
            T_rcm @ fk(cable.true_joints(q0), ARM) @ make(exp_so3(rng.normal(0, 0.01, 3)), rng.normal(0, 2e-4, 3)),
            q0,
            float(k),
        )
    assert pose_error(est.estimate(q0), T_rcm @ fk(cable.true_joints(q0), ARM))[0] < 0.0008
    inside = []
    for _ in range(40):
        dq = rng.normal(0, 0.05, 6) * np.array([1, 1, 0.1, 1, 1, 1])
        q = q0 + dq
        cable.update_motor(q)
        est.track(q)
        err = pose_error(est.estimate(q), T_rcm @ fk(cable.true_joints(q), ARM))[0]
        inside.append(err <= 2.0 * est.sigma_m(q, 3.0))
    assert np.mean(inside) >= 0.85


def test_an_estimate_asked_again_is_what_the_estimator_believes_now(learned):
    """The estimator keeps its last pose and its model's predictions by the joints they came
    from: asked again, it answers what the formula gives from its state now (q + model(q) +
    play + offset), after a detection moved its offset, after the play moved, and after a
    caller changed an answer it was given."""
    model, T_rcm, _, _ = learned
    est = CalibratedEstimator(model, T_rcm)
    q = reach_grasp(ARM, T_rcm, -0.02, 0.02, 0.5, 0.02)[1]
    b = model.backlash_rad

    def expected(q):
        play = np.clip(est._play, q - b, q + b) - q
        return T_rcm @ fk(q + model.predict(q) + play + est.offset, ARM)

    est.track(q)
    first = est.estimate(q)
    assert np.array_equal(first, expected(q))
    first[:3, 3] += 1.0  # the caller's copy: the estimator's answer stays its own
    before = est.estimate(q)
    assert np.array_equal(before, expected(q))
    est.observe(T_rcm @ fk(q + np.array([0.01, -0.01, 0.001, 0.0, 0.0, 0.0]), ARM), q, 0.0)
    moved = est.estimate(q)  # the detection moved the offset, and so the belief
    assert np.array_equal(moved, expected(q)) and not np.array_equal(moved, before)
    est.track(q + 2 * b + 0.01)  # the play taken up the other way
    assert np.array_equal(est.estimate(q), expected(q)) and not np.array_equal(est.estimate(q), moved)
    for k in range(20):  # more joints than it keeps predictions for: each still its own
        qk = q + 0.001 * k
        assert np.array_equal(est.estimate(qk), expected(qk))


@pytest.mark.slow
def test_calibrate_learns_models_through_the_cameras_and_they_survive_the_file(tmp_path):
    """End to end on the sim: observe each arm through the cameras, fit, save, load, estimate."""
    from dataclasses import replace

    from autonomy.config import SimConfig
    from autonomy.estimation import JointErrorModel
    from autonomy.harness.rig_calibration import calibrate_error_models, calibrate_sim_rig
    from autonomy.perception.calibration import StereoCalibration
    from autonomy.sim.world import SimWorld

    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, fragments=0)), seed=0)
    calib = calibrate_sim_rig(world)
    took = calibrate_error_models(world, calib, poses=12, frames=1)
    assert took["left_samples"] == 24 and took["right_samples"] == 24
    calib.save(tmp_path / "c.json")
    back = StereoCalibration.load(tmp_path / "c.json")
    for arm in ("left", "right"):
        model = JointErrorModel.from_dict(back.models[arm])
        assert model.samples == 24
        assert np.all(model.backlash_rad >= 0) and np.all(np.isfinite(model.residual_rad))
        # Where the model was fitted it explains most of the raw error (a new look fixes the rest).
        q = world.arms[arm].joints()
        truth = world.truth.T_world_gripper(arm)
        raw = pose_error(back.T_world_rcm[arm] @ fk(q, arm), truth)[0]
        est = CalibratedEstimator(model, back.T_world_rcm[arm])
        ours = pose_error(est.estimate(q), truth)[0]
        assert ours < raw
