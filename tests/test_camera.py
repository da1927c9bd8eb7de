import cv2
import numpy as np
import pytest

from autonomy.config import CameraConfig
from autonomy.sim.render import make_rig


def test_projection_matches_opencv():
    rig = make_rig(CameraConfig(), seed=4)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.1, 0.1, 500), rng.uniform(-0.09, 0.08, 500), rng.uniform(0.0, 0.1, 500)])
    for cam in (rig.left, rig.right):
        T = cam.T_camera_world
        rvec, _ = cv2.Rodrigues(T[:3, :3])
        ref, _ = cv2.projectPoints(pts, rvec, T[:3, 3], cam.K, cam.dist)
        assert np.abs(cam.project(pts) - ref.reshape(-1, 2)).max() < 1e-6


def test_rig_matches_the_paper_geometry():
    cfg = CameraConfig()
    rig = make_rig(cfg, seed=4)
    assert cfg.focal_px == pytest.approx(1600.0)
    baseline = np.linalg.norm(rig.left.centre - rig.right.centre)
    assert abs(baseline - 0.0468) < 1e-12
    for cam in (rig.left, rig.right):
        assert 0.25 <= cam.centre[2] <= 0.30
        # Looking down: the optical axis points at the worksurface.
        assert cam.T_world_camera[2, 2] < -0.99
