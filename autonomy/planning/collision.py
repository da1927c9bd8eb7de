"""Signed distances for planning, over arrays: capsule-capsule, capsule-box, capsule-plane.

Every function takes K pairs at once and returns the signed distance [m] (negative when they
overlap), the closest point on the capsule's axis as a fraction s along it, and the unit
normal n pointing from the other body towards the capsule: moving the capsule's closest point
by dp changes the distance by n . dp (to first order). Capsule-capsule is Ericson's closed
form; capsule-box minimises the box's signed distance field along the axis, which is convex,
by golden-section search.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.geometry import Array
from autonomy.scene import Receptacle
from autonomy.surface import HeightField

_GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0


@dataclass(frozen=True)
class Box:
    """An oriented box obstacle: centre [m], rotation R_world_box, half extents [m]."""

    name: str
    centre: Array
    R: Array
    half: Array


@dataclass(frozen=True)
class Relief(Box):
    """The worksurface as a height field (a cavity's, as measured), in place of the plane z = 0:
    an obstacle named ``worksurface``; its box is the field's bounds, for what reads only boxes."""

    field: HeightField

    @staticmethod
    def of(field: HeightField) -> Relief:
        x0, x1, y0, y1 = field.extent
        lo = np.array([x0, y0, float(field.z.min())])
        hi = np.array([x1, y1, float(field.z.max())])
        return Relief("worksurface", (lo + hi) / 2, np.eye(3), (hi - lo) / 2, field)


def receptacle_walls(receptacle: Receptacle) -> list[Box]:
    """The receptacle's four walls as box obstacles named wall0..wall3."""
    return [Box(f"wall{i}", c, np.eye(3), s / 2) for i, (c, s) in enumerate(receptacle.walls())]


def segment_segment(a1: Array, b1: Array, a2: Array, b2: Array) -> tuple[Array, Array, Array, Array]:
    """Closest points of K segment pairs (K, 3): (distance, s, t, n), n from segment 2 to 1."""
    d1, d2, r = b1 - a1, b2 - a2, a1 - a2
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    denom = a * e - b * b
    safe_a = np.maximum(a, 1e-18)
    safe_e = np.maximum(e, 1e-18)
    s = np.where(denom > 1e-18, np.clip((b * f - c * e) / np.maximum(denom, 1e-18), 0.0, 1.0), 0.0)
    t = (b * s + f) / safe_e
    lo, hi = t < 0.0, t > 1.0
    s = np.where(lo, np.clip(-c / safe_a, 0.0, 1.0), np.where(hi, np.clip((b - c) / safe_a, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    v = (a1 + d1 * s[:, None]) - (a2 + d2 * t[:, None])
    dist = np.linalg.norm(v, axis=1)
    n = v / np.maximum(dist, 1e-12)[:, None]
    # Crossing axes: any normal across both axes will do.
    cross = np.cross(d1, d2)
    fallback = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-12)
    n = np.where((dist < 1e-9)[:, None], fallback, n)
    return dist, s, t, n


def box_sdf(p: Array, centre: Array, R: Array, half: Array) -> tuple[Array, Array]:
    """Signed distance of points p (K, 3) to boxes (K rows of centre, R, half) and its gradient (K, 3)."""
    local = np.einsum("kji,kj->ki", R, p - centre)  # R^T (p - c)
    q = np.abs(local) - half
    outside = np.maximum(q, 0.0)
    out_norm = np.linalg.norm(outside, axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    sdf = out_norm + inside
    sign = np.where(local >= 0.0, 1.0, -1.0)
    g_out = sign * outside / np.maximum(out_norm, 1e-12)[:, None]
    axis = np.argmax(q, axis=1)
    g_in = np.zeros_like(local)
    g_in[np.arange(len(p)), axis] = sign[np.arange(len(p)), axis]
    g_local = np.where((out_norm > 0.0)[:, None], g_out, g_in)
    return sdf, np.einsum("kij,kj->ki", R, g_local)


def segment_box(
    a: Array, b: Array, centre: Array, R: Array, half: Array, iterations: int = 14
) -> tuple[Array, Array, Array]:
    """Signed distance from K segments a-b to K boxes: (distance, s, n), n the box's outward normal.

    The box's signed distance field is convex, so along a segment it has one minimum; golden
    section narrows it to 0.618^iterations of the segment, and the ends are tried too (the
    minimum is often there). The search runs in each box's own frame.
    """
    al = np.einsum("kji,kj->ki", R, a - centre)
    dl = np.einsum("kji,kj->ki", R, b - a)

    def f(s: Array) -> Array:
        q = np.abs(al + dl * s[:, None]) - half
        return np.sqrt(np.square(np.maximum(q, 0.0)).sum(axis=1)) + np.minimum(q.max(axis=1), 0.0)

    lo, hi = np.zeros(len(a)), np.ones(len(a))
    x1, x2 = hi - _GOLDEN, lo + _GOLDEN
    f1, f2 = f(x1), f(x2)
    for _ in range(iterations):
        left = f1 < f2  # the minimum lies in [lo, x2]
        hi = np.where(left, x2, hi)
        lo = np.where(left, lo, x1)
        n1 = np.where(left, hi - _GOLDEN * (hi - lo), x2)
        n2 = np.where(left, x1, lo + _GOLDEN * (hi - lo))
        fn = f(np.where(left, n1, n2))
        f1, f2 = np.where(left, fn, f2), np.where(left, f1, fn)
        x1, x2 = n1, n2
    mid = 0.5 * (lo + hi)
    cand = np.stack([np.zeros(len(a)), mid, np.ones(len(a))], axis=1)
    vals = np.stack([f(cand[:, k]) for k in range(3)], axis=1)
    s = cand[np.arange(len(a)), np.argmin(vals, axis=1)]
    dist, grad = box_sdf(a + (b - a) * s[:, None], centre, R, half)
    return dist, s, grad


def segment_plane_z(a: Array, b: Array, z0: float = 0.0) -> tuple[Array, Array, Array]:
    """Distance of K segments above the plane z = z0: (distance, s, n) with n = +z."""
    za, zb = a[:, 2] - z0, b[:, 2] - z0
    s = np.where(za <= zb, 0.0, 1.0)
    n = np.tile([0.0, 0.0, 1.0], (len(a), 1))
    return np.minimum(za, zb), s, n
