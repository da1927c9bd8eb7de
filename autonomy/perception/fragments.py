"""Fragment detection (paper, Section V-A1): HSV threshold, regions, centroids, disparity -> 3D.

Beyond the paper: touching fragments that the threshold lumps into one region (the paper's
multiple-grasp failures came from these) are split by a distance transform and watershed; each
fragment gets its world outline, a grasp point and a jaw angle across its narrow axis; a
fragment partly hidden by a jaw falls back to the paper's reference point, a constant offset
above the lower bound of its region in the image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment

from autonomy.config import PerceptionConfig
from autonomy.geometry import Array
from autonomy.perception.calibration import StereoCalibration
from autonomy.perception.colour import ColourImage
from autonomy.perception.stacks import Level, split_by_height
from autonomy.perception.tissue import p_diseased, region_saturation, tissue_of
from autonomy.scene import Receptacle, polygon_area

# A lump parted in one view and matched whole may be two fragments of different tissue: it is
# judged by its paler part, this percentile of its saturation (taking healthy tissue is the worst outcome).
LUMP_SATURATION_Q = 20.0


@dataclass(frozen=True)
class FragmentDetection:
    """A fragment as seen: world points [m], angles [rad] about world z."""

    centroid: Array  # top-surface centroid (x, y, z)
    grasp_point: Array  # where the jaws should close: the centroid at mid-height
    jaw_angle: float  # direction (in [0, pi)) along which the jaws close: the narrow axis
    outline: Array  # (N, 2) world x-y outline, seen from the left camera, at the fragment's height
    size: tuple[float, float]  # long and short width [m]
    pixel_left: Array
    pixel_right: Array
    occluded: bool = False  # partly hidden (by a jaw): centroid is the paper's reference point
    split: bool = False  # separated from a lump of touching fragments
    p_diseased: float = 1.0  # how likely it is diseased tissue, from its colour (``perception.tissue``)
    level: bool = False  # one of two tops of a lump parted by height, placed at its top (``stacks``)

    @property
    def tissue(self) -> str:
        """``diseased`` or ``healthy``, as its colour says."""
        return tissue_of(self.p_diseased)

    @property
    def tissue_confidence(self) -> float:
        """How sure the class is: the probability of the class named, 0.5-1."""
        return max(self.p_diseased, 1.0 - self.p_diseased)


@dataclass(frozen=True)
class Region:
    """One red region of one image (a fragment's lit top, or part of a lump), in pixels."""

    mask: Array  # boolean, reduced scale, within bbox
    bbox: tuple[int, int, int, int]  # reduced-scale x, y, w, h
    centroid: Array  # full-resolution pixel centroid
    area: float  # full-resolution pixels (soft)
    bottom: Array  # full-resolution pixel of the region's lower bound
    touches_tool: bool
    split: bool
    contour: Array  # full-resolution outline pixels (N, 2)
    saturation: float = 255.0  # the median HSV saturation of its interior (0-255)
    lumpy: bool = False  # not convex enough to be one fragment (``lump_solidity``), split or not
    whole: Region | None = None  # for a part split from a lump: the lump as one region


def _solidity(contour: Array) -> float:
    hull_area = cv2.contourArea(cv2.convexHull(contour))
    return cv2.contourArea(contour) / hull_area if hull_area > 0 else 1.0


def _split_lump(mask: Array, cfg: PerceptionConfig, min_core_px: float = 4.0, neck: float = 0.8) -> list[Array]:
    """Split a region of touching fragments at its necks.

    The thick parts of a concave region (the caller checks its solidity) are the peaks of its
    distance transform. Peaks are taken from the highest down; a peak becomes a core of its own
    only when every path to an accepted core narrows below ``neck`` times its own height (it is
    not connected to them where the region is thicker than that): a real neck, so that a single
    irregular fragment stays whole and a small fragment beside a large one is still found. Every
    pixel then goes to its nearest core.
    """
    m = np.pad(mask.astype(np.uint8), 2)
    dist = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    peaks_mask = ((dist >= cv2.dilate(dist, np.ones((3, 3), np.uint8))) & (dist >= min_core_px)).astype(np.uint8)
    n, plateau = cv2.connectedComponents(peaks_mask)
    peaks = []
    for k in range(1, n):
        ys, xs = np.nonzero(plateau == k)
        peaks.append((float(dist[ys[0], xs[0]]), int(ys[0]), int(xs[0])))
    peaks.sort(reverse=True)
    cores: list[tuple[float, int, int]] = []
    for p, y, x in peaks:
        _, level = cv2.connectedComponents((dist > neck * p).astype(np.uint8))
        if all(level[y, x] != level[cy, cx] for _, cy, cx in cores):
            cores.append((p, y, x))
    if len(cores) < 2:
        return [mask]
    seeds = np.zeros_like(m)
    for i, (p, y, x) in enumerate(cores, start=1):
        _, level = cv2.connectedComponents((dist > neck * p).astype(np.uint8))
        seeds[(level == level[y, x]) & (seeds == 0)] = i
    # Nearest core for every pixel (Voronoi of the cores).
    _, nearest = cv2.distanceTransformWithLabels(
        (seeds == 0).astype(np.uint8), cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_CCOMP
    )
    lut = np.zeros(int(nearest.max()) + 1, np.int32)
    for i, (_, y, x) in enumerate(cores, start=1):
        lut[nearest[y, x]] = i
    assign = lut[nearest]
    assign[m == 0] = 0
    parts = [(assign == i)[2:-2, 2:-2] for i in range(1, len(cores) + 1)]
    parts = [part for part in parts if part.sum() >= 4]
    return parts if len(parts) >= 2 else [mask]


def fragment_regions(img: ColourImage, cfg: PerceptionConfig) -> list[Region]:
    """The red regions of one image, touching fragments split apart, with refined centroids."""
    lo, hi = cfg.fragment_hue
    # Keep the lit tops only: the shaded side wall of the taller of two touching fragments then
    # separates their regions.
    s = img.scale
    min_area = cfg.min_fragment_area_px / (s * s)
    hsv = img.small_hsv
    out = []
    for blob in img.blobs(lo, hi, cfg, min_value=cfg.fragment_top_value[0], open_px=2):
        x, y, _, _ = blob.bbox
        if blob.area < min_area:
            continue
        region = blob.region
        contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        outline = max(contours, key=cv2.contourArea)
        lumpy = _solidity(outline) < cfg.lump_solidity
        parts = _split_lump(region, cfg) if lumpy else [region]
        # A lump parted is kept whole too: the other view may not part it so (a fragment on another).
        whole = _whole(img, region, blob.bbox, outline, cfg) if len(parts) > 1 else None
        for part in parts:
            if len(parts) > 1:
                # Grow the part over its anti-aliased edge, but not into the fragment it touches.
                grown = cv2.dilate(np.pad(part, 1).astype(np.uint8), np.ones((3, 3), np.uint8))[1:-1, 1:-1] > 0
                part = grown & ~(region & ~part)
            ys, xs = np.nonzero(part)
            px, py, pw, ph = x + xs.min(), y + ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1
            sub = part[ys.min() : ys.min() + ph, xs.min() : xs.min() + pw]
            centroid, weight = img.soft_centroid(
                sub, (px, py, pw, ph), lo, hi, cfg.fragment_top_value, dilate=len(parts) == 1, full_resolution=False
            )
            touches = _touches_tool(hsv, sub, px, py)
            bottom_row = ys.max()
            bx = xs[ys == bottom_row].mean()
            if len(parts) == 1:
                cnt = outline.reshape(-1, 2).astype(float) - [xs.min(), ys.min()]
            else:
                contours, _ = cv2.findContours(sub.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                cnt = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(float)
            contour = (cnt + [px, py] + 0.5) * s - 0.5
            bottom = np.array([(x + bx + 0.5) * s - 0.5, (y + bottom_row + 1.0) * s - 0.5])
            sat = region_saturation(hsv, sub, px, py)
            out.append(
                Region(
                    sub, (px, py, pw, ph), centroid, weight, bottom, touches, len(parts) > 1, contour, sat, lumpy, whole
                )
            )
    return out


def _whole(
    img: ColourImage, region: Array, bbox: tuple[int, int, int, int], outline: Array, cfg: PerceptionConfig
) -> Region:
    """A parted lump as one region (its reduced-scale ``region`` mask within ``bbox``), judged
    by its paler part's saturation (``LUMP_SATURATION_Q``)."""
    s, (x, y, _, _), lo, hi = img.scale, bbox, *cfg.fragment_hue
    centroid, weight = img.soft_centroid(
        region, bbox, lo, hi, cfg.fragment_top_value, dilate=True, full_resolution=False
    )
    ys, xs = np.nonzero(region)
    low = ys.max()
    bottom = np.array([(x + xs[ys == low].mean() + 0.5) * s - 0.5, (y + low + 1.0) * s - 0.5])
    contour = (outline.reshape(-1, 2).astype(float) + [x, y] + 0.5) * s - 0.5
    hsv = img.small_hsv
    sat = region_saturation(hsv, region, x, y, LUMP_SATURATION_Q)
    return Region(region, bbox, centroid, weight, bottom, _touches_tool(hsv, region, x, y), False, contour, sat, True)


def _touches_tool(hsv: Array, sub: Array, px: int, py: int, pad: int = 3) -> bool:
    """Whether a good part of the ring around a region is tool (dark, unsaturated: shaft, jaw)."""
    H, W = hsv.shape[:2]
    y0, x0 = max(py - pad, 0), max(px - pad, 0)
    y1, x1 = min(py + sub.shape[0] + pad, H), min(px + sub.shape[1] + pad, W)
    local = np.zeros((y1 - y0, x1 - x0), np.uint8)
    local[py - y0 : py - y0 + sub.shape[0], px - x0 : px - x0 + sub.shape[1]] = sub
    ring = (cv2.dilate(local, np.ones((5, 5), np.uint8)) > 0) & (local == 0)
    if not ring.any():
        return False
    patch = hsv[y0:y1, x0:x1]
    tool = (patch[:, :, 1] < 60) & (patch[:, :, 2] < 175)
    return bool(tool[ring].mean() > 0.15)


def _match(
    calib: StereoCalibration, left: list[Region], right: list[Region], cfg: PerceptionConfig
) -> list[tuple[int, int]]:
    """Pairs (i_left, i_right) by rectified row, positive disparity and similar size."""
    if not left or not right:
        return []
    rl = calib.rectified("left", np.array([r.centroid for r in left]))
    rr = calib.rectified("right", np.array([r.centroid for r in right]))
    dy = np.abs(rl[:, None, 1] - rr[None, :, 1])
    ratio = np.array([r.area for r in left])[:, None] / np.maximum([r.area for r in right], 1.0)[None, :]
    ok = (dy <= cfg.max_row_error_px) & (ratio > 0.5) & (ratio < 2.0)
    cost = np.full(dy.shape, 1e6)
    ii, jj = np.nonzero(ok)
    if len(ii):
        z = calib.triangulate(np.array([left[i].centroid for i in ii]), np.array([right[j].centroid for j in jj]))[:, 2]
        good = (z >= cfg.height_range_m[0]) & (z <= cfg.height_range_m[1])
        cost[ii[good], jj[good]] = dy[ii[good], jj[good]] + 5.0 * np.abs(np.log(ratio[ii[good], jj[good]]))
    rows, cols = linear_sum_assignment(cost)
    return [(int(i), int(j)) for i, j in zip(rows, cols) if cost[i, j] < 1e5]


def narrow_axis(outline: Array) -> tuple[float, tuple[float, float]]:
    """Jaw angle across the narrow axis [rad, in [0, pi)], and (long, short) widths [m].

    From the second moments of the outline points: the long axis is at
    0.5 * atan2(2 s_xy, s_xx - s_yy); the jaws close across it.
    """
    d = outline - outline.mean(axis=0)
    sxx, syy, sxy = float(d[:, 0] @ d[:, 0]), float(d[:, 1] @ d[:, 1]), float(d[:, 0] @ d[:, 1])
    major = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    narrow = major + np.pi / 2
    u = np.array([np.cos(major), np.sin(major)])
    v = np.array([-u[1], u[0]])
    return float(narrow % np.pi), (float(np.ptp(d @ u)), float(np.ptp(d @ v)))


def detect_fragments(
    left: ColourImage,
    right: ColourImage,
    calib: StereoCalibration,
    cfg: PerceptionConfig,
    receptacle: Receptacle | None = None,
    regions_left: list[Region] | None = None,
) -> list[FragmentDetection]:
    """Fragments seen by both cameras, in the world frame; those already in the receptacle are left out.

    ``regions_left``: the left image's regions when the caller has found them already.
    """
    rl = fragment_regions(left, cfg) if regions_left is None else regions_left
    rr = fragment_regions(right, cfg)
    pairs, levels = _pairs(calib, rl, rr, left, cfg)
    out = []
    for lv, pixel_right in levels:
        if receptacle is not None and _in_receptacle(lv.centroid, receptacle, cfg):
            continue
        if not cfg.height_range_m[0] <= lv.centroid[2] <= cfg.height_range_m[1]:
            continue
        angle, size = narrow_axis(lv.outline)
        c, pd = lv.centroid, p_diseased(lv.saturation, cfg)
        grasp = c * [1.0, 1.0, 0.5]
        out.append(FragmentDetection(c, grasp, angle, lv.outline, size, lv.pixel, pixel_right, False, True, pd, True))
    if not pairs:
        return _merge_cut_pieces(out)
    occluded = [a.touches_tool or b.touches_tool for a, b in pairs]
    uv_l = np.array(
        [a.bottom - [0, cfg.occlusion_offset_px] if occ else a.centroid for (a, _), occ in zip(pairs, occluded)]
    )
    uv_r = np.array(
        [b.bottom - [0, cfg.occlusion_offset_px] if occ else b.centroid for (_, b), occ in zip(pairs, occluded)]
    )
    P = calib.triangulate(uv_l, uv_r)
    for (ra, rb), p, occ, a, b in zip(pairs, P, occluded, uv_l, uv_r):
        if receptacle is not None and _in_receptacle(p, receptacle, cfg):
            continue
        if not cfg.height_range_m[0] <= p[2] <= cfg.height_range_m[1]:
            continue  # an occluded region's reference point can triangulate where no fragment can be
        outline = calib.rays_to_plane(ra.contour, float(p[2]))[:, :2]
        angle, size = narrow_axis(outline) if len(outline) >= 3 else (0.0, (0.0, 0.0))
        grasp = np.array([p[0], p[1], p[2] / 2])
        pd = p_diseased(0.5 * (ra.saturation + rb.saturation), cfg)  # both views' colour
        out.append(FragmentDetection(p, grasp, angle, outline, size, a, b, occ, ra.split or rb.split, pd))
    return _merge_cut_pieces(out)


def _pairs(
    calib: StereoCalibration, rl: list[Region], rr: list[Region], left: ColourImage, cfg: PerceptionConfig
) -> tuple[list[tuple[Region, Region]], list[tuple[Level, Array]]]:
    """The left and right regions seen as one fragment each, and the tops of lumps split by
    height (with the right region's centroid). Regions are matched as they are first. A lump
    matched whole that is one fragment lying on another (clutter) is split by its outline's
    heights when they part (``stacks``). What is left unmatched (a lump the two views parted
    differently) is matched again as whole lumps, by the rows they span, and split so too. A
    lump parted alike in both views keeps its parts and their triangulated heights (touching
    fragments side by side: the one under a fragment on another is then placed too high)."""
    pairs: list[tuple[Region, Region]] = []
    levels: list[tuple[Level, Array]] = []
    matched = [(rl[i], rr[j]) for i, j in _match(calib, rl, rr, cfg)]
    ul = _units([r for r in rl if r.whole is None or not any(a.whole is r.whole for a, _ in matched)])
    ur = _units([r for r in rr if r.whole is None or not any(b.whole is r.whole for _, b in matched)])
    ul = [u for u in ul if not any(u is a for a, _ in matched)]
    ur = [u for u in ur if not any(u is b for _, b in matched)]
    again = [(ul[i], ur[j]) for i, j in _match_spans(calib, ul, ur, cfg)]
    for a, b in matched + again:
        found = None  # a lump parted alike in both views keeps its parts, as before: only a lump matched whole is split
        if a.whole is None and b.whole is None and (a.lumpy or b.lumpy) and not (a.touches_tool or b.touches_tool):
            found = split_by_height(calib, a.mask, a.bbox, a.contour, b.contour, left, cfg)
        if found is None:
            pairs.append((a, b))
        else:
            levels += [(lv, b.centroid) for lv in found]
    return pairs, levels


def _match_spans(
    calib: StereoCalibration, left: list[Region], right: list[Region], cfg: PerceptionConfig
) -> list[tuple[int, int]]:
    """Pairs of lumps by the rows they span in the rectified pair (at least 70% shared), similar
    size and a height in range: the views of one fragment lying on another hide different parts
    of the one under it, so their centroids need not share a row."""
    lumps_l = [i for i, r in enumerate(left) if r.lumpy]
    lumps_r = [j for j, r in enumerate(right) if r.lumpy]
    if not lumps_l or not lumps_r:
        return []
    span = {}
    for side, regions, idx in (("left", left, lumps_l), ("right", right, lumps_r)):
        for k in idx:
            rows = calib.rectified(side, regions[k].contour)[:, 1]
            span[side, k] = (float(rows.min()), float(rows.max()))
    cost = np.full((len(lumps_l), len(lumps_r)), 1e6)
    for m, i in enumerate(lumps_l):
        for n, j in enumerate(lumps_r):
            (a0, a1), (b0, b1) = span["left", i], span["right", j]
            shared = (min(a1, b1) - max(a0, b0)) / max(max(a1, b1) - min(a0, b0), 1e-9)
            ratio = left[i].area / max(right[j].area, 1.0)
            if shared < 0.7 or not 0.5 < ratio < 2.0:
                continue
            z = calib.triangulate(left[i].centroid[None], right[j].centroid[None])[0, 2]
            if cfg.height_range_m[0] <= z <= cfg.height_range_m[1]:
                cost[m, n] = (1.0 - shared) + abs(np.log(ratio))
    rows, cols = linear_sum_assignment(cost)
    return [(lumps_l[r], lumps_r[c]) for r, c in zip(rows, cols) if cost[r, c] < 1e5]


def _units(regions: list[Region]) -> list[Region]:
    """One region per red blob: a lump that was parted, whole; every other region as it is."""
    out: list[Region] = []
    seen: set[int] = set()
    for r in regions:
        w = r.whole if r.whole is not None else r
        if id(w) not in seen:
            seen.add(id(w))
            out.append(w)
    return out


def _merge_cut_pieces(
    dets: list[FragmentDetection], reach_m: float = 0.012, dz_m: float = 0.0015
) -> list[FragmentDetection]:
    """A jaw lying across a fragment cuts its image in two: merge occluded pieces that are close
    together at the same height into one (occluded) fragment."""
    out = list(dets)
    merged = True
    while merged:
        merged = False
        for a in range(len(out)):
            for b in range(a + 1, len(out)):
                da, db = out[a], out[b]
                if not (da.occluded and db.occluded):
                    continue
                if (
                    np.linalg.norm(da.centroid[:2] - db.centroid[:2]) > reach_m
                    or abs(da.centroid[2] - db.centroid[2]) > dz_m
                ):
                    continue
                outline = np.vstack([da.outline, db.outline])
                hull = cv2.convexHull(outline.astype(np.float32)).reshape(-1, 2).astype(np.float64)
                wa, wb = polygon_area(da.outline), polygon_area(db.outline)
                c = (wa * da.centroid + wb * db.centroid) / max(wa + wb, 1e-12)
                angle, size = narrow_axis(hull)
                pd = (wa * da.p_diseased + wb * db.p_diseased) / max(wa + wb, 1e-12)
                out[a] = FragmentDetection(
                    c,
                    np.array([c[0], c[1], c[2] / 2]),
                    angle,
                    hull,
                    size,
                    da.pixel_left,
                    da.pixel_right,
                    True,
                    True,
                    pd,
                )
                del out[b]
                merged = True
                break
            if merged:
                break
    return out


def _in_receptacle(p: Array, rec: Receptacle, cfg: PerceptionConfig) -> bool:
    """Inside the receptacle's walls and below their top: already removed."""
    return bool(rec.contains(p, cfg.receptacle_margin_m) and p[2] < rec.wall_height - 0.001)
