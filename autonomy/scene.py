"""The worksurface, the receptacle, foam fragments and the arm mounts as designed.

The generators of true scenes and as-built mounts live in the sim (``autonomy.sim.scene_gen``):
the brain knows only the design.

World frame: on the worksurface, +z up, x to the surgeon's right, y away from the front. The
receptacle sits at the front (negative y); fragments lie in the area behind it. Fragments are
extruded polygons: an irregular outline (local x-y, metres) of a given height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.config import RigConfig, SceneConfig
from autonomy.geometry import Array, exp_so3, invert, make, rot_z
from autonomy.kinematics import ArmSide
from autonomy.surface import HeightField


@dataclass(frozen=True)
class Fragment:
    """A foam fragment: outline (N, 2) in its own frame [m], height [m], pose on the surface.

    ``tissue``: ``diseased`` (to remove) or ``healthy`` (to leave); ``saturation``: how saturated
    its top's red is as made (HSV, 0-255; None: the diseased tissue's own), for the renderer.
    ``z``: the height of its base [m], the surface's under its centroid (0 on a flat one), or
    the top of the fragment ``on`` (its id) it lies on, in clutter."""

    id: int
    outline: Array
    height: float
    x: float
    y: float
    yaw: float
    tissue: str = "diseased"
    saturation: float | None = None
    z: float = 0.0
    on: int | None = None

    @property
    def T_world_fragment(self) -> Array:
        return make(rot_z(self.yaw), (self.x, self.y, self.z))

    def outline_world(self) -> Array:
        """Outline vertices in world x-y [m]."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        R = np.array([[c, -s], [s, c]])
        return self.outline @ R.T + np.array([self.x, self.y])

    def extent(self) -> tuple[float, float]:
        """Largest and smallest width [m] of the outline over directions."""
        widths = []
        for a in np.linspace(0, np.pi, 90, endpoint=False):
            proj = self.outline @ np.array([np.cos(a), np.sin(a)])
            widths.append(proj.max() - proj.min())
        return float(max(widths)), float(min(widths))


@dataclass(frozen=True)
class Receptacle:
    """An open box at the front of the workspace: inner size, wall height and thickness [m]."""

    centre: tuple[float, float]
    size: tuple[float, float]
    wall_height: float
    wall_thickness: float

    def contains(self, point: Array | tuple[float, ...], margin: float = 0.0) -> Array:
        """Whether world point(s) (..., >= 2) lie over the inside of the box grown by ``margin``
        on every side [m], seen from above (a bool, or a bool array for several points)."""
        p = np.asarray(point, dtype=float)
        hx, hy = self.size[0] / 2 + margin, self.size[1] / 2 + margin
        return (np.abs(p[..., 0] - self.centre[0]) < hx) & (np.abs(p[..., 1] - self.centre[1]) < hy)  # type: ignore[no-any-return]

    def walls(self) -> list[tuple[Array, Array]]:
        """The four walls as (centre xyz, full size xyz) boxes in the world [m]."""
        cx, cy = self.centre
        hx, hy = self.size[0] / 2, self.size[1] / 2
        t, h = self.wall_thickness, self.wall_height
        return [
            (np.array([cx, cy - hy - t / 2, h / 2]), np.array([2 * hx + 2 * t, t, h])),
            (np.array([cx, cy + hy + t / 2, h / 2]), np.array([2 * hx + 2 * t, t, h])),
            (np.array([cx - hx - t / 2, cy, h / 2]), np.array([t, 2 * hy, h])),
            (np.array([cx + hx + t / 2, cy, h / 2]), np.array([t, 2 * hy, h])),
        ]


@dataclass(frozen=True)
class Scene:
    """What lies on the worksurface at the start of a trial."""

    seed: int
    fragments: tuple[Fragment, ...]
    receptacle: Receptacle
    fragment_area: tuple[float, float, float, float]
    worksurface: tuple[float, float, float, float]
    surface: HeightField | None = None  # the true shape of a cavity; None: flat, z = 0

    def describe(self) -> str:
        lines = [
            f"scene seed {self.seed}: {len(self.fragments)} fragments",
            f"receptacle: centre ({self.receptacle.centre[0] * 1e3:.1f}, {self.receptacle.centre[1] * 1e3:.1f}) mm, "
            f"inside {self.receptacle.size[0] * 1e3:.0f} x {self.receptacle.size[1] * 1e3:.0f} mm, "
            f"walls {self.receptacle.wall_height * 1e3:.0f} mm high",
            "  id      x mm     y mm   yaw deg   long mm  short mm  height mm",
        ]
        for f in self.fragments:
            long_, short = f.extent()
            lines.append(
                f"  {f.id:2d}  {f.x * 1e3:8.1f} {f.y * 1e3:8.1f}  {np.degrees(f.yaw):8.1f}  "
                f"{long_ * 1e3:8.1f}  {short * 1e3:8.1f}  {f.height * 1e3:9.1f}"
            )
        return "\n".join(lines)


