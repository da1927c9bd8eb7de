"""Stereo calibration, registration to the world and to each arm base, and triangulation.

As in the paper: OpenCV checkerboard calibration of the stereo pair (intrinsics, distortion,
extrinsics, rectification); then registration through boards of known pose. A board laid on
the worksurface at its mark defines the world frame (T_world_board known); the removable
bracket holds a board at a known pose relative to an arm's base (T_rcm_board known), so each
arm base is registered in the world through the camera, and with it the transform between the
two bases (which are not precisely mounted relative to each other).

A calibration is saved with the camera pair's serial and image size, and loading it for another
rig is refused.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from autonomy.camera import CameraModel
from autonomy.geometry import Array, invert, make, transform_points
from autonomy.kinematics import ArmSide

FORMAT_VERSION = 1


class CalibrationError(ValueError):
    """A calibration could not be made, or does not belong to this rig."""


@dataclass(frozen=True)
class Board:
    """A checkerboard: squares (cols, rows) and square size [m]; corners in its own frame."""

    squares: tuple[int, int]
    square_m: float

    @property
    def pattern(self) -> tuple[int, int]:
        """Inner corners (cols, rows) as OpenCV counts them."""
        return (self.squares[0] - 1, self.squares[1] - 1)

    def corners(self) -> Array:
        """Inner corner positions (N, 3) in the board frame [m], in OpenCV's detection order.

        The board frame has z out of the printed face (towards the camera). OpenCV walks the
        corners row by row as they appear in the image, so its second direction, times its first,
        points into the board: rows therefore run towards -y here, or the model would be the
        mirror image of what is seen and calibration would fail.
        """
        c, r = self.pattern
        s = self.square_m
        return np.array([[(i + 1) * s, (r - j) * s, 0.0] for j in range(r) for i in range(c)])


def detect_corners(image: Array, board: Board) -> Array | None:
    """Sub-pixel inner corners (N, 2) of the board in a BGR image, or None if not found whole."""
    gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    found, corners = cv2.findChessboardCorners(
        gray, board.pattern, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)
    return np.asarray(corners, dtype=np.float64).reshape(-1, 2)


def _same_order(left: Array, right: Array) -> Array:
    """The right view's corners in the left view's order. OpenCV may list a board from either
    end (a half turn); the stereo views see it nearly alike, so the first-to-last diagonal must
    point the same way in both."""
    if (left[-1] - left[0]) @ (right[-1] - right[0]) < 0:
        return right[::-1].copy()
    return right


def kabsch(P_model: Array, P_measured: Array) -> tuple[Array, float]:
    """Rigid T with T @ model ~ measured (least squares), and the RMS residual [m]."""
    cm, cd = P_model.mean(axis=0), P_measured.mean(axis=0)
    H = (P_model - cm).T @ (P_measured - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = make(R, cd - R @ cm)
    res = P_measured - (P_model @ R.T + T[:3, 3])
    return T, float(np.sqrt(np.mean(np.sum(res**2, axis=1))))


@dataclass
class StereoCalibration:
    """Everything perception needs to turn pixel pairs into world points.

    R, T: pose of the right camera relative to the left (x_right = R x_left + T, metres).
    T_world_left: pose of the left camera in the world. T_world_rcm: registered arm bases.
    """

    camera_serial: str
    image_size: tuple[int, int]
    K_left: Array
    dist_left: Array
    K_right: Array
    dist_right: Array
    R: Array
    T: Array
    reprojection_px: float
    views: int
    T_world_left: Array = field(default_factory=lambda: np.eye(4))
    T_world_rcm: dict[str, Array] = field(default_factory=dict)
    residuals_mm: dict[str, float] = field(default_factory=dict)
    models: dict[str, object] = field(default_factory=dict)  # error models fitted later (estimation)
    dense_offset_m: float | None = (
        None  # how high dense stereo puts the bare worksurface (z = 0) [m]; None: not measured
    )

    # ---- geometry ---------------------------------------------------------------------------
    @property
    def T_left_right(self) -> Array:
        """Pose of the right camera in the left camera frame."""
        return invert(make(self.R, self.T))

    @property
    def T_world_right(self) -> Array:
        return self.T_world_left @ self.T_left_right

    def camera(self, side: str) -> CameraModel:
        """The calibrated camera model of one side, posed in the world."""
        if side == "left":
            return CameraModel(self.K_left, self.dist_left, self.T_world_left, *self.image_size)
        return CameraModel(self.K_right, self.dist_right, self.T_world_right, *self.image_size)

    @cached_property
    def _rectify(self) -> tuple[Array, Array, Array, Array]:
        R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
            self.K_left,
            self.dist_left,
            self.K_right,
            self.dist_right,
            self.image_size,
            self.R,
            self.T.reshape(3, 1),
            alpha=0,
        )
        return R1, R2, P1, P2

    def rectified(self, side: str, uv: Array) -> Array:
        """Pixel points (N, 2) of one side mapped into the rectified pair (rows agree)."""
        R1, R2, P1, P2 = self._rectify
        K, d, Rr, P = (
            (self.K_left, self.dist_left, R1, P1) if side == "left" else (self.K_right, self.dist_right, R2, P2)
        )
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, K, d, R=Rr, P=P).reshape(-1, 2)

    def triangulate(self, uv_left: Array, uv_right: Array) -> Array:
        """World points (N, 3) from corresponding pixel points (N, 2) in the left and right images."""
        Xc = self.triangulate_camera(uv_left, uv_right)
        return transform_points(self.T_world_left, Xc)

    def triangulate_camera(self, uv_left: Array, uv_right: Array) -> Array:
        """Left-camera-frame points (N, 3) from corresponding pixel points (N, 2).

        Undistorts to normalised coordinates and solves the linear (DLT) triangulation with the
        calibrated extrinsics.
        """
        a = cv2.undistortPoints(np.asarray(uv_left, np.float64).reshape(-1, 1, 2), self.K_left, self.dist_left)
        b = cv2.undistortPoints(np.asarray(uv_right, np.float64).reshape(-1, 1, 2), self.K_right, self.dist_right)
        P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
        P2 = np.hstack([self.R, self.T.reshape(3, 1)])
        X = cv2.triangulatePoints(P1, P2, a.reshape(-1, 2).T, b.reshape(-1, 2).T)
        return (X[:3] / X[3]).T

    def rays_to_plane(self, uv_left: Array, z: float) -> Array:
        """World points (N, 3) where the left camera's rays through uv meet the plane at height z."""
        n = cv2.undistortPoints(np.asarray(uv_left, np.float64).reshape(-1, 1, 2), self.K_left, self.dist_left).reshape(
            -1, 2
        )
        d_cam = np.column_stack([n, np.ones(len(n))])
        R, o = self.T_world_left[:3, :3], self.T_world_left[:3, 3]
        d = d_cam @ R.T
        s = (z - o[2]) / d[:, 2]
        return o + d * s[:, None]

    # ---- persistence -------------------------------------------------------------------------
    def to_json(self) -> dict[str, object]:
        return {
            "format": FORMAT_VERSION,
            "camera_serial": self.camera_serial,
            "image_size": list(self.image_size),
            "K_left": self.K_left.tolist(),
            "dist_left": self.dist_left.tolist(),
            "K_right": self.K_right.tolist(),
            "dist_right": self.dist_right.tolist(),
            "R": self.R.tolist(),
            "T": self.T.tolist(),
            "reprojection_px": self.reprojection_px,
            "views": self.views,
            "T_world_left": self.T_world_left.tolist(),
            "T_world_rcm": {k: v.tolist() for k, v in self.T_world_rcm.items()},
            "residuals_mm": self.residuals_mm,
            "models": self.models,
            "dense_offset_m": self.dense_offset_m,
        }

    def save(self, path: str | Path) -> None:
        """Write the file whole or not at all (a temporary file, fsynced, renamed over it), so
        that a crash mid-write never leaves a truncated calibration for every later trial."""
        write_atomic(Path(path), json.dumps(self.to_json(), indent=1).encode())

    @classmethod
    def load(
        cls, path: str | Path, camera_serial: str | None = None, image_size: tuple[int, int] | None = None
    ) -> StereoCalibration:
        """Read a calibration file; refuse it when it was made for another camera pair or size."""
        p = Path(path)
        if not p.exists():
            raise CalibrationError(f"no calibration file at {p}: run 'debride calibrate' first")
        try:
            d = json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise CalibrationError(f"{p} is not a calibration file: {e}") from e
        if d.get("format") != FORMAT_VERSION:
            raise CalibrationError(f"{p} has format {d.get('format')!r}; this version reads {FORMAT_VERSION}")
        if camera_serial is not None and d["camera_serial"] != camera_serial:
            raise CalibrationError(
                f"{p} was made for camera pair {d['camera_serial']!r}, but this rig has {camera_serial!r}: recalibrate"
            )
        if image_size is not None and tuple(d["image_size"]) != tuple(image_size):
            raise CalibrationError(f"{p} is for {tuple(d['image_size'])} images, the cameras give {tuple(image_size)}")
        return cls(
            camera_serial=d["camera_serial"],
            image_size=tuple(d["image_size"]),  # type: ignore[arg-type]
            K_left=np.array(d["K_left"]),
            dist_left=np.array(d["dist_left"]),
            K_right=np.array(d["K_right"]),
            dist_right=np.array(d["dist_right"]),
            R=np.array(d["R"]),
            T=np.array(d["T"]),
            reprojection_px=float(d["reprojection_px"]),
            views=int(d["views"]),
            T_world_left=np.array(d["T_world_left"]),
            T_world_rcm={k: np.array(v) for k, v in d["T_world_rcm"].items()},
            residuals_mm=dict(d["residuals_mm"]),
            models=dict(d.get("models", {})),
            dense_offset_m=None if d.get("dense_offset_m") is None else float(d["dense_offset_m"]),
        )


