"""The generators of truth: seeded scenes of foam fragments, and the arm mounts as built.

These live in the sim because they produce what the robot must find out for itself: where the
fragments are, and how the arms were really mounted (a few mm and degrees off the design).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from autonomy.config import RigConfig, SceneConfig
from autonomy.geometry import Array, exp_so3, make
from autonomy.kinematics import ARMS, ArmSide
from autonomy.scene import (
    Fragment,
    Scene,
    nominal_mount,
    nominal_receptacle,
    points_in_polygon,
    polygon_centroid,
    polygon_distance,
)
from autonomy.sim.cavity import cavity_field

LAYOUTS = ("random", "packed", "edge", "clutter")
# In clutter the heights are drawn in these ranges (the one under, the one on top) in place of
# ``height_range_m``: a pair stands 10-14 mm, within the detectors' reach, and taller than any
# fragment alone (8 mm), so that what lies on another can be told from its height.
CLUTTER_HEIGHTS_M = ((0.004, 0.006), (0.006, 0.008))


def true_mounts(rig: RigConfig) -> dict[ArmSide, Array]:
    """T_world_rcm as built: the nominal mount perturbed by a few mm and degrees (seeded by the rig)."""
    rng = np.random.default_rng([rig.seed, 7])
    out = {}
    for arm in ARMS:
        dp = rng.normal(0.0, rig.mount_error_m, 3)
        dw = np.deg2rad(rng.normal(0.0, rig.mount_error_deg, 3))
        out[arm] = nominal_mount(rig, arm) @ make(exp_so3(dw), dp)
    return out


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


def _touching(
    rng: np.random.Generator, prev: Fragment, prev_world: Array, index: int, outline: Array, height: float, yaw: float
) -> Fragment | None:
    """A fragment placed against ``prev``, touching it (the lumping case), or None when the
    bisection found no touching place within half a millimetre."""
    direction = rng.uniform(0, 2 * np.pi)
    u = np.array([np.cos(direction), np.sin(direction)])
    frag = None
    lo, hi = 0.0, 0.05
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        cand = Fragment(index, outline, height, prev.x + u[0] * mid, prev.y + u[1] * mid, yaw)
        if polygon_distance(cand.outline_world(), prev_world) > 0.0:
            hi = mid
            frag = cand
        else:
            lo = mid
    if frag is None or polygon_distance(frag.outline_world(), prev_world) > 0.0005:
        return None
    return frag


def _on_top(
    rng: np.random.Generator, under: Fragment, under_world: Array, index: int, outline: Array, height: float, yaw: float
) -> Fragment | None:
    """A fragment lying partly on ``under``: moved off its centre in a seeded direction until
    30-50% (seeded) of its area lies over it, or None when no such place was found."""
    direction = rng.uniform(0, 2 * np.pi)
    share = rng.uniform(0.3, 0.5)
    u = np.array([np.cos(direction), np.sin(direction)])
    grid = _area_samples(outline)
    c, s = np.cos(yaw), np.sin(yaw)
    local = grid @ np.array([[c, -s], [s, c]]).T
    for dist in np.linspace(0.0, 0.03, 61):
        x, y = under.x + u[0] * dist, under.y + u[1] * dist
        over = float(points_in_polygon(local + np.array([x, y]), under_world).mean())
        if over <= share:
            return Fragment(index, outline, height, x, y, yaw, on=under.id) if over >= 0.3 else None
    return None


def _area_samples(outline: Array, spacing: float = 0.0005) -> Array:
    """Points inside an outline on a regular grid (its own frame) [m]: to weigh its area."""
    lo, hi = outline.min(axis=0), outline.max(axis=0)
    xs, ys = np.arange(lo[0], hi[0], spacing), np.arange(lo[1], hi[1], spacing)
    pts = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    return pts[points_in_polygon(pts, outline)]  # type: ignore[no-any-return]


def _free_place(rng: np.random.Generator, cfg: SceneConfig, index: int, margin: float) -> tuple[float, float]:
    """Where a fragment not placed against another goes: anywhere in the fragment area, or for
    every other fragment of the ``edge`` layout, along one of its four edges."""
    x0, x1, y0, y1 = cfg.fragment_area_m
    if cfg.layout == "edge" and index % 2 == 0:
        side = rng.integers(4)
        xs = [x0 + margin, x1 - margin, rng.uniform(x0 + margin, x1 - margin), rng.uniform(x0 + margin, x1 - margin)]
        ys = [rng.uniform(y0 + margin, y1 - margin), rng.uniform(y0 + margin, y1 - margin), y0 + margin, y1 - margin]
        return float(xs[side]), float(ys[side])
    return rng.uniform(x0 + margin, x1 - margin), rng.uniform(y0 + margin, y1 - margin)


def _fits(cfg: SceneConfig, outline_world: Array, placed: list[Array], touching: bool) -> bool:
    """Inside the fragment area and ``min_gap_m`` from every fragment placed (but the one it
    was placed against, when ``touching``)."""
    x0, x1, y0, y1 = cfg.fragment_area_m
    wo = outline_world
    if wo[:, 0].min() < x0 or wo[:, 0].max() > x1 or wo[:, 1].min() < y0 or wo[:, 1].max() > y1:
        return False
    others = placed[:-1] if touching else placed
    return all(polygon_distance(wo, other) >= cfg.min_gap_m for other in others)


def generate_scene(cfg: SceneConfig, seed: int) -> Scene:
    """Seeded layout of ``cfg.fragments`` fragments without overlap (or touching, when packed)."""
    if cfg.fragments < 0 or cfg.healthy < 0:
        raise ValueError(f"fragments and healthy must be >= 0, got {cfg.fragments} and {cfg.healthy}")
    if cfg.layout not in LAYOUTS:
        raise ValueError(f"unknown layout {cfg.layout!r}: choose random, packed, edge or clutter")
    rng = np.random.default_rng([seed, 1])
    x0, x1, y0, y1 = cfg.fragment_area_m
    footprint = (0.5 * sum(cfg.size_range_m) + cfg.min_gap_m) ** 2
    capacity = int(0.6 * (x1 - x0) * (y1 - y0) / footprint)
    total = cfg.fragments + cfg.healthy
    if total > capacity:
        raise ValueError(f"{total} fragments do not fit the fragment area (about {capacity} at most); use fewer")
    placed: list[Fragment] = []
    worlds: list[Array] = []
    attempts = 0
    while len(placed) < total:
        attempts += 1
        if attempts > 3000 * max(total, 1):
            raise ValueError(f"could not place {total} fragments in the fragment area; use fewer")
        size = rng.uniform(*cfg.size_range_m)
        outline = _outline(rng, size)
        height = rng.uniform(*cfg.height_range_m)
        yaw = rng.uniform(-np.pi, np.pi)
        touching = bool(cfg.layout in ("packed", "clutter") and placed and len(placed) % 2 == 1)
        if cfg.layout == "clutter":  # a pair's heights keep the one on top's within the detectors' range
            lo, hi = cfg.height_range_m
            a, b = CLUTTER_HEIGHTS_M[int(touching)]
            height = a + (height - lo) / max(hi - lo, 1e-9) * (b - a)
        if touching and cfg.layout == "clutter":
            frag = _on_top(rng, placed[-1], worlds[-1], len(placed), outline, height, yaw)
            if frag is None:
                continue
        elif touching:
            frag = _touching(rng, placed[-1], worlds[-1], len(placed), outline, height, yaw)
            if frag is None:
                continue
        else:
            x, y = _free_place(rng, cfg, len(placed), size / 2)
            frag = Fragment(len(placed), outline, height, x, y, yaw)
        wo = frag.outline_world()
        if not _fits(cfg, wo, worlds, touching):
            continue
        placed.append(frag)
        worlds.append(wo)
    fragments = _tissues(placed, cfg, seed)
    surface = cavity_field(cfg, seed) if cfg.surface == "cavity" else None
    if surface is not None:
        fragments = tuple(replace(f, z=float(surface.height(np.array([f.x, f.y])))) for f in fragments)
    if cfg.layout == "clutter":  # each on top lies at the top of the one under it (placed just before it)
        fragments = tuple(
            replace(f, z=fragments[f.on].z + fragments[f.on].height) if f.on is not None else f for f in fragments
        )
    return Scene(seed, fragments, nominal_receptacle(cfg), cfg.fragment_area_m, cfg.worksurface_m, surface)


def _tissues(placed: list[Fragment], cfg: SceneConfig, seed: int) -> tuple[Fragment, ...]:
    """``cfg.healthy`` of the fragments, chosen at random, made healthy tissue, each with its own
    paler red (a stream of its own: a scene without healthy tissue is as it always was)."""
    if not cfg.healthy:
        return tuple(placed)
    rng = np.random.default_rng([seed, 71])
    # Healthy tissue never lies on top of another fragment: the one under it could not be taken.
    free = [i for i, f in enumerate(placed) if f.on is None]
    if cfg.healthy > len(free):
        raise ValueError(f"{cfg.healthy} healthy fragments do not fit among the {len(free)} not lying on another")
    chosen = set(np.asarray(free)[rng.choice(len(free), cfg.healthy, replace=False)].tolist())
    mean, spread = cfg.healthy_saturation
    out = []
    for f in placed:
        if f.id in chosen:
            sat = float(np.clip(rng.normal(mean, spread), 0.0, 255.0))
            f = replace(f, tissue="healthy", saturation=sat)
        out.append(f)
    return tuple(out)
