"""Approved corridors: a replan that stays near a plan a person approved needs no new approval.

Under ``confirm-plans`` supervision a surgeon approves each new plan. MPC replans every step;
asking again for each would bury the surgeon in questions about the same motion. A replan
whose jaw tips stay within ``radius_m`` of an approved plan's tip path (and which ends within
it) is taken as approved; one that leaves the corridor is asked about again.
"""

from __future__ import annotations

import numpy as np

from autonomy.geometry import Array

CORRIDOR_M = 0.005  # how far a replan's jaw tips may stray from an approved plan's [m]


def distance_to_polyline(points: Array, polyline: Array) -> Array:
    """Distance [m] of each point (N, 3) to the nearest point of the polyline (M, 3)."""
    pts = np.atleast_2d(points)[:, None, :]
    line = np.atleast_2d(polyline)
    if len(line) == 1:
        return np.asarray(np.linalg.norm(pts[:, 0] - line[0], axis=1))
    a, b = line[:-1][None], line[1:][None]
    ab = b - a
    s = np.clip(np.sum((pts - a) * ab, axis=2) / np.maximum(np.sum(ab * ab, axis=2), 1e-18), 0.0, 1.0)
    nearest = a + s[..., None] * ab
    return np.asarray(np.min(np.linalg.norm(pts - nearest, axis=2), axis=1))


class Corridors:
    """Per arm, the tip paths a person approved; a new tip path inside one of them passes."""

    def __init__(self, radius_m: float = CORRIDOR_M, keep: int = 4) -> None:
        if radius_m <= 0:
            raise ValueError(f"a corridor radius is positive, not {radius_m} m")
        self.radius_m, self.keep = radius_m, keep
        self._approved: dict[str, list[Array]] = {}

    def approve(self, arm: str, tips: Array) -> None:
        """Remember an approved tip path (the newest ``keep`` per arm)."""
        kept = self._approved.setdefault(arm, [])
        kept.append(np.atleast_2d(np.asarray(tips, dtype=float)))
        del kept[: -self.keep]

    def covers(self, arm: str, tips: Array) -> bool:
        """True when every tip of the path lies within the radius of one approved path."""
        return any(
            float(distance_to_polyline(tips, approved).max()) <= self.radius_m
            for approved in self._approved.get(arm, [])
        )

    def clear(self, arm: str | None = None) -> None:
        """Forget the approvals (of one arm): a rejection, or the arm handed to a person."""
        if arm is None:
            self._approved.clear()
        else:
            self._approved.pop(arm, None)
