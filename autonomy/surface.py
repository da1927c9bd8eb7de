"""A worksurface that is not flat: a height field z = h(x, y) over the world x-y plane.

The sim holds the true one (``sim.scene.surface=cavity``); the brain builds its own from stereo
(``autonomy.perception.surface_map``). Both answer the same questions: how high the surface is
under a point, its normal there, and how far a point or a segment is above it. ``None`` stands
for the flat surface z = 0 everywhere, whose callers keep their closed forms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.geometry import Array


@dataclass(frozen=True, eq=False)
class HeightField:
    """Heights ``z`` (ny, nx) [m] at the nodes x0 + i step, y0 + j step [m] of a world x-y grid,
    bilinear between them; outside the grid, the nearest edge's height."""

    x0: float
    y0: float
    step: float
    z: Array

    def __post_init__(self) -> None:
        if self.z.ndim != 2 or min(self.z.shape) < 2 or not self.step > 0:
            raise ValueError(f"a height field needs a grid of at least 2 x 2 nodes and a step > 0, got {self.z.shape}")

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """(x0, x1, y0, y1) of the grid [m]."""
        ny, nx = self.z.shape
        return self.x0, self.x0 + (nx - 1) * self.step, self.y0, self.y0 + (ny - 1) * self.step

    def _cell(self, xy: Array) -> tuple[Array, Array, Array, Array]:
        ny, nx = self.z.shape
        u = np.clip((xy[..., 0] - self.x0) / self.step, 0.0, nx - 1.000001)
        v = np.clip((xy[..., 1] - self.y0) / self.step, 0.0, ny - 1.000001)
        i, j = np.floor(u).astype(int), np.floor(v).astype(int)
        return i, j, u - i, v - j

    def height(self, xy: Array) -> Array:
        """h at world points (..., >= 2) [m]."""
        i, j, fu, fv = self._cell(np.asarray(xy, dtype=float))
        z = self.z
        top = z[j, i] * (1 - fu) + z[j, i + 1] * fu
        bottom = z[j + 1, i] * (1 - fu) + z[j + 1, i + 1] * fu
        return top * (1 - fv) + bottom * fv  # type: ignore[no-any-return]

    def gradient(self, xy: Array) -> Array:
        """(dh/dx, dh/dy) at world points (..., 2): the bilinear patch's slope there."""
        i, j, fu, fv = self._cell(np.asarray(xy, dtype=float))
        z = self.z
        gx = ((z[j, i + 1] - z[j, i]) * (1 - fv) + (z[j + 1, i + 1] - z[j + 1, i]) * fv) / self.step
        gy = ((z[j + 1, i] - z[j, i]) * (1 - fu) + (z[j + 1, i + 1] - z[j, i + 1]) * fu) / self.step
        return np.stack([gx, gy], axis=-1)

    def normal(self, xy: Array) -> Array:
        """Unit upward normals (..., 3) of the surface under world points."""
        g = self.gradient(xy)
        n = np.concatenate([-g, np.ones(g.shape[:-1] + (1,))], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)  # type: ignore[no-any-return]

    def clearance(self, p: Array, steps: int = 3) -> tuple[Array, Array]:
        """How far points (..., 3) are above the surface [m], signed, and the surface's normal
        at the nearest point (..., 3). The nearest point is found from the one below by
        ``steps`` projections through the tangent plane (each moves to the foot of p on the
        plane at the last point), exact on a plane and converging on a smooth field, where the
        tangent plane below alone would overstate the clearance in a hollow."""
        p = np.asarray(p, dtype=float)
        q = p[..., :2]
        for _ in range(steps):
            n = self.normal(q)
            d = (p[..., 2] - self.height(q)) * n[..., 2] + np.einsum("...i,...i->...", p[..., :2] - q, n[..., :2])
            q = p[..., :2] - d[..., None] * n[..., :2]
        n = self.normal(q)
        s = np.concatenate([q, self.height(q)[..., None]], axis=-1)
        gap = p - s
        dist = np.linalg.norm(gap, axis=-1)
        return np.where(np.einsum("...i,...i->...", gap, n) >= 0, dist, -dist), n

    def segment_clearance(self, a: Array, b: Array, samples: int = 9) -> tuple[Array, Array, Array]:
        """The least clearance of K segments a-b (K, 3) above the surface, sampled at ``samples``
        points along each: (distance (K,), fraction s along the segment (K,), normal (K, 3))."""
        t = np.linspace(0.0, 1.0, samples)
        pts = a[:, None, :] + t[None, :, None] * (b - a)[:, None, :]
        d, n = self.clearance(pts)
        k = np.argmin(d, axis=1)
        rows = np.arange(len(a))
        return d[rows, k], t[k], n[rows, k]

    def triangles(self, stride: int = 1) -> tuple[Array, Array]:
        """The field as a triangle mesh: vertices (V, 3) [m] and faces (F, 3), every ``stride``
        nodes (for an independent distance check, and the console's 3D scene)."""
        z = self.z[::stride, ::stride]
        ny, nx = z.shape
        xs = self.x0 + np.arange(nx) * self.step * stride
        ys = self.y0 + np.arange(ny) * self.step * stride
        X, Y = np.meshgrid(xs, ys)
        verts = np.column_stack([X.ravel(), Y.ravel(), z.ravel()])
        idx = np.arange(ny * nx).reshape(ny, nx)
        a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        faces = np.concatenate([np.column_stack([a, b, d]), np.column_stack([a, d, c])])
        return verts, faces


def coarse(field: HeightField, stride: int) -> HeightField:
    """Every ``stride``-th node of the field (to draw or send it, not to plan on)."""
    return HeightField(field.x0, field.y0, field.step * stride, field.z[::stride, ::stride].copy())


def surface_height(surface: HeightField | None, x: float, y: float) -> float:
    """h(x, y) [m]: 0 on the flat worksurface."""
    return 0.0 if surface is None else float(surface.height(np.array([x, y])))
