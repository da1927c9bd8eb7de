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

# Soft weight of a pixel by its saturation: 0 at grey, 1 once fully coloured (a lookup table).
_SATURATION_WEIGHT = np.clip((np.arange(256, dtype=np.float32) - 20.0) / 160.0, 0.0, 1.0)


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
class Blob:
    """One connected region of a colour mask at reduced scale: its bounding box (whole-image
    coordinates), pixel count, and its boolean mask within that box."""

    x: int
    y: int
    w: int
    h: int
    area: int
    region: Array

    @property
    def bbox(self) -> tuple[int, int, int, int]:
        return (self.x, self.y, self.w, self.h)


Box = tuple[int, int, int, int]  # (x0, y0, x1, y1) at reduced scale, ends exclusive


@dataclass
class ColourImage:
    """One camera image with its reduced-resolution HSV, computed once per frame.

    With ``boxes`` only those parts of the image are converted and searched (the rest reads as
    unsaturated black): the right image of a stereo pair needs only the epipolar neighbourhoods
    of what the left image showed. Regions cut by a box's edge are ``truncated`` and dropped.
    """

    bgr: Array
    scale: int
    boxes: list[Box] | None = None
    small_hsv: Array = field(init=False)
    _covered: Array | None = field(init=False, default=None)
    _marks: dict[str, list[tuple[Array, tuple[int, int, int, int]]]] | None = field(init=False, default=None)

    def __post_init__(self) -> None:
        h, w = self.bgr.shape[:2]
        sh, sw = h // self.scale, w // self.scale
        if self.boxes is None:
            self.small_hsv = self._hsv(self.bgr, sw, sh)
            return
        self.boxes = merge_boxes(self.boxes, sw, sh)
        self.small_hsv = np.zeros((sh, sw, 3), np.uint8)
        self._covered = np.zeros((sh, sw), bool)
        s = self.scale
        for x0, y0, x1, y1 in self.boxes:
            self.small_hsv[y0:y1, x0:x1] = self._hsv(self.bgr[y0 * s : y1 * s, x0 * s : x1 * s], x1 - x0, y1 - y0)
            self._covered[y0:y1, x0:x1] = True

    def _hsv(self, bgr: Array, w: int, h: int) -> Array:
        # For a whole-number factor, bilinear sampling at the block centres is the block mean
        # (what INTER_AREA computes), and faster.
        interp = cv2.INTER_LINEAR if self.scale == 2 else cv2.INTER_AREA
        return cv2.cvtColor(cv2.resize(bgr, (w, h), interpolation=interp), cv2.COLOR_BGR2HSV)

    def blobs(
        self, lo: int, hi: int, cfg: PerceptionConfig, min_value: float | None = None, open_px: int = 0
    ) -> list[Blob]:
        """Connected regions of ``hue_mask`` (opened by an ``open_px`` square when > 0).

        Labelled box by box: the boxes are merged until they are apart, so no region spans two,
        and a region that reaches a box's edge inside the image is dropped (it may be cut).
        """
        H, W = self.small_hsv.shape[:2]
        out = []
        for x0, y0, x1, y1 in self.boxes or [(0, 0, W, H)]:
            mask = hue_mask(self.small_hsv[y0:y1, x0:x1], lo, hi, cfg, min_value)
            if open_px:
                mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((open_px, open_px), np.uint8))
            n, labels, stats, _ = cv2.connectedComponentsWithStatsWithAlgorithm(mask, 8, cv2.CV_32S, cv2.CCL_GRANA)
            for k in range(1, n):
                x, y, w, h, area = (int(v) for v in stats[k])
                if self.truncated(x + x0, y + y0, w, h):
                    continue
                out.append(Blob(x + x0, y + y0, w, h, area, labels[y : y + h, x : x + w] == k))
        return out

    def truncated(self, x: int, y: int, w: int, h: int) -> bool:
        """Whether a region's bounding box (reduced scale) reaches past the converted boxes."""
        if self._covered is None:
            return False
        H, W = self._covered.shape
        return not bool(self._covered[max(y - 1, 0) : min(y + h + 1, H), max(x - 1, 0) : min(x + w + 1, W)].all())

    def mark_regions(self, cfg: PerceptionConfig) -> dict[str, list[tuple[Array, tuple[int, int, int, int]]]]:
        """Regions of each mark colour (mask within bbox, bbox), labelled once for all colours."""
        if self._marks is None:
            lo = min(h_lo for _, h_lo, _ in cfg.mark_hues)
            hi = max(h_hi for _, _, h_hi in cfg.mark_hues)
            out: dict[str, list[tuple[Array, tuple[int, int, int, int]]]] = {name: [] for name, _, _ in cfg.mark_hues}
            hue = self.small_hsv[:, :, 0]
            for blob in self.blobs(lo, hi, cfg):
                x, y, w, h = blob.bbox
                if blob.area * self.scale**2 < cfg.min_mark_area_px:
                    continue
                region = blob.region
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
        weight = _SATURATION_WEIGHT[hsv[:, :, 1]] * keep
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


def merge_boxes(boxes: list[Box], width: int, height: int) -> list[Box]:
    """Boxes clipped to the image, overlapping or touching ones replaced by their union, so that
    no pixel is converted twice and no region can span two boxes."""
    out = [
        (max(x0, 0), max(y0, 0), min(x1, width), min(y1, height))
        for x0, y0, x1, y1 in boxes
        if min(x1, width) > max(x0, 0) and min(y1, height) > max(y0, 0)
    ]
    merged = True
    while merged:
        merged = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                a, b = out[i], out[j]
                # Touching counts as overlapping: merged boxes are at least a pixel apart.
                if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    out[i] = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    del out[j]
                    merged = True
                    break
            if merged:
                break
    return out


def colour_boxes(bgr: Array, scale: int, cfg: PerceptionConfig, step: int = 4, margin: int = 8) -> list[Box]:
    """Boxes (at 1/``scale``) around everything saturated in a coarse sample of the image.

    A nearest-neighbour sample every ``step`` pixels costs a fraction of the full conversion and
    still hits every fragment and every mark (each spans several samples); the thresholds are
    looser than the detectors' so that the boxes hold whole regions, and regions that still
    reach a box's edge are dropped as truncated, never cut.
    """
    h, w = bgr.shape[:2]
    coarse = cv2.resize(bgr, (w // step, h // step), interpolation=cv2.INTER_NEAREST)
    hsv = cv2.cvtColor(coarse, cv2.COLOR_BGR2HSV)
    mask = cv2.inRange(hsv, (0, int(0.8 * cfg.min_saturation), int(0.8 * cfg.min_value)), (180, 255, 255))
    _, _, stats, _ = cv2.connectedComponentsWithStats(mask)
    f = step / scale
    return [
        (int(x * f) - margin, int(y * f) - margin, int((x + bw) * f) + margin, int((y + bh) * f) + margin)
        for x, y, bw, bh, _ in stats[1:]
    ]
