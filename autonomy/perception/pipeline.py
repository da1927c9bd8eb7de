"""One call per stereo frame: fragments and both grippers, with per-stage timings."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from autonomy.config import PerceptionConfig
from autonomy.kinematics import ARMS, ArmSide
from autonomy.perception.calibration import StereoCalibration
from autonomy.perception.colour import ColourImage
from autonomy.perception.fragments import FragmentDetection, detect_fragments
from autonomy.perception.markers import GripperDetection, detect_gripper
from autonomy.ports import StereoFrame
from autonomy.scene import Receptacle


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
        t0 = time.perf_counter()
        left, right = ColourImage(frame.left, self.cfg.downscale), ColourImage(frame.right, self.cfg.downscale)
        t1 = time.perf_counter()
        frags = detect_fragments(left, right, self.calib, self.cfg, self.receptacle)
        t2 = time.perf_counter()
        grippers = {arm: detect_gripper(left, right, self.calib, arm, self.cfg) for arm in ARMS}
        t3 = time.perf_counter()
        timings = {"colour": t1 - t0, "fragments": t2 - t1, "grippers": t3 - t2, "total": t3 - t0}
        return Detections(frame.t, tuple(frags), grippers, timings)
