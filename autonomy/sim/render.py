"""Stereo image rendering: real pixels from the sim's true state, no ground-truth shortcuts.

Everything is drawn as polygons projected through the full camera model (pinhole + lens
distortion), with anti-aliased sub-pixel edges (``cv2.fillPoly`` with 4 fractional bits), in
back-to-front order of depth (painter's algorithm), with back faces culled. Long edges are
subdivided so that lens distortion bends them as it would. The fiducial marks are drawn only
when their face turns towards the camera and the ray to them is not blocked by a tool or a
carried fragment. Sensor noise is added last.
"""

from __future__ import annotations

import functools
import pickle
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from autonomy.camera import CameraModel, nominal_pair_poses
from autonomy.config import CameraConfig
from autonomy.geometry import Array, cross3, exp_so3, make
from autonomy.kinematics import (
    JAW_LENGTH,
    JAW_RADIUS,
    MARK_COLOUR_NAMES,
    MARK_POSITIONS,
    MARK_RADIUS,
    SHAFT_RADIUS,
    WRIST_RADIUS,
    ArmSide,
    finger_angles,
)
from autonomy.scene import Receptacle, points_in_polygon
from autonomy.sim.background import backgrounds
from autonomy.sim.contact import segment_distance
from autonomy.surface import HeightField, surface_height

BGR = tuple[int, int, int]

# Colours (BGR). The fragments are the only red; the four mark colours are far from red in hue.
FRAGMENT_TOP: BGR = (38, 36, 196)
FRAGMENT_SIDE: BGR = (28, 26, 150)
SHAFT: BGR = (150, 148, 145)
WRIST: BGR = (112, 110, 108)
JAW: BGR = (78, 76, 74)
RECEPTACLE_FLOOR: BGR = (196, 182, 165)
RECEPTACLE_WALL: BGR = (170, 154, 136)
RECEPTACLE_TOP: BGR = (150, 134, 118)
BOARD_WHITE: BGR = (245, 245, 245)
BOARD_BLACK: BGR = (22, 22, 22)
COLOUR_BGR: dict[str, BGR] = {
    "green": (40, 170, 30),
    "blue": (200, 70, 10),
    "yellow": (20, 200, 225),
    "cyan": (200, 185, 10),
}
MARK_COLOURS: dict[tuple[ArmSide, int], BGR] = {key: COLOUR_BGR[name] for key, name in MARK_COLOUR_NAMES.items()}
MARK_FACING_COS = 0.2  # a mark is visible only when its face is turned this much to the camera

_SHIFT = 4
_SCALE = float(1 << _SHIFT)


@dataclass(frozen=True)
class StereoRig:
    """The two cameras (left, right) of the stereo pair, as built (true parameters)."""

    left: CameraModel
    right: CameraModel


def make_rig(cfg: CameraConfig, seed: int) -> StereoRig:
    """The true stereo pair: nominally looking straight down over the workspace, side by side in x.

    Each camera gets a seeded mounting misalignment, principal-point offset and lens distortion.
    """
    rng = np.random.default_rng([seed, 3])
    f = cfg.focal_px
    cams = []
    for T_nom in nominal_pair_poses(cfg):
        mis = exp_so3(np.deg2rad(rng.normal(0.0, cfg.misalignment_deg, 3)))
        T = T_nom @ make(mis)
        K = np.array(
            [
                [f * (1 + rng.normal(0, 0.002)), 0.0, (cfg.width - 1) / 2 + rng.normal(0, cfg.principal_offset_px)],
                [0.0, f * (1 + rng.normal(0, 0.002)), (cfg.height - 1) / 2 + rng.normal(0, cfg.principal_offset_px)],
                [0.0, 0.0, 1.0],
            ]
        )
        dist = np.array(
            [
                cfg.distortion_k1 * (1 + rng.normal(0, 0.2)),
                cfg.distortion_k2 * (1 + rng.normal(0, 0.2)),
                rng.normal(0, cfg.distortion_p),
                rng.normal(0, cfg.distortion_p),
                0.0,
            ]
        )
        cams.append(CameraModel(K, dist, T, cfg.width, cfg.height))
    return StereoRig(cams[0], cams[1])


