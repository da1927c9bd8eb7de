"""The worksurface's relief as the cameras measure it: dense stereo, once, at the first look.

The paper built a static point cloud of the workspace from the disparity image at the start;
here that cloud gives the surface's height under every point, so that grasp heights and the
planner's collision surface come from what the cameras see (a body cavity is not flat), never
from the sim. Points of the fragments (red) and within 3 mm of them (their edges blend into the
surface in the images), near the arms' capsules (where the estimators put them) and over the
receptacle are left out; each grid cell takes the median height of its points, cells that stand
out from their neighbours are dropped, and the cells without points (under a fragment or an
arm, or out of view) are filled from those around them (cubic inside, nearest beyond). A
surface everywhere within ``flat_tol_m`` of z = 0 is reported flat (None): the brain then keeps
its plane.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.interpolate import griddata
from scipy.spatial import cKDTree

from autonomy.geometry import Array
from autonomy.perception.stereo import DenseStereo, PointCloud
from autonomy.scene import Receptacle
from autonomy.surface import HeightField


@dataclass(frozen=True)
class ReliefSettings:
    """The area surveyed [m] and the match's image reduction; the survey's grid [m], the clearance kept from the arms' capsules [m], the points a cell
    needs, how far a cell may stand out from its neighbours' median [m], and how far from z = 0
    a surface may be and still be called flat [m]."""

    area_m: tuple[float, float, float, float] = (-0.15, 0.15, -0.12, 0.12)  # the worksurface as designed
    fragment_area_m: tuple[float, float, float, float] = (-0.06, 0.06, 0.005, 0.06)  # the fragment area (design)
    scale: int = 2  # the dense match's reduction of the images
    cell_m: float = 0.004
    arm_clearance_m: float = 0.02
    min_points: int = 4
    outlier_m: float = 0.0025
    flat_tol_m: float = 0.0015
    min_seen: float = 0.3  # the share of the fragment area's cells that must be seen to measure it


RELIEF = ReliefSettings()
FRAGMENT_CLEARANCE_M = 0.003  # surface points this near (x-y) a fragment's are left out


def _to_segment(P: Array, a: Array, b: Array) -> Array:
    """Distances [m] of points P (N, 3) to the segment a-b."""
    ab = b - a
    t = np.clip((P - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return np.linalg.norm(P - (a + t[:, None] * ab), axis=1)  # type: ignore[no-any-return]


def surface_points(
    cloud: PointCloud,
    capsules: list[tuple[Array, Array, float]],
    clearance_m: float,
    receptacle: Receptacle | None = None,
) -> Array:
    """The cloud's points (N, 3) of the surface itself: not red (a fragment), farther than
    ``clearance_m`` from every capsule (a, b, radius) of the arms, and not over the receptacle
    (its floor and walls, by design, grown by ``clearance_m``)."""
    c = cloud.colours.astype(np.int16)
    red = (c[:, 2] - np.maximum(c[:, 0], c[:, 1])) > 20
    P = cloud.points
    keep = ~red
    if red.any():  # a fragment's edge blends into the surface in the images: keep off it
        near, _ = cKDTree(P[red, :2]).query(P[keep, :2], distance_upper_bound=FRAGMENT_CLEARANCE_M)
        keep[np.flatnonzero(keep)[np.isfinite(near)]] = False
    if receptacle is not None:
        keep &= ~receptacle.contains(P, receptacle.wall_thickness + clearance_m)
    for a, b, r in capsules:
        keep &= _to_segment(P, a, b) > r + clearance_m
    return P[keep]  # type: ignore[no-any-return]


def _cells(points: Array, area: tuple[float, float, float, float], s: ReliefSettings) -> Array:
    """The median height of the points per ``cell_m`` cell over the x-y ``area`` (x0, x1, y0, y1),
    cells that stand out from their neighbours' median dropped (NaN: unseen)."""
    x0, x1, y0, y1 = area
    nx, ny = int(np.ceil((x1 - x0) / s.cell_m)) + 1, int(np.ceil((y1 - y0) / s.cell_m)) + 1
    i = np.round((points[:, 0] - x0) / s.cell_m).astype(int)
    j = np.round((points[:, 1] - y0) / s.cell_m).astype(int)
    ok = (i >= 0) & (i < nx) & (j >= 0) & (j < ny)
    cell = j[ok] * nx + i[ok]
    z = points[ok, 2]
    order = np.lexsort((z, cell))  # by cell, then by height within a cell
    cell, z = cell[order], z[order]
    starts = np.flatnonzero(np.r_[True, cell[1:] != cell[:-1]])
    counts = np.diff(np.r_[starts, len(cell)])
    full = counts >= s.min_points
    st, n = starts[full], counts[full]
    grid = np.full(ny * nx, np.nan)
    grid[cell[st]] = 0.5 * (z[st + (n - 1) // 2] + z[st + n // 2])  # each cell's median
    grid = grid.reshape(ny, nx)  # type: ignore[assignment]
    if np.isfinite(grid).sum() < 16:
        raise ValueError("too few worksurface points seen to measure its relief")
    windows = sliding_window_view(np.pad(grid, 2, mode="edge"), (5, 5))
    with warnings.catch_warnings():  # a window of cells all unseen has no median: it stays unseen
        warnings.simplefilter("ignore", RuntimeWarning)
        local = np.nanmedian(windows, axis=(-2, -1))
    grid[np.abs(grid - local) > s.outlier_m] = np.nan
    fx0, fx1, fy0, fy1 = s.fragment_area_m
    gx, gy = x0 + np.arange(nx) * s.cell_m, y0 + np.arange(ny) * s.cell_m
    under = grid[np.ix_((gy >= fy0) & (gy <= fy1), (gx >= fx0) & (gx <= fx1))]
    if np.isfinite(under).mean() < s.min_seen:
        raise ValueError(f"only {np.isfinite(under).mean():.0%} of the fragment area seen (needs {s.min_seen:.0%})")
    return grid


def _flat(grid: Array, s: ReliefSettings) -> bool:
    seen = np.isfinite(grid)
    return float(np.percentile(np.abs(grid[seen]), 99)) < s.flat_tol_m


def grid_relief(
    points: Array, area: tuple[float, float, float, float], s: ReliefSettings = ReliefSettings()
) -> HeightField | None:
    """The median height of the points per ``cell_m`` cell over the x-y ``area`` (x0, x1, y0,
    y1), outliers dropped and holes filled; None when the surface is flat within ``flat_tol_m``."""
    grid = _cells(points, area, s)
    if _flat(grid, s):
        return None
    seen = np.isfinite(grid)
    jj, ii = np.nonzero(seen)
    hj, hi = np.nonzero(~seen)
    if len(hj):
        filled = griddata((ii, jj), grid[seen], (hi, hj), method="cubic")
        near = griddata((ii, jj), grid[seen], (hi, hj), method="nearest")
        grid[hj, hi] = np.where(np.isfinite(filled), filled, near)
    grid = cv2.GaussianBlur(grid.astype(np.float64), (5, 5), 0.8)
    return HeightField(area[0], area[2], s.cell_m, grid)


def survey(
    dense: DenseStereo,
    left: Array,
    right: Array,
    capsules: list[tuple[Array, Array, float]],
    area: tuple[float, float, float, float],
    s: ReliefSettings = ReliefSettings(),
    receptacle: Receptacle | None = None,
) -> HeightField | None:
    """The relief of ``area`` from one stereo pair, the arms' capsules and the receptacle left
    out, the dense match's bias (``dense_offset_m``, measured at calibration) taken off."""
    level = np.array([0.0, 0.0, dense.calib.dense_offset_m or 0.0])
    # The left-referenced match alone tells a flat surface (most scenes), at half the cost.
    first = surface_points(dense.point_cloud(left, right, step=2), capsules, s.arm_clearance_m, receptacle)
    if _flat(_cells(first - level, area, s), s):
        return None
    cloud = dense.point_cloud(left, right, step=2, both=True)
    points = surface_points(cloud, capsules, s.arm_clearance_m, receptacle)
    return grid_relief(points - level, area, s)


def dense_bias(dense: DenseStereo, left: Array, right: Array, area: tuple[float, float, float, float]) -> float:
    """The median height [m] dense stereo gives the bare, flat worksurface inside the x-y
    ``area``: z = 0 by the world frame's definition, so this is the match's own bias (the
    half-resolution match's subpixel bias on this rig's texture, about +0.7 mm)."""
    P = surface_points(dense.point_cloud(left, right, step=2), [], 0.0)
    x0, x1, y0, y1 = area
    inside = (P[:, 0] > x0) & (P[:, 0] < x1) & (P[:, 1] > y0) & (P[:, 1] < y1)
    if inside.sum() < 100:
        raise ValueError("too few worksurface points seen to level dense stereo")
    return float(np.median(P[inside, 2]))
