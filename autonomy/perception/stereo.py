"""Dense stereo: rectification, disparity (OpenCV semi-global matching) and the point cloud.

The paper built a static point cloud from the disparity image to localise the fragments; here
it gives the 3D scene for the console and the worksurface height. It is not on the per-frame
path (fragments and marks are triangulated from their centroids, which is faster and more
precise); it runs on demand, at reduced resolution by default.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import cv2
import numpy as np

from autonomy.geometry import Array, transform_points
from autonomy.perception.calibration import StereoCalibration


@dataclass(frozen=True)
class PointCloud:
    """World points (N, 3) [m] with their BGR colours (N, 3) uint8."""

    points: Array
    colours: Array


class DenseStereo:
    """Rectifies stereo pairs and turns them into world point clouds.

    ``scale`` shrinks the rectified images before matching (2: half resolution, about 4x faster).
    """

    def __init__(self, calib: StereoCalibration, scale: int = 2, num_disparities: int = 64) -> None:
        self.calib = calib
        self.scale = scale
        w, h = calib.image_size
        R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
            calib.K_left,
            calib.dist_left,
            calib.K_right,
            calib.dist_right,
            (w, h),
            calib.R,
            calib.T.reshape(3, 1),
            alpha=0,
        )
        self._R1, self._P1, self._Q = R1, P1, Q
        size = (w // scale, h // scale)
        S = np.diag([1.0 / scale, 1.0 / scale, 1.0])
        self._maps = [
            cv2.initUndistortRectifyMap(calib.K_left, calib.dist_left, R1, S @ P1[:, :3], size, cv2.CV_16SC2),
            cv2.initUndistortRectifyMap(calib.K_right, calib.dist_right, R2, S @ P2[:, :3], size, cv2.CV_16SC2),
        ]
        self._num_disp = num_disparities
        # The worksurface is 25-30 cm away: search disparities around where it will be.
        f = P1[0, 0] / scale
        baseline = abs(P2[0, 3] / P2[0, 0])
        near = f * baseline / 0.22
        self._min_disp = int(np.floor(near)) - num_disparities

    @cached_property
    def _matcher(self) -> cv2.StereoSGBM:
        block = 5
        return cv2.StereoSGBM.create(
            minDisparity=self._min_disp,
            numDisparities=self._num_disp,
            blockSize=block,
            P1=8 * 3 * block * block,
            P2=32 * 3 * block * block,
            uniquenessRatio=10,
            speckleWindowSize=50,
            speckleRange=2,
            mode=cv2.STEREO_SGBM_MODE_SGBM,
        )

    def rectify(self, left: Array, right: Array) -> tuple[Array, Array]:
        """The pair rectified (rows agree), at 1/scale resolution."""
        out = []
        for img, (m1, m2) in zip((left, right), self._maps):
            out.append(cv2.remap(img, m1, m2, cv2.INTER_LINEAR))
        return out[0], out[1]

    def disparity(self, left: Array, right: Array) -> Array:
        """Disparity [px at 1/scale] of the rectified left image; NaN where there is no match."""
        rl, rr = self.rectify(left, right)
        d = self._matcher.compute(rl, rr).astype(np.float32) / 16.0
        d[d < self._min_disp + 0.5] = np.nan
        return d

    def point_cloud(self, left: Array, right: Array, step: int = 2, both: bool = False) -> PointCloud:
        """World points from the disparity image, every ``step`` pixels. With ``both``, also
        those only matched from the right image (the left image's first columns, beyond
        the disparity search of a left-referenced match: the scene's left side)."""
        rl, rr = self.rectify(left, right)
        d = self.disparity(left, right)
        h, w = d.shape
        ys, xs = np.mgrid[0:h:step, 0:w:step]
        dd = d[ys, xs]
        ok = np.isfinite(dd)
        u, v, disp = xs[ok], ys[ok], dd[ok]
        if both:
            # Right-referenced: match the pair mirrored (the mirrored right image is then the
            # reference); a right pixel u_r of disparity d is the left pixel u_r + d.
            dr = self._matcher.compute(np.ascontiguousarray(rr[:, ::-1]), np.ascontiguousarray(rl[:, ::-1]))
            dr = (dr.astype(np.float32) / 16.0)[:, ::-1]
            dr[dr < self._min_disp + 0.5] = np.nan
            rd = dr[ys, xs]
            ul = xs + rd
            extra = np.isfinite(rd) & (ul < self._min_disp + self._num_disp)
            u, v, disp = np.r_[u, ul[extra]], np.r_[v, ys[extra]], np.r_[disp, rd[extra]]
        colours = rl[v.astype(int), np.clip(np.round(u).astype(int), 0, w - 1)]
        s = self.scale
        # Back to full-resolution rectified pixels (the reduced maps use S @ P, so u = s * u'),
        # then through Q to the rectified left camera.
        u, v, disp = u * s, v * s, disp * s
        X = np.column_stack([u, v, disp, np.ones_like(u)]) @ self._Q.T
        P_rect = X[:, :3] / X[:, 3:4]
        P_cam = P_rect @ self._R1  # rectified frame -> left camera frame (R1 maps camera to rectified)
        P = transform_points(self.calib.T_world_left, P_cam)
        return PointCloud(P, colours)

    def surface_height(self, cloud: PointCloud, area: tuple[float, float, float, float]) -> float:
        """Median height [m] of the white worksurface inside the x-y area (x0, x1, y0, y1)."""
        x0, x1, y0, y1 = area
        P, C = cloud.points, cloud.colours.astype(int)
        inside = (P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)
        white = (C.min(axis=1) > 170) & (C.max(axis=1) - C.min(axis=1) < 40)
        sel = P[inside & white, 2]
        if len(sel) < 50:
            raise ValueError("too few worksurface points in that area to estimate its height")
        return float(np.median(sel))