def calibrate_stereo(pairs: list[tuple[Array, Array]], board: Board, camera_serial: str) -> StereoCalibration:
    """Stereo calibration from views of a checkerboard seen whole by both cameras.

    Each camera is calibrated alone (k1, k2, p1, p2; k3 fixed at 0), then the pair jointly.
    """
    obj, left, right = [], [], []
    for img_l, img_r in pairs:
        cl, cr = detect_corners(img_l, board), detect_corners(img_r, board)
        if cl is None or cr is None:
            continue
        cr = _same_order(cl, cr)
        obj.append(board.corners().astype(np.float32).reshape(-1, 1, 3))
        left.append(cl.astype(np.float32).reshape(-1, 1, 2))
        right.append(cr.astype(np.float32).reshape(-1, 1, 2))
    if len(obj) < 6:
        raise CalibrationError(f"only {len(obj)} views showed the whole board to both cameras; need at least 6")
    h, w = pairs[0][0].shape[:2]
    flags = cv2.CALIB_FIX_K3
    _, K1, d1, _, _ = cv2.calibrateCamera(obj, left, (w, h), None, None, flags=flags)
    _, K2, d2, _, _ = cv2.calibrateCamera(obj, right, (w, h), None, None, flags=flags)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 200, 1e-10)
    rms, K1, d1, K2, d2, R, T, _, _ = cv2.stereoCalibrate(
        obj, left, right, K1, d1, K2, d2, (w, h), criteria=crit, flags=cv2.CALIB_USE_INTRINSIC_GUESS | flags
    )
    return StereoCalibration(
        camera_serial=camera_serial,
        image_size=(w, h),
        K_left=K1,
        dist_left=d1.ravel(),
        K_right=K2,
        dist_right=d2.ravel(),
        R=R,
        T=T.ravel(),
        reprojection_px=float(rms),
        views=len(obj),
    )


