"""A lump of red that is two fragments, one lying partly on the other (clutter): split by height.

Two fragments at one height are parted at the lump's neck (``fragments._split_lump``); one lying
on another often shows no neck, and the two views may part it differently. Its outline, though,
is at two heights: each image row of the rectified pair crosses the lump's outline at a left and
a right end, and the two views' ends triangulate to the heights of the tops they bound. When
those heights fall into two groups at least ``perception.stack_split_m`` apart, the lump is two
tops: each pixel goes to the group of its nearest outline point, and each part is placed at its
group's height (its top), not at the triangulated centroid of the whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from autonomy.config import PerceptionConfig
from autonomy.geometry import Array
from autonomy.perception.calibration import StereoCalibration
from autonomy.perception.colour import ColourImage
from autonomy.perception.tissue import region_saturation


@dataclass(frozen=True)
class Level:
    """One top of a split lump: its centroid (x, y, z) [m], world outline (N, 2) [m], the
    full-resolution left pixel of its centroid, and its interior's median saturation."""

    centroid: Array
    outline: Array
    pixel: Array
    saturation: float


def _dense(contour: Array) -> Array:
    """The closed outline with points no more than a pixel apart."""
    nxt = np.roll(contour, -1, axis=0)
    k = np.maximum(1, np.ceil(np.linalg.norm(nxt - contour, axis=1)).astype(int))
    idx = np.repeat(np.arange(len(contour)), k)
    frac = (np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
    return contour[idx] + (nxt - contour)[idx] * frac[:, None]  # type: ignore[no-any-return]


def _row_ends(rect: Array) -> tuple[Array, Array, Array]:
    """The rectified rows the outline crosses, and for each the indices of its left-most and
    right-most points there."""
    rows = np.round(rect[:, 1]).astype(int)
    order = np.lexsort((rect[:, 0], rows))  # by row, then by x within a row
    r = rows[order]
    first = np.flatnonzero(np.r_[True, r[1:] != r[:-1]])
    last = np.r_[first[1:] - 1, len(r) - 1]
    return r[first], order[first], order[last]


def outline_heights(
    calib: StereoCalibration, contour_left: Array, contour_right: Array, trim: float = 0.1
) -> tuple[Array, Array, Array]:
    """Heights [m] of a lump's outline where rows cross it, from both views' row ends, the left
    outline points (N, 2) [px] they belong to and their places along it (0-1); the top and
    bottom ``trim`` of rows (where an outline runs along a row and its ends are ill-defined)
    left out."""
    cl, cr = _dense(contour_left), _dense(contour_right)
    rows_l, lo_l, hi_l = _row_ends(calib.rectified("left", cl))
    rows_r, lo_r, hi_r = _row_ends(calib.rectified("right", cr))
    rows, kl, kr = np.intersect1d(rows_l, rows_r, assume_unique=True, return_indices=True)
    if len(rows) < 8:
        return np.zeros(0), np.zeros((0, 2)), np.zeros(0)
    cut = int(len(rows) * trim)
    kl, kr = kl[cut : len(rows) - cut], kr[cut : len(rows) - cut]
    il = np.column_stack([lo_l[kl], hi_l[kl]]).ravel()
    ir = np.column_stack([lo_r[kr], hi_r[kr]]).ravel()
    z = calib.triangulate(cl[il], cr[ir])[:, 2]
    return z, cl[il], il / len(cl)


def arcs(place: Array, high: Array) -> int:
    """How many runs of one level the outline's points make, taken in order along it (a lump of
    two tops has two, one of each; noise on one top's outline makes many)."""
    labels = high[np.argsort(place)].astype(int)
    if len(labels) >= 5:  # a point or two of the other level within a run is noise
        pad = np.r_[labels[-2:], labels, labels[:2]]
        labels = (np.convolve(pad, np.ones(5), "valid") >= 3).astype(int)
    changes = int(np.count_nonzero(labels != np.roll(labels, 1)))
    return max(changes, 1)


def two_levels(z: Array, min_gap_m: float, min_share: float = 0.2) -> float | None:
    """The height [m] parting two groups of outline heights (Otsu's split of the sorted heights,
    the extreme 5% at each end left out), or None when they are one group: the groups' medians less than ``min_gap_m`` apart, or either
    under ``min_share`` of the points."""
    if len(z) < 10:
        return None
    s = np.sort(z)
    s = s[
        int(0.05 * len(s)) : len(s) - int(0.05 * len(s))
    ]  # row ends matched across the two views' outlines err at times
    n = len(s)
    k = np.arange(1, n)
    c = np.cumsum(s)
    m0, m1 = c[:-1] / k, (c[-1] - c[:-1]) / (n - k)
    best = int(np.argmax(k * (n - k) * (m1 - m0) ** 2))
    lo, hi = s[: best + 1], s[best + 1 :]
    if min(len(lo), len(hi)) < min_share * n or float(np.median(hi) - np.median(lo)) < min_gap_m:
        return None
    return float(0.5 * (lo[-1] + hi[0]))


def split_by_height(
    calib: StereoCalibration,
    mask: Array,
    bbox: tuple[int, int, int, int],
    contour_left: Array,
    contour_right: Array,
    img: ColourImage,
    cfg: PerceptionConfig,
) -> list[Level] | None:
    """The tops of a lump (its left ``mask`` at reduced scale within ``bbox``, its outline in
    both views at full resolution) when it is two at different heights; None when it is one."""
    z, pts, place = outline_heights(calib, contour_left, contour_right)
    part = two_levels(z, cfg.stack_split_m)
    if part is None:
        return None
    high = z > part
    if arcs(place, high) > 2:  # the levels interleave along the outline: one top, seen noisily
        return None
    s = img.scale
    ys, xs = np.nonzero(mask)
    px = np.column_stack([(xs + bbox[0] + 0.5) * s - 0.5, (ys + bbox[1] + 0.5) * s - 0.5])
    label = high[cKDTree(pts).query(px)[1]]
    out = []
    for level in (False, True):
        sel = label == level
        if sel.sum() < 4:
            return None
        height = float(np.median(z[high == level]))
        sub = np.zeros_like(mask, dtype=np.uint8)
        sub[ys[sel], xs[sel]] = 1
        contours, _ = cv2.findContours(sub, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cnt = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(float)
        outline = calib.rays_to_plane((cnt + [bbox[0], bbox[1]] + 0.5) * s - 0.5, height)[:, :2]
        pixel = px[sel].mean(axis=0)
        centre = calib.rays_to_plane(pixel[None], height)[0]
        sat = region_saturation(img.small_hsv, sub.astype(bool), bbox[0], bbox[1])
        out.append(Level(centre, outline, pixel, sat))
    return out
