import numpy as np
import pytest

from autonomy.geometry import make, pose_error
from autonomy.perception.calibration import Board, CalibrationError, StereoCalibration, kabsch
from autonomy.sim.world import SimWorld


def test_stereo_reprojection_error_is_small(calibration):
    assert calibration.reprojection_px <= 0.3
    assert calibration.views >= 10


def test_camera_to_world_registration_matches_the_truth(calibration):
    truth = SimWorld(seed=0).rig.left.T_world_camera
    dp, dr = pose_error(calibration.T_world_left, truth)
    assert dp <= 0.0005 and np.degrees(dr) <= 0.1


def test_arm_bases_are_registered_through_the_cameras(calibration):
    world = SimWorld(seed=0)
    for arm in ("left", "right"):
        dp, dr = pose_error(calibration.T_world_rcm[arm], world.truth.T_world_rcm(arm))
        assert dp <= 0.0005 and np.degrees(dr) <= 0.15
    # The transform between the bases, through the camera frame (the paper's method).
    est = np.linalg.inv(calibration.T_world_rcm["left"]) @ calibration.T_world_rcm["right"]
    true = np.linalg.inv(world.truth.T_world_rcm("left")) @ world.truth.T_world_rcm("right")
    assert pose_error(est, true)[0] <= 0.001


def test_triangulation_recovers_projected_points(calibration):
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-0.05, 0.05, 50), rng.uniform(-0.05, 0.05, 50), rng.uniform(0, 0.04, 50)])
    cl, cr = calibration.camera("left"), calibration.camera("right")
    back = calibration.triangulate(cl.project(P), cr.project(P))
    assert np.abs(back - P).max() < 1e-9


def test_save_load_round_trip_and_refusal_on_another_rig(calibration, tmp_path):
    path = tmp_path / "calib.json"
    calibration.save(path)
    back = StereoCalibration.load(path, camera_serial=calibration.camera_serial, image_size=(1280, 960))
    assert (
        np.allclose(back.T_world_left, calibration.T_world_left) and back.reprojection_px == calibration.reprojection_px
    )
    with pytest.raises(CalibrationError, match="recalibrate"):
        StereoCalibration.load(path, camera_serial="sim-stereo-7")
    with pytest.raises(CalibrationError, match="images"):
        StereoCalibration.load(path, image_size=(640, 480))
    with pytest.raises(CalibrationError, match="debride calibrate"):
        StereoCalibration.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(CalibrationError, match="not a calibration file"):
        StereoCalibration.load(tmp_path / "bad.json")


def test_board_model_and_rigid_fit():
    board = Board((9, 7), 0.006)
    assert board.pattern == (8, 6) and len(board.corners()) == 48
    T = make(np.eye(3), [0.01, 0.02, 0.03])
    est, rms = kabsch(board.corners(), board.corners() + [0.01, 0.02, 0.03])
    assert np.allclose(est, T) and rms < 1e-12


def test_a_first_start_takes_the_rigs_kept_calibration_and_only_for_that_rig(tmp_path, monkeypatch):
    from dataclasses import replace

    from autonomy.config import profile
    from autonomy.harness.rig_calibration import KNOWN_RIGS, cached_calibration, load_or_calibrate

    monkeypatch.setenv("DEBRIDE_RIG_CACHE", str(tmp_path / "cache"))  # an empty cache: the shipped one answers
    config = profile("paper")
    kept = cached_calibration(config)
    assert kept is not None and kept[1].parent == KNOWN_RIGS
    said: list[str] = []
    calib = load_or_calibrate(tmp_path / "out" / "calibration.json", config, said.append)
    assert (tmp_path / "out" / "calibration.json").exists() and "from" in said[0]
    assert np.array_equal(calib.K_left, kept[0].K_left) and calib.models == kept[0].models  # the same numbers
    other = replace(config, sim=replace(config.sim, rig=replace(config.sim.rig, seed=7)))
    assert cached_calibration(other) is None  # another rig is never given this one's calibration
    monkeypatch.setenv("DEBRIDE_RIG_CACHE", "off")
    assert cached_calibration(config) is None