@dataclass(frozen=True)
class FragmentView:
    """A fragment to draw: outline (N, 2, counter-clockwise) and height in its frame, its pose,
    and the colours of its top and sides."""

    outline: Array
    height: float
    T_world_fragment: Array
    top: BGR = FRAGMENT_TOP
    side: BGR = FRAGMENT_SIDE


def tissue_colours(saturation: float | None) -> tuple[BGR, BGR]:
    """A fragment's top and side colours: the diseased tissue's (None), or the same red and
    brightness at another HSV ``saturation`` (0-255)."""
    if saturation is None:
        return FRAGMENT_TOP, FRAGMENT_SIDE
    out = []
    for *_, r in (FRAGMENT_TOP, FRAGMENT_SIDE):
        low = r * (1.0 - saturation / 255.0)  # blue and green alike, a grey level apart as in the diseased red
        out.append((int(round(low + 2)), int(round(low)), r))
    return out[0], out[1]


@dataclass(frozen=True)
class ArmView:
    """An arm to draw: RCM, wrist and gripper frames in the world, and the grasp opening [rad]."""

    arm: ArmSide
    rcm: Array
    T_world_wrist: Array
    T_world_gripper: Array
    grasp: float


@dataclass(frozen=True)
class BoardView:
    """A checkerboard: pose of its corner frame, squares (cols, rows) and square size [m]."""

    T_world_board: Array
    squares: tuple[int, int]
    square_m: float


@dataclass(frozen=True)
class RenderView:
    """Everything visible: what the sim hands the renderer."""

    fragments: tuple[FragmentView, ...]
    receptacle: Receptacle | None
    arms: tuple[ArmView, ...]
    board: BoardView | None = None
    smear: tuple[str, float] | None = None  # (arm, share of its first jaw mark's diameter under blood)


@dataclass
class _Occluder:
    capsules: list[tuple[Array, Array, float, str]] = field(default_factory=list)
    prisms: list[FragmentView] = field(default_factory=list)


def mark_points(view: ArmView) -> list[tuple[int, int, Array, Array]]:
    """(finger, index, centre [world], face normal) of the four marks of an arm."""
    T = view.T_world_gripper
    R = T[:3, :3]
    out = []
    for finger, ang in enumerate(finger_angles(view.grasp)):
        d = R @ np.array([np.cos(ang), np.sin(ang), 0.0])
        n = R[:, 2]
        for k, s in enumerate(MARK_POSITIONS):
            out.append((finger, k, T[:3, 3] + s * d + JAW_RADIUS * n, n))
    return out


def _densify(poly: Array, max_len: float) -> Array:
    """Insert vertices so that no edge of the closed 3D polygon is longer than max_len."""
    edges = np.roll(poly, -1, axis=0) - poly
    k = np.maximum(1, np.ceil(np.linalg.norm(edges, axis=1) / max_len).astype(int))
    if (k == 1).all():
        return poly
    idx = np.repeat(np.arange(len(poly)), k)
    frac = np.arange(k.sum()) - np.repeat(np.cumsum(k) - k, k)
    return poly[idx] + edges[idx] * (frac / np.repeat(k, k))[:, None]


def _ray_hits_prism(origin: Array, target: Array, frag: FragmentView) -> bool:
    """Whether the segment origin-target passes through the fragment's prism."""
    T = np.linalg.inv(frag.T_world_fragment)
    o = T[:3, :3] @ origin + T[:3, 3]
    p = T[:3, :3] @ target + T[:3, 3]
    ts = np.linspace(0.0, 0.995, 200)
    pts = o[None, :] + ts[:, None] * (p - o)[None, :]
    inside_z = (pts[:, 2] >= 0.0) & (pts[:, 2] <= frag.height)
    if not inside_z.any():
        return False
    return bool(points_in_polygon(pts[inside_z, :2], frag.outline).any())


def mark_visible(cam: CameraModel, centre: Array, normal: Array, occ: _Occluder, own: str) -> bool:
    """A mark is seen when its face is turned to the camera and nothing lies on the ray to it."""
    to_cam = cam.centre - centre
    dist = np.linalg.norm(to_cam)
    if normal @ to_cam / dist < MARK_FACING_COS:
        return False
    if cam.to_camera(centre[None])[0, 2] <= 0:
        return False
    uv = cam.project(centre[None])[0]
    if not (0 <= uv[0] < cam.width and 0 <= uv[1] < cam.height):
        return False
    start = centre + to_cam / dist * 1e-4
    for a, b, r, name in occ.capsules:
        if name == own:
            continue
        # Cheap reject: the ray only matters where it passes above the capsule's lowest point.
        if max(a[2], b[2]) + r < start[2]:
            continue
        if segment_distance(start, cam.centre, a, b) < r:
            return False
    return not any(_ray_hits_prism(start, cam.centre, frag) for frag in occ.prisms)


