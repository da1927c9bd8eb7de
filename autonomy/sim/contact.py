"""Contact between the arms and the world: worksurface, each other, the receptacle walls.

Capsule-capsule and capsule-plane distances are closed-form; capsule-box distances use fcl.
A contact is a penetration (depth > 0); clearances (distance when apart) are reported too.
"""

from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np

from autonomy.geometry import Array
from autonomy.kinematics import Capsule
from autonomy.surface import HeightField


def _clamp01(x: float) -> float:
    return 0.0 if x < 0.0 else 1.0 if x > 1.0 else x


def segment_distance(p1: Array, q1: Array, p2: Array, q2: Array) -> float:
    """Closest distance [m] between segments p1-q1 and p2-q2 (Ericson, Real-Time Collision Detection 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    if a <= 1e-18 and e <= 1e-18:
        return float(np.sqrt(r @ r))
    if a <= 1e-18:
        s, t = 0.0, _clamp01(f / e)
    else:
        c = float(d1 @ r)
        if e <= 1e-18:
            t, s = 0.0, _clamp01(-c / a)
        else:
            b = float(d1 @ d2)
            denom = a * e - b * b
            s = _clamp01((b * f - c * e) / denom) if denom > 1e-18 else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                t, s = 0.0, _clamp01(-c / a)
            elif t > 1.0:
                t, s = 1.0, _clamp01((b - c) / a)
    v = (p1 + d1 * s) - (p2 + d2 * t)
    return float(np.sqrt(v @ v))


def _bounds(xs: list[Capsule], ys: list[Capsule]) -> Array:
    """Lower bounds on the distances [m] of every capsule of ``xs`` to every one of ``ys`` (N, M):
    the midpoints' distance less half of each segment's length and both radii."""

    def parts(cs: list[Capsule]) -> tuple[Array, Array]:
        a, b = np.array([c.a for c in cs]), np.array([c.b for c in cs])
        reach = 0.5 * np.linalg.norm(b - a, axis=1) + np.array([c.radius for c in cs])
        return 0.5 * (a + b), reach

    mx, rx = parts(xs)
    my, ry = parts(ys)
    gap = np.linalg.norm(mx[:, None, :] - my[None, :, :], axis=2)
    return np.asarray(gap - rx[:, None] - ry[None, :])


def _fcl_capsule(c: Capsule) -> fcl.CollisionObject:
    axis = c.b - c.a
    length = float(np.linalg.norm(axis))
    z = axis / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    # Rotation taking +z to the capsule axis.
    v = np.cross([0.0, 0.0, 1.0], z)
    s, cth = np.linalg.norm(v), z[2]
    if s < 1e-12:
        R = np.eye(3) if cth > 0 else np.diag([1.0, -1.0, -1.0])
    else:
        K = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + K + K @ K * ((1 - cth) / s**2)
    return fcl.CollisionObject(fcl.Capsule(c.radius, length), fcl.Transform(R, 0.5 * (c.a + c.b)))


@dataclass(frozen=True)
class Proximity:
    """Signed distance between two bodies [m]: negative means penetration by -distance."""

    a: str
    b: str
    kind: str  # "surface", "arm" or "receptacle"
    distance: float


class ContactChecker:
    """Distances between the arms' capsules and the static world (the surface, wall boxes). The
    surface is the plane z = 0, or a cavity's height field (``surface``), whose distance is taken
    along its normal at 17 points along each capsule's axis."""

    def __init__(self, walls: list[tuple[Array, Array]], surface: HeightField | None = None) -> None:
        self._surface = surface
        self._walls = [fcl.CollisionObject(fcl.Box(*size), fcl.Transform(np.eye(3), centre)) for centre, size in walls]
        self._wall_top = max((c[2] + s[2] / 2 for c, s in walls), default=-np.inf)
        self._wall_lo = np.min([c - s / 2 for c, s in walls], axis=0) if walls else None
        self._wall_hi = np.max([c + s / 2 for c, s in walls], axis=0) if walls else None

    def proximities(self, arms: dict[str, list[Capsule]], floor: dict[str, float] | None = None) -> list[Proximity]:
        """Every body pair's signed distance [m]. With ``floor`` (the least distance met so far, per
        kind), a pair whose cheap lower bound is above both it and zero is left out: it can be
        neither a contact nor a new least distance, so the answer's use is the same."""
        out: list[Proximity] = []
        names = sorted(arms)
        low = {k: max(v, 0.0) for k, v in (floor or {}).items()}
        for arm in names:
            if self._surface is not None and arms[arm]:
                ends_a = np.array([c.a for c in arms[arm]])
                ends_b = np.array([c.b for c in arms[arm]])
                over = self._surface.segment_clearance(ends_a, ends_b, 17)[0]
            for k, c in enumerate(arms[arm]):
                above = min(c.a[2], c.b[2]) if self._surface is None else float(over[k])
                out.append(Proximity(c.name, "worksurface", "surface", above - c.radius))
                out.extend(self._walls_vs(c, low.get("receptacle", np.inf)))
        skip = low.get("arm", np.inf)
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                bound = _bounds(arms[a], arms[b])
                for k, ca in enumerate(arms[a]):
                    for m, cb in enumerate(arms[b]):
                        if bound[k, m] > skip:
                            continue
                        d = segment_distance(ca.a, ca.b, cb.a, cb.b) - ca.radius - cb.radius
                        out.append(Proximity(ca.name, cb.name, "arm", d))
        return out

    def _walls_vs(self, c: Capsule, skip: float = np.inf) -> list[Proximity]:
        if self._wall_lo is None or self._wall_hi is None:
            return []
        lo = np.minimum(c.a, c.b) - c.radius
        hi = np.maximum(c.a, c.b) + c.radius
        margin = 0.01
        if (lo > self._wall_hi + margin).any() or (hi < self._wall_lo - margin).any():
            return []
        gap = np.maximum(np.maximum(lo - self._wall_hi, self._wall_lo - hi), 0.0)
        if float(np.sqrt(gap @ gap)) > skip:  # farther from every wall than the least distance so far
            return []
        obj = _fcl_capsule(c)
        best = np.inf
        for wall in self._walls:
            res = fcl.DistanceResult()
            d = fcl.distance(obj, wall, fcl.DistanceRequest(), res)
            if d <= 0.0:
                req = fcl.CollisionRequest(num_max_contacts=4, enable_contact=True)
                cres = fcl.CollisionResult()
                fcl.collide(obj, wall, req, cres)
                depth = max((ct.penetration_depth for ct in cres.contacts), default=0.0)
                d = -abs(depth)
            best = min(best, d)
        return [Proximity(c.name, "receptacle", "receptacle", float(best))]
