"""Timing-free clearance between two arms' paths: may they move at once, each at its own pace?

The centralized planner keeps the arms apart waypoint by waypoint, which holds only when both
reach waypoint k together. Two paths whose swept volumes stay apart by the margin are safe
however each is timed: then an arm that finished its step may look, plan and move again while
the other still moves. This module measures that swept clearance, in the world frame [m].
"""

from __future__ import annotations

import numpy as np

from autonomy.geometry import Array
from autonomy.planning.arm_model import CAPSULE_RADII, ArmGeometry
from autonomy.planning.collision import segment_segment

SAMPLE_SPACING_M = 0.001  # no capsule end moves more than this between dense samples [m]
MAX_SAMPLES = 120  # per path; longer paths are sampled more coarsely (and padded for it)


def swept_capsules(geometry: ArmGeometry, path: Array) -> tuple[Array, Array, float]:
    """Capsule ends (S, 4, 3) at dense samples of a joint path (linear in joint space between
    waypoints), and the pad [m]: half the largest move of a capsule end between two samples,
    so that every point the arm sweeps lies within the pad of a sampled capsule."""
    P = np.atleast_2d(np.asarray(path, dtype=float))
    a, b = geometry.capsules(geometry.world_frames(P))
    if len(P) > 1:
        moves = np.maximum(np.linalg.norm(np.diff(a, axis=0), axis=2), np.linalg.norm(np.diff(b, axis=0), axis=2))
        per = np.maximum(1, np.ceil(moves.max(axis=1) / SAMPLE_SPACING_M)).astype(int)
        total = int(per.sum())
        if total + 1 > MAX_SAMPLES:
            per = np.maximum(1, np.floor(per * (MAX_SAMPLES - 1) / total)).astype(int)
        fr = [k + np.arange(n) / n for k, n in enumerate(per)]
        s = np.concatenate(fr + [np.array([len(P) - 1.0])])
        k = np.minimum(np.floor(s).astype(int), len(P) - 2)
        f = (s - k)[:, None]
        dense = P[k] + f * (P[k + 1] - P[k])
        a, b = geometry.capsules(geometry.world_frames(dense))
    if len(a) > 1:
        step = np.maximum(np.linalg.norm(np.diff(a, axis=0), axis=2), np.linalg.norm(np.diff(b, axis=0), axis=2))
        pad = 0.5 * float(step.max())
    else:
        pad = 0.0
    return a, b, pad


def swept_clearance(geom_a: ArmGeometry, path_a: Array, geom_b: ArmGeometry, path_b: Array) -> float:
    """The smallest surface distance [m] between anything arm a sweeps along ``path_a`` and
    anything arm b sweeps along ``path_b``, whenever each gets there (negative: they may touch)."""
    a1, b1, pad1 = swept_capsules(geom_a, path_a)
    a2, b2, pad2 = swept_capsules(geom_b, path_b)
    S1, S2, C = len(a1), len(a2), len(CAPSULE_RADII)
    # Every capsule of every sample of a against every capsule of every sample of b.
    A1 = np.broadcast_to(a1[:, None, :, None], (S1, S2, C, C, 3)).reshape(-1, 3)
    B1 = np.broadcast_to(b1[:, None, :, None], (S1, S2, C, C, 3)).reshape(-1, 3)
    A2 = np.broadcast_to(a2[None, :, None, :], (S1, S2, C, C, 3)).reshape(-1, 3)
    B2 = np.broadcast_to(b2[None, :, None, :], (S1, S2, C, C, 3)).reshape(-1, 3)
    dist = segment_segment(A1, B1, A2, B2)[0]
    radii = (CAPSULE_RADII[:, None] + CAPSULE_RADII[None, :]).ravel()
    surface = dist.reshape(S1 * S2, C * C) - radii[None, :]
    return float(surface.min()) - pad1 - pad2
