"""One call per stereo frame: fragments and both grippers, with per-stage timings."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from autonomy.config import PerceptionConfig
from autonomy.geometry import Array
from autonomy.kinematics import ARMS, ArmSide
from autonomy.perception.calibration import StereoCalibration
from autonomy.perception.colour import Box, ColourImage, colour_boxes
from autonomy.perception.fragments import FragmentDetection, detect_fragments, fragment_regions
from autonomy.perception.markers import GripperDetection, PickupCheck, detect_gripper, pickup_check
from autonomy.ports import StereoFrame
from autonomy.scene import Receptacle

MARK_HEIGHT_RANGE_M = (-0.005, 0.15)  # world heights the jaw marks can be at while working
BOX_MARGIN_PX = 6  # reduced-scale pixels around a predicted right-image box (calibration, shape)


@dataclass(frozen=True)
class Detections:
    """What one stereo frame shows: fragments, grippers, and how long each stage took [s]."""

    t: float
    fragments: tuple[FragmentDetection, ...]
    grippers: dict[ArmSide, GripperDetection]
    timings: dict[str, float] = field(default_factory=dict)


class Perception:
    """The robot's eyes: a calibration, colour thresholds and the receptacle's place (set-up)."""

    def __init__(
        self, calib: StereoCalibration, cfg: PerceptionConfig | None = None, receptacle: Receptacle | None = None
    ) -> None:
        self.calib = calib
        self.cfg = cfg or PerceptionConfig()
        self.receptacle = receptacle

    def detect(self, frame: StereoFrame) -> Detections:
        """Fragments and both grippers in one stereo frame.

        The left image is searched where a coarse sample shows colour; the right only near the epipolar segments of what the
        left showed (over the heights things can be at), unless a gripper's marks are missing
        from the left view, when the right view must say whether they are hidden there too.
        """
        t0 = time.perf_counter()
        cfg = self.cfg
        left = ColourImage(frame.left, cfg.downscale, colour_boxes(frame.left, cfg.downscale, cfg))
        regions_left = fragment_regions(left, cfg)
        marks_left = left.mark_regions(cfg)
        t_left = time.perf_counter()
        if any(len(found) != 2 for found in marks_left.values()):
            right = ColourImage(frame.right, cfg.downscale)
        else:
            boxes = self._right_boxes([r.bbox for r in regions_left], cfg.height_range_m)
            boxes += self._right_boxes([b for found in marks_left.values() for _, b in found], MARK_HEIGHT_RANGE_M)
            right = ColourImage(frame.right, cfg.downscale, boxes)
        t1 = time.perf_counter()
        frags = detect_fragments(left, right, self.calib, cfg, self.receptacle, regions_left)
        t2 = time.perf_counter()
        grippers = {arm: detect_gripper(left, right, self.calib, arm, self.cfg) for arm in ARMS}
        t3 = time.perf_counter()
        timings = {
            "left": t_left - t0,  # coarse boxes, conversion, fragment and mark regions
            "right": t1 - t_left,  # epipolar boxes and their conversion
            "fragments": t2 - t1,  # right regions, matching, triangulation, outlines
            "grippers": t3 - t2,
            "total": t3 - t0,
        }
        return Detections(frame.t, tuple(frags), grippers, timings)

    def pickup_check(self, frame: StereoFrame, T_world_gripper: Array, opening: float) -> PickupCheck:
        """Is a fragment held? Foam between and just past jaws believed at ``T_world_gripper``
        with ``opening`` [rad], in both views of ``frame``."""
        return pickup_check(frame.left, frame.right, self.calib, T_world_gripper, opening, self.cfg)

    def _right_boxes(self, bboxes: list[tuple[int, int, int, int]], z_range: tuple[float, float]) -> list[Box]:
        """Where in the right image (reduced scale) left regions at world heights z_range can appear."""
        if not bboxes:
            return []
        s = self.cfg.downscale
        b = np.array(bboxes, float)
        x, y, x1, y1 = b[:, 0], b[:, 1], b[:, 0] + b[:, 2], b[:, 1] + b[:, 3]
        corners = np.stack([np.c_[x, y], np.c_[x1, y], np.c_[x, y1], np.c_[x1, y1]], axis=1) * s - 0.5
        right = self.calib.camera("right")
        flat = corners.reshape(-1, 2)
        uv = np.stack([right.project(self.calib.rays_to_plane(flat, z)) for z in z_range], axis=1) / s
        uv = uv.reshape(len(bboxes), -1, 2)
        lo, hi = (
            np.floor(uv.min(axis=1)).astype(int) - BOX_MARGIN_PX,
            np.ceil(uv.max(axis=1)).astype(int) + BOX_MARGIN_PX,
        )
        return [(int(a), int(b), int(c) + 1, int(d) + 1) for (a, b), (c, d) in zip(lo, hi)]
