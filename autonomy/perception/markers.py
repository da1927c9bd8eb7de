"""Gripper pose from the coloured marks (paper, Section V-A2), and the pickup check.

Each finger carries two dots of its own colour. Their 3D positions (stereo) give the finger
vectors; as in the paper the position comes from the two marks nearest the jaw axis (the
"upper" marks), the orientation from the mean finger vector (the jaws' centre line) and their
normal (the jaw axis). When the marks cannot give a trustworthy pose the result says why
instead: out of view, occluded, in one view only, ambiguous, or jaws too closed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from autonomy.config import PerceptionConfig
from autonomy.geometry import Array, transform_points
from autonomy.kinematics import JAW_LENGTH, JAW_RADIUS, MARK_COLOUR_NAMES, MARK_POSITIONS, ArmSide
from autonomy.perception.calibration import StereoCalibration, kabsch
from autonomy.perception.colour import ColourImage

MIN_OPENING = np.deg2rad(8.0)  # below this the finger vectors are too parallel for a normal


@dataclass(frozen=True)
class GripperDetection:
    """The detected pose of one gripper, or None with the reason it is not seen."""

    arm: ArmSide
    T_world_gripper: Array | None
    opening: float = 0.0  # angle between the fingers [rad]
    reason: str = ""
    marks: dict[tuple[int, int], Array] = field(default_factory=dict)  # (finger, 0 near / 1 tip) -> world

    @property
    def seen(self) -> bool:
        return self.T_world_gripper is not None


def _blobs(img: ColourImage, name: str, cfg: PerceptionConfig) -> list[Array]:
    """Full-resolution soft centroids of the blobs of one mark colour."""
    lo, hi = _hues(cfg)[name]
    out = []
    for region, bbox in img.mark_regions(cfg)[name]:
        c, weight = img.soft_centroid(region, bbox, lo, hi)
        if weight >= cfg.min_mark_area_px:
            out.append(c)
    return out


def _hues(cfg: PerceptionConfig) -> dict[str, tuple[int, int]]:
    return {name: (lo, hi) for name, lo, hi in cfg.mark_hues}


def detect_gripper(
    left: ColourImage, right: ColourImage, calib: StereoCalibration, arm: ArmSide, cfg: PerceptionConfig
) -> GripperDetection:
    """The gripper pose of one arm from its four marks seen in both views."""
    points: dict[tuple[int, int], Array] = {}
    pairs: dict[int, tuple[list[Array], list[Array]]] = {}
    for finger in (0, 1):
        name = MARK_COLOUR_NAMES[(arm, finger)]
        bl, br = _blobs(left, name, cfg), _blobs(right, name, cfg)
        if len(bl) > 2 or len(br) > 2:
            return GripperDetection(
                arm, None, reason=f"ambiguous: more than two {MARK_COLOUR_NAMES[(arm, finger)]} marks"
            )
        if len(bl) < 2 and len(br) < 2:
            return GripperDetection(arm, None, reason=f"occluded or out of view: finger {finger} marks not seen")
        if len(bl) < 2 or len(br) < 2:
            where = "left" if len(bl) < 2 else "right"
            return GripperDetection(arm, None, reason=f"finger {finger} marks hidden in the {where} view")
        pairs[finger] = (bl, br)
    for finger, (bl, br) in pairs.items():
        # Two marks per view: pair them by rectified row, in the order that agrees best.
        ra, rb = calib.rectified("left", np.array(bl)), calib.rectified("right", np.array(br))
        straight = abs(ra[0, 1] - rb[0, 1]) + abs(ra[1, 1] - rb[1, 1])
        crossed = abs(ra[0, 1] - rb[1, 1]) + abs(ra[1, 1] - rb[0, 1])
        if crossed < straight:
            br = [br[1], br[0]]
        if min(straight, crossed) > 2 * cfg.max_row_error_px:
            return GripperDetection(arm, None, reason=f"ambiguous: finger {finger} marks do not match across views")
        P = calib.triangulate(np.array(bl), np.array(br))
        points[(finger, 0)], points[(finger, 1)] = P[0], P[1]
    # The marks nearest the jaw axis ("upper" marks) are the closest pair across the fingers.
    best = None
    for a in (0, 1):
        for b in (0, 1):
            d = np.linalg.norm(points[(0, a)] - points[(1, b)])
            if best is None or d < best[0]:
                best = (d, a, b)
    assert best is not None
    _, a, b = best
    u0, t0 = points[(0, a)], points[(0, 1 - a)]
    u1, t1 = points[(1, b)], points[(1, 1 - b)]
    v0, v1 = t0 - u0, t1 - u1
    spacing = MARK_POSITIONS[1] - MARK_POSITIONS[0]
    for v in (v0, v1):
        if not 0.5 * spacing < np.linalg.norm(v) < 1.5 * spacing:
            return GripperDetection(arm, None, reason="ambiguous: mark spacing does not match the jaws")
    d0, d1 = v0 / np.linalg.norm(v0), v1 / np.linalg.norm(v1)
    opening = float(np.arccos(np.clip(d0 @ d1, -1.0, 1.0)))
    marks = {(0, 0): u0, (0, 1): t0, (1, 0): u1, (1, 1): t1}
    if opening < MIN_OPENING:
        return GripperDetection(arm, None, opening, "jaws too closed: the finger normal is undefined", marks)
    # The paper's construction (centre line from the mean finger vector, normal from their cross
    # product) fixes which way the jaws face; then all four marks are fitted at once to where
    # the tool drawing puts them for this opening, which averages out the noise of each mark.
    x = d0 + d1
    z = np.cross(d0, d1)
    if z @ np.cross(x, u1 - u0) < 0:  # finger 1 lies on the +y side of finger 0
        return GripperDetection(arm, None, opening, "ambiguous: fingers in the wrong order", marks)
    model, measured = [], []
    for finger, sign in ((0, -1.0), (1, 1.0)):
        angle = sign * opening / 2
        for k, along in enumerate(MARK_POSITIONS):
            model.append([along * np.cos(angle), along * np.sin(angle), JAW_RADIUS])
            measured.append(marks[(finger, k)])
    T, _ = kabsch(np.array(model), np.array(measured))
    return GripperDetection(arm, T, opening, "", marks)


@dataclass(frozen=True)
class PickupCheck:
    """Whether a fragment is held between the jaws, from red pixels in both views."""

    holding: bool
    confidence: float  # 0..1
    red_fraction: tuple[float, float]  # in the projected jaw region, left and right


def pickup_check(
    frame_left: Array,
    frame_right: Array,
    calib: StereoCalibration,
    T_world_gripper: Array,
    opening: float,
    cfg: PerceptionConfig,
) -> PickupCheck:
    """Look for foam in the region between and just beyond the jaws, in both views."""
    # Sample the jaw region in the gripper frame: between the fingers and a few mm past the tips.
    rs = np.linspace(0.002, JAW_LENGTH + 0.003, 8)
    angs = np.linspace(-0.5, 0.5, 7) * max(opening, np.deg2rad(20.0))
    zs = (-0.002, 0.0, 0.002)
    pts = np.array([[r * np.cos(a), r * np.sin(a), z] for r in rs for a in angs for z in zs])
    pw = transform_points(T_world_gripper, pts)
    fractions = []
    lo, hi = cfg.fragment_hue
    for side, img in (("left", frame_left), ("right", frame_right)):
        uv = calib.camera(side).project(pw)
        h, w = img.shape[:2]
        ok = (uv[:, 0] >= 0) & (uv[:, 0] < w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] < h - 1)
        if not ok.any():
            fractions.append(0.0)
            continue
        px = np.round(uv[ok]).astype(int)
        hsv = cv2.cvtColor(img[px[:, 1], px[:, 0]].reshape(-1, 1, 3), cv2.COLOR_BGR2HSV).reshape(-1, 3)
        hue = hsv[:, 0]
        red = ((hue >= lo) | (hue <= hi)) & (hsv[:, 1] >= cfg.min_saturation) & (hsv[:, 2] >= cfg.min_value)
        fractions.append(float(red.mean()))
    # A held fragment fills a good part of the region in both views; a strand in one view is not enough.
    confidence = float(np.clip(min(fractions) / 0.15, 0.0, 1.0))
    return PickupCheck(confidence >= 0.5, confidence, (fractions[0], fractions[1]))
