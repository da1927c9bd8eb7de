"""Pinhole camera with OpenCV's lens distortion model (k1, k2, p1, p2, k3).

A :class:`CameraModel` holds intrinsics K, distortion and the pose T_world_camera (OpenCV
convention: z forward, x right, y down). Used by the sim to render and by perception once
calibration has estimated one; projection matches ``cv2.projectPoints`` (tested).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.config import CameraConfig
from autonomy.geometry import Array, invert, make, transform_points


@dataclass(frozen=True)
class CameraModel:
    K: Array
    dist: Array  # k1, k2, p1, p2, k3
    T_world_camera: Array
    width: int
    height: int

    @property
    def T_camera_world(self) -> Array:
        return invert(self.T_world_camera)

    @property
    def centre(self) -> Array:
        """Optical centre in the world [m]."""
        return self.T_world_camera[:3, 3]

    def to_camera(self, points_world: Array) -> Array:
        """World points (N, 3) in the camera frame."""
        T = self.T_camera_world
        return transform_points(T, points_world)

    def project_camera(self, P: Array) -> Array:
        """Pixel coordinates (N, 2) of camera-frame points (N, 3) with z > 0."""
        x = P[:, 0] / P[:, 2]
        y = P[:, 1] / P[:, 2]
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 * r2 * r2
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        K = self.K
        return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])

    def project(self, points_world: Array) -> Array:
        """Pixel coordinates (N, 2) of world points (N, 3) in front of the camera."""
        return self.project_camera(self.to_camera(np.atleast_2d(points_world)))


def nominal_pair_poses(cfg: CameraConfig) -> tuple[Array, Array]:
    """T_world_camera of the left and right cameras as designed: looking straight down, side by
    side in x, image rows running towards the front (world -y)."""
    R = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
    x0, y0 = cfg.centre_xy_m
    b = cfg.baseline_m / 2
    return make(R, (x0 - b, y0, cfg.height_m)), make(R, (x0 + b, y0, cfg.height_m))