def board_pose(calib: StereoCalibration, left: Array, right: Array, board: Board) -> tuple[Array, float]:
    """T_leftcam_board from a stereo view of a board, by triangulating its corners; RMS fit [m]."""
    cl, cr = detect_corners(left, board), detect_corners(right, board)
    if cl is None or cr is None:
        raise CalibrationError("the board is not seen whole by both cameras")
    return kabsch(board.corners(), calib.triangulate_camera(cl, _same_order(cl, cr)))


def register_world(
    calib: StereoCalibration, left: Array, right: Array, board: Board, T_world_board: Array, T_world_left_design: Array
) -> None:
    """Set T_world_left from a view of the board laid on the worksurface at its known pose.

    ``T_world_left_design`` (the rig drawing) only decides which of a symmetric board's two
    readings is meant.
    """
    T_cam_board, rms = board_pose(calib, left, right, board)
    T_cam_board = _resolve_half_turn(T_cam_board, board, invert(T_world_left_design) @ T_world_board)
    calib.T_world_left = T_world_board @ invert(T_cam_board)
    calib.residuals_mm["world"] = rms * 1e3


def register_arm(
    calib: StereoCalibration,
    arm: ArmSide,
    left: Array,
    right: Array,
    board: Board,
    T_rcm_board: Array,
    T_world_rcm_design: Array,
) -> None:
    """Register an arm base in the world from a view of its bracket board (T_rcm_board known)."""
    T_cam_board, rms = board_pose(calib, left, right, board)
    T_world_board = _resolve_half_turn(calib.T_world_left @ T_cam_board, board, T_world_rcm_design @ T_rcm_board)
    calib.T_world_rcm[arm] = T_world_board @ invert(T_rcm_board)
    calib.residuals_mm[arm] = rms * 1e3


def _resolve_half_turn(T_measured: Array, board: Board, T_expected: Array) -> Array:
    """A checkerboard's corners read the same after a half turn about its centre (OpenCV may
    list them either way); pick the reading whose orientation is closest to the expected one."""
    c, r = board.squares
    centre = np.array([c * board.square_m / 2, r * board.square_m / 2, 0.0])
    alt = T_measured @ make(np.diag([-1.0, -1.0, 1.0]), 2 * centre * np.array([1.0, 1.0, 0.0]))

    def ang(T: Array) -> float:
        return float(np.arccos(np.clip((np.trace(T[:3, :3].T @ T_expected[:3, :3]) - 1) / 2, -1, 1)))

    return alt if ang(alt) < ang(T_measured) else T_measured


def write_atomic(path: Path, data: bytes) -> None:
    """``data`` into ``path`` atomically: a temporary file beside it, fsynced, then renamed."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        os.unlink(tmp)
        raise
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)  # the rename itself survives a power cut
    finally:
        os.close(dfd)
