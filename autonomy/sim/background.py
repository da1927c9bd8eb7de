"""The worksurface as each camera sees it before anything is drawn on it: a faint texture
fixed to the surface (so that stereo can match it), mild vignetting, and a cavity's relief
shaded by a light beside each camera. Computed once per rig, surface and process."""

from __future__ import annotations

import hashlib
from typing import TYPE_CHECKING

import cv2
import numpy as np

from autonomy.geometry import Array
from autonomy.surface import HeightField

if TYPE_CHECKING:
    from autonomy.sim.render import StereoRig

_BACKGROUND_CACHE: dict[tuple[int, bytes], list[Array]] = {}
BACKGROUNDS_KEPT = 4  # rigs and surfaces whose backgrounds a process keeps (about 7 MB each)
TEXTURE_CELL_M = 0.00025  # the worksurface's faint fibre texture, sampled every 0.25 mm
TEXTURE_AMPLITUDE = 7.0  # grey levels


def backgrounds(rig: StereoRig, seed: int, surface: HeightField | None = None) -> list[Array]:
    """The white worksurface as each camera sees it: a faint paper-like texture fixed to the
    surface (so stereo can match it), and mild vignetting; a cavity's relief shaded by a light
    beside each camera (Lambert). Computed once per rig, surface and process."""
    key = (seed, rig.left.K.tobytes() + rig.left.T_world_camera.tobytes() + rig.right.T_world_camera.tobytes())
    if surface is not None:
        key = (seed, key[1] + hashlib.sha1(surface.z.tobytes()).digest() + np.array(surface.extent).tobytes())
    if key in _BACKGROUND_CACHE:
        return _BACKGROUND_CACHE[key]
    rng = np.random.default_rng([seed, 9])
    extent = 0.32  # m, square texture patch centred on the world origin
    n = int(extent / TEXTURE_CELL_M)
    tex = cv2.GaussianBlur(rng.normal(0.0, 1.0, (n, n)).astype(np.float32), (0, 0), 1.2)
    tex = tex * (TEXTURE_AMPLITUDE / float(tex.std()))
    out = []
    for cam in (rig.left, rig.right):
        h, w = cam.height, cam.width
        # Where each pixel's ray meets the surface: exact on a coarse grid, interpolated between
        # (the map is smooth), which keeps this fast.
        step = 8
        gy, gx = np.mgrid[0 : h + step : step, 0 : w + step : step].astype(np.float64)
        pix = np.column_stack([gx.ravel(), gy.ravel()]).reshape(-1, 1, 2)
        norm = cv2.undistortPoints(pix, cam.K, cam.dist).reshape(-1, 2)
        rays = np.column_stack([norm, np.ones(len(norm))]) @ cam.T_world_camera[:3, :3].T
        o = cam.centre
        t = -o[2] / rays[:, 2]
        if surface is not None:
            t = _ray_relief(o, rays, t, surface)
            hit = o + rays * t[:, None]
            to_light = o - hit
            lit = np.einsum("ij,ij->i", surface.normal(hit), to_light / np.linalg.norm(to_light, axis=1, keepdims=True))
            shade = (0.3 + 0.7 * np.clip(lit, 0.0, 1.0) ** 2).reshape(gy.shape).astype(np.float32)
        xy = (o[:2] + rays[:, :2] * t[:, None]).reshape(gy.shape[0], gy.shape[1], 2)
        grid = ((xy + extent / 2) / TEXTURE_CELL_M).astype(np.float32)
        fine = cv2.resize(grid, (gx.shape[1] * step, gy.shape[0] * step), interpolation=cv2.INTER_LINEAR)
        # cv2.resize aligns pixel centres; shift so that grid node k lands on pixel k * step.
        off = (step - 1) / 2.0
        M = np.array([[1.0, 0.0, off], [0.0, 1.0, off]], dtype=np.float32)
        fine = cv2.warpAffine(fine, M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        texture = cv2.remap(tex, fine[:, :, 0], fine[:, :, 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xs - w / 2) / (w / 2)) ** 2 + ((ys - h / 2) / (h / 2)) ** 2
        v = (236.0 - 9.0 * r2 + texture).astype(np.float32)
        if surface is not None:
            v *= cv2.warpAffine(
                cv2.resize(shade, (gx.shape[1] * step, gy.shape[0] * step), interpolation=cv2.INTER_LINEAR),
                M, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            )  # fmt: skip
        img = np.repeat(v[:, :, None], 3, axis=2)
        img[:, :, 0] -= 3.0  # slightly warm light
        out.append(np.clip(img, 0, 255).astype(np.uint8))
    if len(_BACKGROUND_CACHE) >= BACKGROUNDS_KEPT:  # a cavity's are its own: keep the newest few only
        _BACKGROUND_CACHE.pop(next(iter(_BACKGROUND_CACHE)))
    _BACKGROUND_CACHE[key] = out
    return out


def _ray_relief(o: Array, rays: Array, t: Array, surface: HeightField) -> Array:
    """Where rays o + t r first meet the relief: from their meeting with z = 0, by fixed-point
    steps t = (h(x, y) - o_z) / r_z (they converge where the relief's slope across a ray is
    below the ray's steepness, as from cameras above a cavity's walls)."""
    for _ in range(40):
        p = o + rays * t[:, None]
        t = (surface.height(p) - o[2]) / rays[:, 2]
    return t