class Renderer:
    """Renders a stereo pair of a RenderView. Noise fields are drawn once; each frame shifts them.
    ``surface``: a cavity's relief (None: the flat worksurface)."""

    def __init__(self, rig: StereoRig, cfg: CameraConfig, seed: int, surface: HeightField | None = None) -> None:
        self.rig = rig
        self.cfg = cfg
        self.surface = surface
        rng = np.random.default_rng([seed, 5])
        self._backgrounds = backgrounds(rig, seed, surface)
        self._faces: dict[object, _Batch] = {}  # the still parts' faces, by what they are and where
        self._last: tuple[bytes, tuple[Array, Array]] | None = None  # the last view and its noiseless images
        self._noise: list[tuple[Array, Array]] = []
        for _ in range(2):
            n = np.empty((cfg.height + 64, cfg.width + 64, 3), np.int8)
            cv2.setRNGSeed(int(rng.integers(2**31 - 1)))
            cv2.randn(n, 0.0, cfg.noise_sigma)  # type: ignore[call-overload]
            # Kept as its positive and negative parts: two saturating uint8 operations give exactly
            # the saturated sum with the signed noise, several times faster than a mixed-type add.
            self._noise.append(
                (np.maximum(n, 0).astype(np.uint8), (-np.minimum(n, 0).astype(np.int16)).astype(np.uint8))
            )

    def _lifted(self, f: FragmentView) -> bool:
        """Off the surface (in the jaws): its prism may hide a jaw mark."""
        T = f.T_world_fragment
        return bool(T[2, 3] > 1e-4 + surface_height(self.surface, float(T[0, 3]), float(T[1, 3])))

    def _static(self, view: RenderView) -> _Batch:
        """The receptacle, fragments and board as one batch. Each one's faces are built (and
        subdivided) once for as long as it stays where it is: only a carried fragment is built
        anew from frame to frame."""
        parts: list[tuple[object, Callable[[Callable[..., None]], None]]] = []
        if view.receptacle is not None:
            rec = view.receptacle
            parts.append((("receptacle", rec), functools.partial(_receptacle_faces, rec)))
        for frag in view.fragments:
            where = (frag.outline.tobytes(), frag.height, frag.T_world_fragment.tobytes(), frag.top, frag.side)
            parts.append((("fragment", where), functools.partial(_fragment_faces, frag)))
        if view.board is not None:
            b = view.board
            parts.append(
                (("board", b.T_world_board.tobytes(), b.squares, b.square_m), functools.partial(_board_faces, b))
            )
        faces: dict[object, _Batch] = {}
        static = _Batch()
        for key, build in parts:
            part = self._faces.get(key)
            if part is None:
                part = _Batch()
                build(part.add)
            faces[key] = part
            static.extend(part)
        self._faces = faces  # what is no longer in view (or has moved) is let go
        return static

    def render(self, view: RenderView, rng: np.random.Generator) -> tuple[Array, Array]:
        """Left and right images (H, W, 3) uint8 BGR of the view. A view the same as the last
        one (nothing moved, as while the arms wait for a person) is drawn again only as its
        fresh sensor noise."""
        key = pickle.dumps(view, protocol=pickle.HIGHEST_PROTOCOL)
        if self._last is None or self._last[0] != key:
            self._last = (key, self._draw(view))
        images = []
        for i, cam in enumerate((self.rig.left, self.rig.right)):
            img = self._last[1][i].copy()
            dy, dx = rng.integers(0, 64, 2)
            up, down = (part[dy : dy + cam.height, dx : dx + cam.width] for part in self._noise[i])
            cv2.add(img, up, dst=img)
            cv2.subtract(img, down, dst=img)
            images.append(img)
        return images[0], images[1]

    def _draw(self, view: RenderView) -> tuple[Array, Array]:
        """The view's two images before sensor noise."""
        occ = _Occluder()
        arm_caps = {arm.arm: _arm_capsules(arm) for arm in view.arms}
        for caps in arm_caps.values():
            occ.capsules.extend(caps)
        occ.prisms = [f for f in view.fragments if self._lifted(f)]
        static = self._static(view)
        images = []
        for i, cam in enumerate((self.rig.left, self.rig.right)):
            batch = static.copy()
            eye = cam.centre
            for arm in view.arms:
                for a, b, r, name in arm_caps[arm.arm]:
                    colour = SHAFT if name.endswith("shaft") else WRIST if name.endswith("wrist") else JAW
                    _capsule_polys(a, b, r, eye, colour, batch.add)
                for finger, k, centre, normal in mark_points(arm):
                    if mark_visible(cam, centre, normal, occ, f"{arm.arm}.jaw{finger + 1}"):
                        batch.add(
                            _disk(centre, normal, MARK_RADIUS), MARK_COLOURS[(arm.arm, finger)], None, -0.002, 0.0, True
                        )
                        if view.smear is not None and view.smear[0] == arm.arm and finger == 0 and k == 0:
                            _smear(arm, centre, normal, view.smear[1], batch.add)
            img = self._backgrounds[i].copy()
            for uv, colour, precise in batch.draw_list(cam):
                if precise:
                    fill_precise(img, uv, colour)
                else:
                    cv2.fillPoly(img, [np.round(uv * _SCALE).astype(np.int32)], colour, cv2.LINE_AA, _SHIFT)
            images.append(img)
        return images[0], images[1]


