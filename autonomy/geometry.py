"""SE(3) helpers on 4x4 float64 homogeneous matrices.

Poses are named ``T_a_b``: the pose of frame b expressed in frame a, so that
``T_a_b @ p_b = p_a``. Rotations are 3x3 matrices; quaternions appear only at the
edges (viser wants wxyz), via :func:`quat_wxyz`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[Any]  # any numeric array: poses and points are float64, images uint8


def make(R: ArrayLike | None = None, p: ArrayLike | None = None) -> Array:
    """Homogeneous transform from a rotation (3x3, default identity) and a translation [m]."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=float)
    if p is not None:
        T[:3, 3] = np.asarray(p, dtype=float)
    return T


def cross3(a: Array, b: Array) -> Array:
    """Cross product of 3-vectors along the last axis (broadcast): the products and
    differences ``np.cross`` makes, in its order (so the same bits), without its axis handling,
    which costs several times the arithmetic for one or a few vectors."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def invert(T: Array) -> Array:
    """Inverse of a rigid transform, using R^T rather than a general matrix inverse."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def transform_points(T: Array, points: ArrayLike) -> Array:
    """Apply T to an (N, 3) array of points [m]."""
    P = np.asarray(points, dtype=float)
    return P @ T[:3, :3].T + T[:3, 3]


def skew(v: ArrayLike) -> Array:
    """Cross-product matrix: skew(a) @ b == cross(a, b)."""
    x, y, z = np.asarray(v, dtype=float)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def rot_x(a: float) -> Array:
    """Rotation about x by a [rad]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> Array:
    """Rotation about y by a [rad]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> Array:
    """Rotation about z by a [rad]."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def exp_so3(w: ArrayLike) -> Array:
    """Rotation matrix of the axis-angle vector w (axis * angle [rad]), by Rodrigues' formula."""
    w = np.asarray(w, dtype=float)
    theta = float(np.linalg.norm(w))
    K = skew(w)
    if theta < 1e-9:
        return np.eye(3) + K + 0.5 * K @ K
    return np.eye(3) + np.sin(theta) / theta * K + (1.0 - np.cos(theta)) / theta**2 * K @ K


def log_so3(R: Array) -> Array:
    """Axis-angle vector (axis * angle [rad], angle in [0, pi]) of a rotation matrix."""
    cos_theta = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_theta))
    if theta < 1e-7:
        return 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if np.pi - theta < 1e-4:
        # Near pi the antisymmetric part vanishes; read the axis from R + I.
        M = (R + np.eye(3)) / 2.0
        axis = M[:, int(np.argmax(np.diag(M)))]
        axis = axis / np.linalg.norm(axis)
        return axis * theta
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w * theta / (2.0 * np.sin(theta))


def rotation_angle(R: Array) -> float:
    """Angle [rad] of a rotation matrix, in [0, pi]."""
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def pose_error(T_a: Array, T_b: Array) -> tuple[float, float]:
    """Position [m] and orientation [rad] distance between two poses in the same frame."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    dR = rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])
    return dp, dR


def slerp(R0: Array, R1: Array, alpha: float) -> Array:
    """Spherical linear interpolation between rotations: alpha=0 gives R0, 1 gives R1."""
    return R0 @ exp_so3(alpha * log_so3(R0.T @ R1))


def interp(T0: Array, T1: Array, alpha: float) -> Array:
    """Pose interpolation as in the paper: lerp of position, slerp of orientation."""
    p = (1.0 - alpha) * T0[:3, 3] + alpha * T1[:3, 3]
    return make(slerp(T0[:3, :3], T1[:3, :3], alpha), p)


def quat_wxyz(R: Array) -> Array:
    """Unit quaternion (w, x, y, z) of a rotation matrix, w >= 0."""
    m = R
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = np.array([0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s])
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = np.array([(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s])
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = np.array([(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s])
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = np.array([(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s])
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q
