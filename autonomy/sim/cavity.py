"""The true shape of a body cavity (``sim.scene.surface=cavity``): a smooth, seeded height field.

The fragment area is the floor of a shallow bowl, tilted a few degrees (rising away from the
receptacle, to a seeded side) and rippled by two broad bumps; walls rise beside it and behind
it. In front, where the receptacle stands, the surface stays flat at z = 0 (the receptacle and
the world board's mark keep their places). The brain never reads this: it measures the surface with its cameras.
"""

from __future__ import annotations

import numpy as np

from autonomy.config import SceneConfig
from autonomy.geometry import Array
from autonomy.surface import HeightField

CAVITY_STEP_M = 0.001


def _smoothstep(t: Array) -> Array:
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)  # type: ignore[no-any-return]


def cavity_field(cfg: SceneConfig, seed: int) -> HeightField:
    """The seeded cavity of a scene [m], on a 1 mm grid over the worksurface (its own random
    stream: the fragments' places are those of the flat scene of the same seed)."""
    rng = np.random.default_rng([seed, 81])
    wx0, wx1, wy0, wy1 = cfg.worksurface_m
    fx0, fx1, fy0, fy1 = cfg.fragment_area_m
    xs = np.arange(wx0, wx1 + 1e-9, CAVITY_STEP_M)
    ys = np.arange(wy0, wy1 + 1e-9, CAVITY_STEP_M)
    X, Y = np.meshgrid(xs, ys)
    gap = 0.008
    # The floor is shaped over the fragment area and a margin, and levels off beyond it.
    Xf, Yf = np.clip(X, fx0 - gap, fx1 + gap), np.clip(Y, fy0 - gap, fy1 + gap)
    cx, cy = 0.5 * (fx0 + fx1), 0.5 * (fy0 + fy1)
    hx, hy = 0.5 * (fx1 - fx0), 0.5 * (fy1 - fy0)
    tilt = np.tan(np.deg2rad(cfg.cavity_tilt_deg * rng.uniform(0.5, 1.0)))
    axis = rng.uniform(np.pi / 6, 5 * np.pi / 6)  # rising away from the receptacle, and to one side
    floor = tilt * (np.cos(axis) * (Xf - cx) + np.sin(axis) * (Yf - cy))
    floor += cfg.cavity_depth_m * 0.5 * (((Xf - cx) / hx) ** 2 + ((Yf - cy) / hy) ** 2)
    for _ in range(2):
        bx, by = rng.uniform(fx0, fx1), rng.uniform(fy0, fy1)
        amp, sigma = rng.uniform(-1.0, 1.0) * 0.3 * cfg.cavity_depth_m, rng.uniform(0.015, 0.025)
        floor += amp * np.exp(-((Xf - bx) ** 2 + (Yf - by) ** 2) / (2 * sigma**2))
    inside = (X >= fx0) & (X <= fx1) & (Y >= fy0) & (Y <= fy1)
    floor -= floor[inside].min()
    # Beside and behind the fragment area walls rise; in front the floor levels to 0.
    wall = cfg.cavity_wall_m * np.maximum(
        _smoothstep((np.abs(X - cx) - hx - gap) / 0.03), _smoothstep((Y - fy1 - gap) / 0.03)
    )
    front = _smoothstep((Y - (fy0 - 0.015)) / 0.015)
    z = front * np.maximum(floor, 0.0) + wall
    return HeightField(float(xs[0]), float(ys[0]), CAVITY_STEP_M, z)