class _Batch:
    """Polygons in the world, culled, projected and depth-sorted for one camera in one go."""

    def __init__(self) -> None:
        self.polys: list[Array] = []
        self.colours: list[BGR] = []
        self.normals: list[Array | None] = []
        self.bias: list[float] = []
        self.precise: list[bool] = []
        self.anchors: list[Array | None] = []
        self.centres: list[Array | None] = []  # a faced polygon's vertex mean, for culling

    def copy(self) -> _Batch:
        b = _Batch()
        b.extend(self)
        return b

    def extend(self, other: _Batch) -> None:
        """Append another batch's polygons (shared, not copied: polygons are never changed)."""
        self.polys += other.polys
        self.colours += other.colours
        self.normals += other.normals
        self.bias += other.bias
        self.precise += other.precise
        self.anchors += other.anchors
        self.centres += other.centres

    def add(
        self,
        poly3d: Array,
        colour: BGR,
        normal: Array | None = None,
        bias: float = 0.0,
        max_len: float = 0.004,
        precise: bool = False,
        anchor: Array | None = None,
    ) -> None:
        """A planar polygon (N, 3) [m]; with a normal it is drawn only when facing the camera.

        ``precise`` polygons (what perception measures: fragment tops, marks, board squares) are
        rasterised with exact sub-pixel placement in both axes; see :func:`fill_precise`.
        Polygons sharing an ``anchor`` point are ordered by its depth (plus bias), so that
        decals on one surface (a board's squares) stay together in the depth order.
        """
        self.anchors.append(anchor)
        poly = _densify(poly3d, max_len) if max_len else poly3d
        self.polys.append(poly)
        self.centres.append(None if normal is None else poly.mean(axis=0))
        self.colours.append(colour)
        self.normals.append(normal)
        self.bias.append(bias)
        self.precise.append(precise)

    def draw_list(self, cam: CameraModel) -> list[tuple[Array, BGR, bool]]:
        """(pixel polygon, colour, precise) back to front; back faces and polygons behind the camera dropped."""
        eye = cam.centre
        keep = [k for k, (c, n) in enumerate(zip(self.centres, self.normals)) if n is None or n @ (eye - c) > 0]
        if not keep:
            return []
        sizes = np.array([len(self.polys[k]) for k in keep])
        V = np.concatenate([self.polys[k] for k in keep])
        Tcw = cam.T_camera_world
        Pc = V @ Tcw[:3, :3].T + Tcw[:3, 3]
        starts = np.concatenate([[0], np.cumsum(sizes)[:-1]])
        depth = np.add.reduceat(Pc[:, 2], starts) / sizes + np.array([self.bias[k] for k in keep])
        for j, k in enumerate(keep):
            anchor = self.anchors[k]
            if anchor is not None:
                depth[j] = float(Tcw[2, :3] @ anchor + Tcw[2, 3]) + self.bias[k]
        front = np.minimum.reduceat(Pc[:, 2], starts) > 1e-3
        Pc[:, 2] = np.maximum(Pc[:, 2], 1e-3)
        uv = cam.project_camera(Pc)
        order = np.argsort(-depth, kind="stable")
        out = []
        for j in order:
            if front[j]:
                out.append((uv[starts[j] : starts[j] + sizes[j]], self.colours[keep[j]], self.precise[keep[j]]))
        return out


