"""Grasp geometry: what the closing jaws capture, decided at the true jaw pose.

The jaws sweep a sector in the gripper's x-y plane (between the open fingers, out to the jaw
length), one finger-width thick along z (the jaw axis). A fragment's grip quality is the
share of the material in that slab of the fragment that lies inside the sector:

    quality = V(fragment inside sector and slab) / V(fragment inside the slab, if the slab
              were centred on the fragment)

so a centred grasp scores about 1, a grasp that catches only an edge or only the top of the
fragment scores little, and a miss scores 0. The world turns quality into outcomes.
"""

from __future__ import annotations

import numpy as np

from autonomy.geometry import Array, invert, transform_points
from autonomy.kinematics import JAW_LENGTH, JAW_RADIUS, JAW_WIDTH
from autonomy.scene import points_in_polygon


def fragment_samples(outline: Array, height: float, spacing: float) -> Array:
    """Points filling the fragment's prism on a regular grid, in its own frame (M, 3) [m]."""
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    xs = np.arange(lo[0] + spacing / 2, hi[0], spacing)
    ys = np.arange(lo[1] + spacing / 2, hi[1], spacing)
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel()])
    pts = pts[points_in_polygon(pts, outline)]
    if len(pts) == 0:
        pts = outline.mean(axis=0, keepdims=True)
    zs = np.arange(spacing / 2, height, spacing)
    if len(zs) == 0:
        zs = np.array([height / 2])
    out = np.concatenate([np.column_stack([pts, np.full(len(pts), z)]) for z in zs])
    return out


def grip_quality(samples_world: Array, T_world_gripper: Array, open_angle: float) -> tuple[float, float]:
    """Grip quality in [0, ~1] of one fragment, and the half-angle [rad] its material spans.

    samples_world: the fragment's volume samples in the world (M, 3).
    """
    P = transform_points(invert(T_world_gripper), samples_world)
    half_width = JAW_WIDTH / 2 + JAW_RADIUS * 0.5
    in_slab = np.abs(P[:, 2]) <= half_width
    r = np.hypot(P[:, 0], P[:, 1])
    ang = np.abs(np.arctan2(P[:, 1], P[:, 0]))
    in_sector = (P[:, 0] > 0) & (r <= JAW_LENGTH + JAW_RADIUS) & (ang <= open_angle / 2)
    inside = in_slab & in_sector
    n_inside = int(inside.sum())
    if n_inside == 0:
        return 0.0, 0.0
    # Reference: how much material a slab of this thickness holds through the fragment's middle.
    z = P[:, 2]
    centre = 0.5 * (z.max() + z.min())
    ref = int((np.abs(z - centre) <= half_width).sum())
    quality = n_inside / max(ref, 1)
    return float(min(quality, 1.5)), float(ang[inside].max())
