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


def hue_mask(hsv: Array, lo: int, hi: int, cfg: PerceptionConfig, min_value: float | None = None) -> Array:
    """uint8 mask (0/255) of pixels with hue in [lo, hi] (wrapping when lo > hi), saturated and bright."""
    s_lo = cfg.min_saturation
    v_lo = cfg.min_value if min_value is None else min_value
    if lo <= hi:
        return cv2.inRange(hsv, (lo, s_lo, v_lo), (hi, 255, 255))
    a = cv2.inRange(hsv, (lo, s_lo, v_lo), (180, 255, 255))
    b = cv2.inRange(hsv, (0, s_lo, v_lo), (hi, 255, 255))
    return cv2.bitwise_or(a, b)


@dataclass(frozen=True)
class Components:
    """Connected components labelled within the box (x0, y0) around a mask's pixels.

    ``stats`` rows are (x, y, w, h, area) in whole-image coordinates, as OpenCV gives them;
    ``region(k)`` is component k's boolean mask within its own bounding box.
    """

    n: int
    labels: Array
    stats: Array
    x0: int
    y0: int

    def region(self, k: int) -> Array:
        x, y, w, h, _ = self.stats[k]
        return self.labels[y - self.y0 : y - self.y0 + h, x - self.x0 : x - self.x0 + w] == k


def components(mask: Array) -> Components:
    """Connected components of a 0/255 mask; labelling an empty or sparse mask costs little."""
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0 or h == 0:
        return Components(1, np.zeros((0, 0), np.int32), np.zeros((1, 5), np.int32), 0, 0)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask[y : y + h, x : x + w])
    stats[:, 0] += x
    stats[:, 1] += y
    return Components(n, lab, stats, x, y)


@dataclass
class ColourImage:
    """One camera image with its reduced-resolution HSV, computed once per frame."""

    bgr: Array
    scale: int
    small_hsv: Array = field(init=False)
    _marks: dict[str, list[tuple[Array, tuple[int, int, int, int]]]] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        h, w = self.bgr.shape[:2]
        # For a whole-number factor, bilinear sampling at the block centres is the block mean
        # (what INTER_AREA computes), and faster.
        interp = cv2.INTER_LINEAR if self.scale == 2 else cv2.INTER_AREA
        small = cv2.resize(self.bgr, (w // self.scale, h // self.scale), interpolation=interp)
        self.small_hsv = cv2.cvtColor(small, cv2.COLOR_BGR2HSV)

    def mark_regions(self, cfg: PerceptionConfig) -> dict[str, list[tuple[Array, tuple[int, int, int, int]]]]:
        """Regions of each mark colour (mask within bbox, bbox), labelled once for all colours."""
        if self._marks is None:
            lo = min(h_lo for _, h_lo, _ in cfg.mark_hues)
            hi = max(h_hi for _, _, h_hi in cfg.mark_hues)
            comp = components(hue_mask(self.small_hsv, lo, hi, cfg))
            out: dict[str, list[tuple[Array, tuple[int, int, int, int]]]] = {name: [] for name, _, _ in cfg.mark_hues}
            hue = self.small_hsv[:, :, 0]
            for k in range(1, comp.n):
                x, y, w, h, area = comp.stats[k]
                if area * self.scale**2 < cfg.min_mark_area_px:
                    continue
                region = comp.region(k)
                mean_hue = float(hue[y : y + h, x : x + w][region].mean())  # these hues do not wrap
                for name, h_lo, h_hi in cfg.mark_hues:
                    if h_lo <= mean_hue <= h_hi:
                        out[name].append((region, (int(x), int(y), int(w), int(h))))
            self._marks = out
        return self._marks

    def soft_centroid(
        self,
        region_small: Array,
        bbox_small: tuple[int, int, int, int],
        lo: int,
        hi: int,
        value_ramp: tuple[float, float] | None = None,
        dilate: bool = True,
        full_resolution: bool = True,
    ) -> tuple[Array, float]:
        """Full-resolution centroid (u, v) [px] of a region and its weight (pixel area).

        region_small: boolean mask of the region within bbox_small (x, y, w, h) at reduced scale.
        Pixels count by how saturated they are, within the hue range, near the region; with
        ``value_ramp`` (v0, v1) also by brightness, so that only the lit top of a fragment counts
        and not its shaded sides. ``dilate=False`` when the caller has already grown the region
        (without growing into a neighbour it touches).
        """
        s = self.scale if full_resolution else 1
        x, y, w, h = bbox_small
        pad = 2
        H, W = self.bgr.shape[:2] if full_resolution else self.small_hsv.shape[:2]
        X0, Y0 = max((x - pad) * s, 0), max((y - pad) * s, 0)
        X1, Y1 = min((x + w + pad) * s, W), min((y + h + pad) * s, H)
        if full_resolution:
            hsv = cv2.cvtColor(self.bgr[Y0:Y1, X0:X1], cv2.COLOR_BGR2HSV)
        else:
            hsv = self.small_hsv[Y0:Y1, X0:X1]
        tol = 6  # hue test widened a little: edge pixels blend towards grey and keep their hue
        if lo <= hi:
            in_hue = cv2.inRange(hsv, (max(lo - tol, 0), 0, 0), (hi + tol, 255, 255))
        else:
            in_hue = cv2.bitwise_or(
                cv2.inRange(hsv, (lo - tol, 0, 0), (180, 255, 255)), cv2.inRange(hsv, (0, 0, 0), (hi + tol, 255, 255))
            )
        # The region, upsampled and (unless told otherwise) dilated over its anti-aliased edge.
        big = cv2.copyMakeBorder(region_small.astype(np.uint8), pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        if s > 1:
            big = cv2.resize(big, ((w + 2 * pad) * s, (h + 2 * pad) * s), interpolation=cv2.INTER_NEAREST)
        oy, ox = Y0 - (y - pad) * s, X0 - (x - pad) * s
        big = big[oy : oy + (Y1 - Y0), ox : ox + (X1 - X0)]
        if dilate:
            big = cv2.dilate(big, np.ones((2 * s + 1, 2 * s + 1), np.uint8))
        keep = (big > 0) & (in_hue > 0)
        weight = np.clip((hsv[:, :, 1].astype(np.float32) - 20.0) / 160.0, 0.0, 1.0) * keep
        if value_ramp is not None:
            v0, v1 = value_ramp
            weight *= np.clip((hsv[:, :, 2].astype(np.float32) - v0) / (v1 - v0), 0.0, 1.0)
        m = cv2.moments(weight.astype(np.float32))
        total = float(m["m00"])
        if total <= 0:
            return self.to_full(np.array([x + w / 2, y + h / 2])) if not full_resolution else np.array(
                [x * s + w * s / 2, y * s + h * s / 2]
            ), 0.0
        c = np.array([X0 + m["m10"] / total, Y0 + m["m01"] / total])
        if full_resolution:
            return c, total
        return self.to_full(c), total * self.scale**2

    def to_full(self, uv_small: Array) -> Array:
        """Reduced-scale pixel coordinates to full resolution (pixel centres at integers)."""
        return (np.asarray(uv_small) + 0.5) * self.scale - 0.5