_SUPERSAMPLE = 8


def fill_precise(img: Array, uv: Array, colour: BGR) -> None:
    """Fill a polygon (pixel coordinates, N x 2) with sub-pixel accuracy in both axes.

    OpenCV's anti-aliased fill places edges to 1/16 px across x but quantises rows to whole
    pixels. So the polygon's neighbourhood is stretched 8x in y, filled there, and averaged
    back: centroids then land within about 0.05 px of the projected geometry.
    """
    h_img, w_img = img.shape[:2]
    x0 = max(int(np.floor(uv[:, 0].min())) - 2, 0)
    x1 = min(int(np.ceil(uv[:, 0].max())) + 3, w_img)
    y0 = max(int(np.floor(uv[:, 1].min())) - 2, 0)
    y1 = min(int(np.ceil(uv[:, 1].max())) + 3, h_img)
    if x1 <= x0 or y1 <= y0:
        return
    S = _SUPERSAMPLE
    up = np.repeat(img[y0:y1, x0:x1], S, axis=0)
    p = np.column_stack([uv[:, 0] - x0, (uv[:, 1] - y0 + 0.5) * S - 0.5])
    cv2.fillPoly(up, [np.round(p * _SCALE).astype(np.int32)], colour, cv2.LINE_AA, _SHIFT)
    img[y0:y1, x0:x1] = cv2.resize(up, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)


BLOOD = (20, 20, 90)  # BGR: dried blood, dark red-brown


def _smear(arm: ArmView, centre: Array, normal: Array, share: float, face) -> None:  # type: ignore[no-untyped-def]
    """Blood over ``share`` of a mark's diameter, from the jaw's tip side."""
    along = arm.T_world_gripper[:3, :3] @ np.array([1.0, 0.0, 0.0])
    shift = (2.0 - 2.0 * share) * MARK_RADIUS
    face(_disk(centre + shift * along, normal, MARK_RADIUS * 1.05), BLOOD, None, -0.004, 0.0, True)  # over the mark


def _disk(centre: Array, normal: Array, radius: float, n: int = 16) -> Array:
    """A disk of the given radius [m] about centre, facing along normal, as an n-gon."""
    nx, ny, nz = normal
    # u = normal x e_x, or normal x e_y when the normal is along x.
    u = np.array([0.0, nz, -ny]) if ny * ny + nz * nz > 1e-12 else np.array([-nz, 0.0, nx])
    u /= np.sqrt(u @ u)
    v = np.array([ny * u[2] - nz * u[1], nz * u[0] - nx * u[2], nx * u[1] - ny * u[0]])
    c, s = _unit_circle(n)
    return centre + radius * (c[:, None] * u + s[:, None] * v)


@functools.cache
def _unit_circle(n: int) -> tuple[Array, Array]:
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.cos(ang), np.sin(ang)


def _arm_capsules(arm: ArmView) -> list[tuple[Array, Array, float, str]]:
    wrist = arm.T_world_wrist[:3, 3]
    jaw = arm.T_world_gripper[:3, 3]
    axis = wrist - arm.rcm
    axis /= np.linalg.norm(axis)
    caps = [
        (arm.rcm - 0.03 * axis, wrist, SHAFT_RADIUS, f"{arm.arm}.shaft"),
        (wrist, jaw, WRIST_RADIUS, f"{arm.arm}.wrist"),
    ]
    R = arm.T_world_gripper[:3, :3]
    for k, ang in enumerate(finger_angles(arm.grasp)):
        d = R @ np.array([np.cos(ang), np.sin(ang), 0.0])
        caps.append((jaw, jaw + JAW_LENGTH * d, JAW_RADIUS, f"{arm.arm}.jaw{k + 1}"))
    return caps


