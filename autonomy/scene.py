"""The worksurface, the receptacle, foam fragments and the arm mounts; a seeded scene generator.

World frame: on the worksurface, +z up, x to the surgeon's right, y away from the front. The
receptacle sits at the front (negative y); fragments lie in the area behind it. Fragments are
extruded polygons: an irregular outline (local x-y, metres) of a given height.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.config import RigConfig, SceneConfig
from autonomy.geometry import Array, exp_so3, invert, make, rot_z
from autonomy.kinematics import ARMS, ArmSide


@dataclass(frozen=True)
class Fragment:
    """A foam fragment: outline (N, 2) in its own frame [m], height [m], pose on the surface."""

    id: int
    outline: Array
    height: float
    x: float
    y: float
    yaw: float

    @property
    def T_world_fragment(self) -> Array:
        return make(rot_z(self.yaw), (self.x, self.y, 0.0))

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

    def contains_xy(self, x: float, y: float) -> bool:
        """True when (x, y) lies over the inside of the box (within the walls)."""
        hx, hy = self.size[0] / 2, self.size[1] / 2
        return abs(x - self.centre[0]) < hx and abs(y - self.centre[1]) < hy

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


def true_mounts(rig: RigConfig) -> dict[ArmSide, Array]:
    """T_world_rcm as built: the nominal mount perturbed by a few mm and degrees (seeded by the rig)."""
    rng = np.random.default_rng([rig.seed, 7])
    out = {}
    for arm in ARMS:
        dp = rng.normal(0.0, rig.mount_error_m, 3)
        dw = np.deg2rad(rng.normal(0.0, rig.mount_error_deg, 3))
        out[arm] = nominal_mount(rig, arm) @ make(exp_so3(dw), dp)
    return out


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


def _outline(rng: np.random.Generator, size: float) -> Array:
    """An irregular, star-shaped outline about 'size' across, centred on its area centroid."""
    n = 16
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + rng.uniform(-0.15, 0.15, n)
    aspect = rng.uniform(0.55, 1.0)
    r = np.ones(n)
    for k, amp in ((2, 0.10), (3, 0.08), (5, 0.05)):
        r += amp * rng.normal() * np.cos(k * ang + rng.uniform(0, 2 * np.pi))
    r = np.clip(r, 0.6, 1.4)
    pts = np.column_stack([np.cos(ang) * r, aspect * np.sin(ang) * r])
    pts -= polygon_centroid(pts)
    proj = [pts @ np.array([np.cos(a), np.sin(a)]) for a in np.linspace(0, np.pi, 36, endpoint=False)]
    span = max(p.max() - p.min() for p in proj)
    return pts * (size / span)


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


def generate_scene(cfg: SceneConfig, seed: int) -> Scene:
    """Seeded layout of ``cfg.fragments`` fragments without overlap (or touching, when packed)."""
    if cfg.fragments < 0:
        raise ValueError("fragments must be >= 0")
    if cfg.layout not in ("random", "packed", "edge"):
        raise ValueError(f"unknown layout {cfg.layout!r}: choose random, packed or edge")
    rng = np.random.default_rng([seed, 1])
    x0, x1, y0, y1 = cfg.fragment_area_m
    footprint = (0.5 * sum(cfg.size_range_m) + cfg.min_gap_m) ** 2
    capacity = int(0.6 * (x1 - x0) * (y1 - y0) / footprint)
    if cfg.fragments > capacity:
        raise ValueError(
            f"{cfg.fragments} fragments do not fit the fragment area (about {capacity} at most); use fewer"
        )
    placed: list[Fragment] = []
    worlds: list[Array] = []
    attempts = 0
    while len(placed) < cfg.fragments:
        attempts += 1
        if attempts > 3000 * max(cfg.fragments, 1):
            raise ValueError(f"could not place {cfg.fragments} fragments in the fragment area; use fewer")
        size = rng.uniform(*cfg.size_range_m)
        outline = _outline(rng, size)
        height = rng.uniform(*cfg.height_range_m)
        yaw = rng.uniform(-np.pi, np.pi)
        margin = size / 2
        touching = cfg.layout == "packed" and placed and len(placed) % 2 == 1
        if touching:
            # Place against the previous fragment, touching it: the lumping case.
            prev = placed[-1]
            direction = rng.uniform(0, 2 * np.pi)
            u = np.array([np.cos(direction), np.sin(direction)])
            frag = None
            lo, hi = 0.0, 0.05
            for _ in range(30):
                mid = 0.5 * (lo + hi)
                cand = Fragment(len(placed), outline, height, prev.x + u[0] * mid, prev.y + u[1] * mid, yaw)
                if polygon_distance(cand.outline_world(), worlds[-1]) > 0.0:
                    hi = mid
                    frag = cand
                else:
                    lo = mid
            if frag is None:
                continue
            gap = polygon_distance(frag.outline_world(), worlds[-1])
            if gap > 0.0005:
                continue
        else:
            if cfg.layout == "edge" and len(placed) % 2 == 0:
                side = rng.integers(4)
                xs = [
                    x0 + margin,
                    x1 - margin,
                    rng.uniform(x0 + margin, x1 - margin),
                    rng.uniform(x0 + margin, x1 - margin),
                ][side]
                ys = [
                    rng.uniform(y0 + margin, y1 - margin),
                    rng.uniform(y0 + margin, y1 - margin),
                    y0 + margin,
                    y1 - margin,
                ][side]
                x, y = float(xs), float(ys)
            else:
                x = rng.uniform(x0 + margin, x1 - margin)
                y = rng.uniform(y0 + margin, y1 - margin)
            frag = Fragment(len(placed), outline, height, x, y, yaw)
        wo = frag.outline_world()
        if wo[:, 0].min() < x0 or wo[:, 0].max() > x1 or wo[:, 1].min() < y0 or wo[:, 1].max() > y1:
            continue
        ok = True
        for k, other in enumerate(worlds):
            if touching and k == len(worlds) - 1:
                continue
            if polygon_distance(wo, other) < cfg.min_gap_m:
                ok = False
                break
        if not ok:
            continue
        placed.append(frag)
        worlds.append(wo)
    rec = Receptacle(
        cfg.receptacle_centre_m, cfg.receptacle_size_m, cfg.receptacle_wall_height_m, cfg.receptacle_wall_thickness_m
    )
    return Scene(seed, tuple(placed), rec, cfg.fragment_area_m, cfg.worksurface_m)
