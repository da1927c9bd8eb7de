"""Colour segmentation shared by the fragment and mark detectors.

Thresholds run in HSV at reduced resolution (fast); centroids are then refined at full
resolution with soft weights (saturation ramps across anti-aliased edges), which places them to
a few hundredths of a pixel instead of the quantisation of a binary mask.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from autonomy.config import PerceptionConfig
from autonomy.geometry import Array


def hue_mask(hsv: Array, lo: int, hi: int, cfg: PerceptionConfig) -> Array:
    """uint8 mask (0/255) of pixels with hue in [lo, hi] (wrapping when lo > hi), saturated and bright."""
    s_lo, v_lo = cfg.min_saturation, cfg.min_value
    if lo <= hi:
        return cv2.inRange(hsv, (lo, s_lo, v_lo), (hi, 255, 255))
    a = cv2.inRange(hsv, (lo, s_lo, v_lo), (180, 255, 255))
    b = cv2.inRange(hsv, (0, s_lo, v_lo), (hi, 255, 255))
    return cv2.bitwise_or(a, b)


@dataclass
class ColourImage:
    """One camera image with its reduced-resolution HSV, computed once per frame."""

    bgr: Array
    scale: int
    small_hsv: Array = field(init=False)

    def __post_init__(self) -> None:
        h, w = self.bgr.shape[:2]
        small = cv2.resize(self.bgr, (w // self.scale, h // self.scale), interpolation=cv2.INTER_AREA)
        self.small_hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)

    def soft_centroid(
        self,
        region_small: Array,
        bbox_small: tuple[int, int, int, int],
        lo: int,
        hi: int,
        value_ramp: tuple[float, float] | None = None,
        dilate: bool = True,
    ) -> tuple[Array, float]:
        """Full-resolution centroid (u, v) [px] of a region and its weight (pixel area).

        region_small: boolean mask of the region within bbox_small (x, y, w, h) at reduced scale.
        Pixels count by how saturated they are, within the hue range, near the region; with
        ``value_ramp`` (v0, v1) also by brightness, so that only the lit top of a fragment counts
        and not its shaded sides. ``dilate=False`` when the caller has already grown the region
        (without growing into a neighbour it touches).
        """
        s = self.scale
        x, y, w, h = bbox_small
        pad = 2
        X0, Y0 = max((x - pad) * s, 0), max((y - pad) * s, 0)
        H, W = self.bgr.shape[:2]
        X1, Y1 = min((x + w + pad) * s, W), min((y + h + pad) * s, H)
        roi = self.bgr[Y0:Y1, X0:X1]
        hsv = cv2.cvtColor(roi, cv2.COLOR_BGR2HSV)
        hue = hsv[:, :, 0].astype(np.int16)
        sat = hsv[:, :, 1].astype(np.float32)
        # Hue test widened a little: edge pixels blend towards grey and keep their hue.
        tol = 6
        if lo <= hi:
            in_hue = (hue >= lo - tol) & (hue <= hi + tol)
        else:
            in_hue = (hue >= lo - tol) | (hue <= hi + tol)
        # The region, upsampled and dilated so that anti-aliased edge pixels are included.
        big = np.zeros(((h + 2 * pad) * s, (w + 2 * pad) * s), np.uint8)
        reg = cv2.resize(region_small.astype(np.uint8), (w * s, h * s), interpolation=cv2.INTER_NEAREST)
        big[pad * s : pad * s + h * s, pad * s : pad * s + w * s] = reg
        oy, ox = Y0 - (y - pad) * s, X0 - (x - pad) * s
        big = big[oy : oy + (Y1 - Y0), ox : ox + (X1 - X0)]
        if dilate:
            big = cv2.dilate(big, np.ones((2 * s + 1, 2 * s + 1), np.uint8))
        weight = np.clip((sat - 20.0) / 160.0, 0.0, 1.0) * in_hue * (big > 0)
        if value_ramp is not None:
            v0, v1 = value_ramp
            weight = weight * np.clip((hsv[:, :, 2].astype(np.float32) - v0) / (v1 - v0), 0.0, 1.0)
        total = float(weight.sum())
        if total <= 0:
            cx, cy = x * s + w * s / 2, y * s + h * s / 2
            return np.array([cx, cy]), 0.0
        ys, xs = np.mgrid[Y0:Y1, X0:X1]
        return np.array([(weight * xs).sum() / total, (weight * ys).sum() / total]), total