def _capsule_polys(a: Array, b: Array, r: float, eye: Array, colour: BGR, face) -> None:  # type: ignore[no-untyped-def]
    """A capsule's silhouette from the eye: quads along its length, disks at the ends."""
    length = float(np.linalg.norm(b - a))
    pieces = max(1, int(np.ceil(length / 0.008)))
    axis = (b - a) / max(length, 1e-12)
    ts = np.linspace(0.0, 1.0, pieces + 1)[:, None]
    P = a + (b - a) * ts
    mids = 0.5 * (P[:-1] + P[1:]) - eye
    n = cross3(axis[None, :], mids)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    rn = r * n
    for quad in np.stack([P[:-1] + rn, P[1:] + rn, P[1:] - rn, P[:-1] - rn], axis=1):
        face(quad, colour, None, max_len=0.0)
    for p in (a, b):
        face(_disk(p, (p - eye) / np.linalg.norm(p - eye), r, 14), colour, None, max_len=0.0)


def _fragment_faces(frag: FragmentView, face) -> None:  # type: ignore[no-untyped-def]
    T = frag.T_world_fragment
    R, t = T[:3, :3], T[:3, 3]
    n = len(frag.outline)
    bottom = np.column_stack([frag.outline, np.zeros(n)]) @ R.T + t
    top = np.column_stack([frag.outline, np.full(n, frag.height)]) @ R.T + t
    face(top, frag.top, R[:, 2], max_len=0.003, precise=True)
    face(bottom[::-1], frag.side, -R[:, 2], max_len=0.003)
    for i in range(n):
        j = (i + 1) % n
        e = frag.outline[j] - frag.outline[i]
        normal = R @ np.array([e[1], -e[0], 0.0])
        face(np.array([bottom[i], bottom[j], top[j], top[i]]), frag.side, normal, max_len=0.0)


def _box_faces(centre: Array, size: Array, colour_top: BGR, colour_side: BGR, face) -> None:  # type: ignore[no-untyped-def]
    h = size / 2
    c = centre
    corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h + c
    quads = {
        (0, 0, 1): [1, 5, 7, 3],
        (0, 0, -1): [0, 2, 6, 4],
        (1, 0, 0): [4, 6, 7, 5],
        (-1, 0, 0): [0, 1, 3, 2],
        (0, 1, 0): [2, 3, 7, 6],
        (0, -1, 0): [0, 4, 5, 1],
    }
    for normal, idx in quads.items():
        colour = colour_top if normal[2] == 1 else colour_side
        face(corners[idx], colour, np.array(normal, dtype=float), max_len=0.004)


def _receptacle_faces(rec: Receptacle, face) -> None:  # type: ignore[no-untyped-def]
    cx, cy = rec.centre
    hx, hy = rec.size[0] / 2, rec.size[1] / 2
    floor = np.array(
        [[cx - hx, cy - hy, 0.0], [cx + hx, cy - hy, 0.0], [cx + hx, cy + hy, 0.0], [cx - hx, cy + hy, 0.0]]
    )
    face(floor, RECEPTACLE_FLOOR, np.array([0.0, 0.0, 1.0]), bias=0.05, max_len=0.005)
    for centre, size in rec.walls():
        _box_faces(centre, size, RECEPTACLE_TOP, RECEPTACLE_WALL, face)


def _board_faces(board: BoardView, face) -> None:  # type: ignore[no-untyped-def]
    T = board.T_world_board
    cols, rows = board.squares
    s = board.square_m
    n = T[:3, 2]

    def pt(x: float, y: float) -> Array:
        return (T @ np.array([x, y, 0.0, 1.0]))[:3]

    margin = s
    centre = pt(cols * s / 2, rows * s / 2)
    face(
        np.array(
            [
                pt(-margin, -margin),
                pt(cols * s + margin, -margin),
                pt(cols * s + margin, rows * s + margin),
                pt(-margin, rows * s + margin),
            ]
        ),
        BOARD_WHITE,
        n,
        max_len=0.005,
        anchor=centre,
    )
    for i in range(cols):
        for j in range(rows):
            if (i + j) % 2 == 0:
                face(
                    np.array(
                        [pt(i * s, j * s), pt((i + 1) * s, j * s), pt((i + 1) * s, (j + 1) * s), pt(i * s, (j + 1) * s)]
                    ),
                    BOARD_BLACK,
                    n,
                    bias=-1e-6,
                    max_len=0.0,
                    precise=True,
                    anchor=centre,
                )