def nominal_mount(rig: RigConfig, arm: ArmSide) -> Array:
    """T_world_rcm as designed. The right arm mirrors the left in world x."""
    R = exp_so3(rig.rcm_left_rotvec)
    p = np.asarray(rig.rcm_left_m, dtype=float)
    if arm == "left":
        return make(R, p)
    Mx = np.diag([-1.0, 1.0, 1.0])
    S = np.diag([1.0, -1.0, 1.0])  # the right arm's chain is the left's reflected in RCM y
    return make(Mx @ R @ S, Mx @ p)


# The removable bracket's checkerboard (squares, square size) and the board that marks the world.
BRACKET_BOARD_SQUARES = (8, 6)
BRACKET_BOARD_SQUARE_M = 0.005
WORLD_BOARD_SQUARES = (13, 7)
WORLD_BOARD_SQUARE_M = 0.008


def bracket_pose(rig: RigConfig, arm: ArmSide) -> Array:
    """T_rcm_board of the removable checkerboard bracket (its design drawing).

    Mounted for registration only, it holds the board flat, 2.5 cm above the fragment area on the
    arm's side, in view of both cameras.
    """
    side = -1.0 if arm == "left" else 1.0
    w = BRACKET_BOARD_SQUARES[0] * BRACKET_BOARD_SQUARE_M
    T_world_board = make(np.eye(3), (side * 0.035 - w / 2, 0.015, 0.025))
    return invert(nominal_mount(rig, arm)) @ T_world_board


def world_board_pose() -> Array:
    """T_world_board of the board laid at the worksurface mark: it defines the world frame
    (its corner frame: x along the first row of squares, z up)."""
    w = WORLD_BOARD_SQUARES[0] * WORLD_BOARD_SQUARE_M
    h = WORLD_BOARD_SQUARES[1] * WORLD_BOARD_SQUARE_M
    return make(np.eye(3), (-w / 2, 0.0325 - h / 2, 0.0))


def polygon_centroid(pts: Array) -> Array:
    """Area centroid of a simple polygon (N, 2)."""
    x, y = pts[:, 0], pts[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    cross = x * y1 - x1 * y
    area = cross.sum() / 2.0
    if abs(area) < 1e-18:
        return pts.mean(axis=0)
    return np.array([((x + x1) * cross).sum(), ((y + y1) * cross).sum()]) / (6.0 * area)


def polygon_area(pts: Array) -> float:
    x, y = pts[:, 0], pts[:, 1]
    return float(abs(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y)) / 2.0)


def _seg_dist(p: Array, a: Array, b: Array) -> Array:
    """Distances from points (M, 2) to the segment a-b."""
    ab = b - a
    t = np.clip(((p - a) @ ab) / max(float(ab @ ab), 1e-18), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)


def points_in_polygon(points: Array, poly: Array) -> Array:
    """Even-odd rule test of (M, 2) points against a polygon (N, 2)."""
    x, y = points[:, 0][:, None], points[:, 1][:, None]
    x0, y0 = poly[:, 0][None, :], poly[:, 1][None, :]
    x1, y1 = np.roll(poly[:, 0], -1)[None, :], np.roll(poly[:, 1], -1)[None, :]
    cond = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    crossings = cond & (x < xint)
    return (crossings.sum(axis=1) % 2) == 1


def polygon_distance(a: Array, b: Array) -> float:
    """Distance between two polygon outlines [m]; 0 when they overlap."""
    if points_in_polygon(a, b).any() or points_in_polygon(b, a).any():
        return 0.0
    best = np.inf
    for P, Q in ((a, b), (b, a)):
        Qn = np.roll(Q, -1, axis=0)
        for q0, q1 in zip(Q, Qn):
            best = min(best, float(np.min(_seg_dist(P, q0, q1))))
    return best


def nominal_receptacle(cfg: SceneConfig) -> Receptacle:
    """The receptacle as designed (its place and size are known to the robot)."""
    return Receptacle(
        cfg.receptacle_centre_m, cfg.receptacle_size_m, cfg.receptacle_wall_height_m, cfg.receptacle_wall_thickness_m
    )
