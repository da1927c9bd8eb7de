"""Distances between capsules and what the safety monitor keeps them from: each other, the
receptacle's wall boxes, the worksurface plane z = 0. Closed forms of their own (not the
planner's), vectorised over many segment pairs; lengths in metres, world frame."""

from __future__ import annotations

import numpy as np

from autonomy.geometry import Array


def segment_distances(a0: Array, a1: Array, b0: Array, b1: Array) -> Array:
    """Shortest distance between segments a0-a1 and b0-b1, row by row ((N, 3) each -> (N,));
    either may be a point."""
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a = np.einsum("ij,ij->i", d1, d1)
    e = np.einsum("ij,ij->i", d2, d2)
    f = np.einsum("ij,ij->i", d2, r)
    c = np.einsum("ij,ij->i", d1, r)
    b = np.einsum("ij,ij->i", d1, d2)
    tiny = 1e-18
    a_pt, b_pt = a <= tiny, e <= tiny
    a_, e_ = np.maximum(a, tiny), np.maximum(e, tiny)
    denom = a * e - b * b
    # Both segments: the closest points of the lines, s clamped, then t for that s and clamped,
    # then s again for the clamped t (parallel lines: s = 0 to start).
    s = np.where(denom > tiny, np.clip((b * f - c * e) / np.maximum(denom, tiny), 0.0, 1.0), 0.0)
    t = (b * s + f) / e_
    s = np.where(t < 0.0, np.clip(-c / a_, 0.0, 1.0), np.where(t > 1.0, np.clip((b - c) / a_, 0.0, 1.0), s))
    t = np.clip(t, 0.0, 1.0)
    # A point against a segment, and a point against a point.
    s = np.where(b_pt, np.clip(-c / a_, 0.0, 1.0), s)
    t = np.where(b_pt, 0.0, t)
    t = np.where(a_pt, np.clip(f / e_, 0.0, 1.0), t)
    s = np.where(a_pt, 0.0, s)
    t = np.where(a_pt & b_pt, 0.0, t)
    p = a0 + s[:, None] * d1
    q = b0 + t[:, None] * d2
    return np.linalg.norm(p - q, axis=1)  # type: ignore[no-any-return]


def segment_box_distances(p0: Array, p1: Array, centres: Array, sizes: Array, spacing_m: float = 0.0005) -> Array:
    """A lower bound on the distance from each segment (N, 3) to each axis-aligned box (M,
    centre and full size, (M, 3) each) -> (N, M): points along the segment at most
    ``spacing_m`` apart, less half that spacing."""
    length = float(np.max(np.linalg.norm(p1 - p0, axis=1), initial=0.0))
    n = max(int(np.ceil(length / spacing_m)), 1) + 1
    u = np.linspace(0.0, 1.0, n)
    pts = p0[:, None, :] + u[None, :, None] * (p1 - p0)[:, None, :]  # (N, n, 3)
    outside = np.maximum(np.abs(pts[:, :, None, :] - centres) - sizes / 2, 0.0)  # (N, n, M, 3)
    d = np.linalg.norm(outside, axis=3).min(axis=1)
    return np.maximum(d - (0.5 * spacing_m if n > 1 else 0.0), 0.0)  # type: ignore[no-any-return]


def box_gap(lo_a: Array, hi_a: Array, lo_b: Array, hi_b: Array) -> float:
    """The distance between two axis-aligned boxes given by their corners (0 when they overlap)."""
    gap = np.maximum(np.maximum(lo_a - hi_b, lo_b - hi_a), 0.0)
    return float(np.linalg.norm(gap))
