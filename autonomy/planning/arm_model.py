"""Batched kinematics for planning: many configurations of one arm at once.

Forward kinematics, the capsule endpoints and their point Jacobians, and the gripper pose and
its Jacobian, for an (M, 6) array of joint vectors, in the world frame [m, rad]. The planner
evaluates every waypoint and every sub-sample between waypoints in one call, so these are
written over arrays, not loops. They agree with ``autonomy.kinematics`` (tests).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.geometry import Array
from autonomy.kinematics import (
    _A,
    _ALPHA,
    _THETA3,
    D4,
    JAW_LENGTH,
    JAW_RADIUS,
    SHAFT_BEYOND_RCM,
    SHAFT_RADIUS,
    WRIST_RADIUS,
    ArmSide,
    dh_thetas,
    finger_angles,
)

PRISMATIC = 2  # joint index of the insertion axis
CAPSULE_NAMES = ("shaft", "wrist", "jaw1", "jaw2")
CAPSULE_RADII = np.array([SHAFT_RADIUS, WRIST_RADIUS, JAW_RADIUS, JAW_RADIUS])
# The last joint (1-based) that moves each capsule end: the shaft's top is modelled a fixed
# length above the port, so only the two RCM rotations move it (insertion slides the shaft
# through it); the other ends ride on their links.
END_A_LINK = (2, 5, 5, 5)
END_B_LINK = (4, 5, 6, 6)


def batch_frames(Q: Array, arm: ArmSide) -> Array:
    """T_rcm_i for i = 1..6 at every row of Q (M, 6): shape (M, 6, 4, 4)."""
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    M = len(Q)
    th = dh_thetas(Q, arm)
    alpha = _ALPHA[arm]
    thetas = [th[:, 0], th[:, 1], np.full(M, _THETA3[arm]), th[:, 3], th[:, 4], th[:, 5]]
    ds = [np.zeros(M), np.zeros(M), th[:, 2], np.full(M, D4), np.zeros(M), np.zeros(M)]
    out = np.empty((M, 6, 4, 4))
    T = np.broadcast_to(np.eye(4), (M, 4, 4))
    for i in range(6):
        ca, sa = np.cos(alpha[i]), np.sin(alpha[i])
        ct, st, d = np.cos(thetas[i]), np.sin(thetas[i]), ds[i]
        L = np.zeros((M, 4, 4))
        L[:, 0, 0], L[:, 0, 1], L[:, 0, 3] = ct, -st, _A[i]
        L[:, 1, 0], L[:, 1, 1], L[:, 1, 2], L[:, 1, 3] = st * ca, ct * ca, -sa, -sa * d
        L[:, 2, 0], L[:, 2, 1], L[:, 2, 2], L[:, 2, 3] = st * sa, ct * sa, ca, ca * d
        L[:, 3, 3] = 1.0
        T = T @ L
        out[:, i] = T
    return out


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (numpy's is slow on many small vectors)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


@dataclass(frozen=True)
class ArmGeometry:
    """One arm as the planner sees it: its registered base and the jaws' opening [rad]."""

    arm: ArmSide
    T_world_rcm: Array
    grasp: float

    def world_frames(self, Q: Array) -> Array:
        """T_world_i (M, 6, 4, 4)."""
        return self.T_world_rcm @ batch_frames(Q, self.arm)

    def capsules(self, F: Array) -> tuple[Array, Array]:
        """Capsule endpoints a, b (M, 4, 3) from world frames F, in CAPSULE_NAMES order."""
        rcm = self.T_world_rcm[:3, 3]
        wrist = F[:, 4, :3, 3]
        jaw = F[:, 5, :3, 3]
        axis = wrist - rcm
        axis /= np.linalg.norm(axis, axis=1, keepdims=True)
        R6 = F[:, 5, :3, :3]
        g1, g2 = finger_angles(self.grasp)
        d1 = R6 @ np.array([np.cos(g1), np.sin(g1), 0.0])
        d2 = R6 @ np.array([np.cos(g2), np.sin(g2), 0.0])
        a = np.stack([rcm - SHAFT_BEYOND_RCM * axis, wrist, jaw, jaw], axis=1)
        b = np.stack([wrist, jaw, jaw + JAW_LENGTH * d1, jaw + JAW_LENGTH * d2], axis=1)
        return a, b

    def point_jacobian(self, F: Array, p: Array, link: Array) -> Array:
        """Jacobians (K, 3, 6) of world points p (K, 3) moved by joints 1..``link`` (K,), at frames F (K, 6, 4, 4).

        Revolute joint i moves the point by z_i x (p - o_i), the insertion joint by z_i (when
        link >= 3). Frames F must be the rows matching each point.
        """
        z = F[:, :, :3, 2]  # (K, 6, 3)
        o = F[:, :, :3, 3]
        J = cross(z, p[:, None, :] - o)  # (K, 6, 3)
        J[:, PRISMATIC] = z[:, PRISMATIC]
        mask = np.arange(1, 7)[None, :] <= np.asarray(link)[:, None]
        return np.transpose(J * mask[:, :, None], (0, 2, 1))

    def gripper(self, F: Array) -> tuple[Array, Array]:
        """Gripper poses T_world_gripper (M, 4, 4) and their geometric Jacobians (M, 6, 6) [v; w]."""
        T = F[:, 5]
        z = F[:, :, :3, 2]
        o = F[:, :, :3, 3]
        Jv = cross(z, T[:, None, :3, 3] - o)
        Jv[:, PRISMATIC] = z[:, PRISMATIC]
        Jw = z.copy()
        Jw[:, PRISMATIC] = 0.0
        return T, np.concatenate([np.transpose(Jv, (0, 2, 1)), np.transpose(Jw, (0, 2, 1))], axis=1)

    def capsule_point_jacobian(self, F: Array, a: Array, b: Array, s: Array, capsule: Array) -> Array:
        """Jacobians (K, 3, 6) of the points at fraction s along capsules (K,) with ends a, b (K, 3)."""
        cap = np.asarray(capsule)
        Ja = self.point_jacobian(F, a, np.array(END_A_LINK)[cap])
        Jb = self.point_jacobian(F, b, np.array(END_B_LINK)[cap])
        return (1.0 - s)[:, None, None] * Ja + s[:, None, None] * Jb
