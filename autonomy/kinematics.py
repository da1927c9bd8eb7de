"""Raven II arm kinematics: forward and inverse kinematics, Jacobian, joint limits, link capsules.

The model is the modified Denavit-Hartenberg chain of the Raven II control software
(King et al., "Kinematic analysis of the Raven-II research surgical robot platform", UW EE
TR 2012-0006): link twist angles 75 deg and 52 deg, tool offset d4 = -0.47 m, wrist-to-jaw
length Lw = 0.013 m. Frame 0 sits at the remote centre of motion (the port); the tool shaft
is the z axis of frame 3 and always passes through it. The left and right arms are mirror
images (different twist signs and zero offsets).

Joint vector q (6,), in the software's joint convention:
``shoulder [rad], elbow [rad], insertion [m], tool_roll [rad], wrist [rad], jaw_yaw [rad]``.
The grasp opening (angle between the jaw fingers) is a separate scalar. The gripper frame is
the software's end-effector frame 6: origin on the jaw axis, x along the jaws, z along the
jaw rotation axis (the marks on the fingers face +z).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from autonomy.geometry import Array, cross3, invert, log_so3, make, rot_y

ArmSide = Literal["left", "right"]
ARMS: tuple[ArmSide, ArmSide] = ("left", "right")
JOINT_NAMES = ("shoulder", "elbow", "insertion", "tool_roll", "wrist", "jaw_yaw")

LA12 = np.deg2rad(75.0)
LA23 = np.deg2rad(52.0)
D4 = -0.47  # m, tool offset along the shaft
LW = 0.013  # m, wrist axis to jaw axis

# Modified DH table per arm: alpha_{i-1}, a_{i-1}, d_i (d3 variable), theta_i (theta3 fixed).
_ALPHA = {
    "left": np.array([0.0, LA12, np.pi - LA23, 0.0, np.pi / 2, np.pi / 2]),
    "right": np.array([np.pi, LA12, LA23, 0.0, np.pi / 2, np.pi / 2]),
}
_A = np.array([0.0, 0.0, 0.0, 0.0, 0.0, LW])
_THETA3 = {"left": np.pi / 2, "right": -np.pi / 2}
# Offsets added to joint values to obtain DH thetas (deg): shoulder, elbow, -, roll, wrist, jaw.
_JOINT_TO_THETA = {
    "left": np.deg2rad([205.0, 180.0, 0.0, 0.0, -90.0, 0.0]),
    "right": np.deg2rad([25.0, 0.0, 0.0, 0.0, -90.0, 0.0]),
}

# Link geometry (m): 8 mm tool shafts, a wrist link, jaws about 10 mm long.
SHAFT_RADIUS = 0.004
SHAFT_BEYOND_RCM = 0.03  # length of shaft modelled above the port
WRIST_RADIUS = 0.0025
JAW_LENGTH = 0.010
JAW_RADIUS = 0.0013
JAW_WIDTH = 0.0026  # finger width along the jaw axis z6
MARK_TILT = 0.6  # rad: jaw tilt from vertical that turns the marks (+z6 face) to the cameras
GRASP_OPEN = np.deg2rad(80.0)  # rad: the jaws' opening before a grasp

# Fiducial marks (the paper's coloured dots): two per finger on its +z6 face, one colour per
# finger. Finger 0 opens towards -y6, finger 1 towards +y6.
MARK_RADIUS = 0.0009  # m
MARK_POSITIONS = (0.0045, 0.0085)  # m along each finger from the jaw axis
MARK_COLOUR_NAMES: dict[tuple[ArmSide, int], str] = {
    ("left", 0): "green",
    ("left", 1): "blue",
    ("right", 0): "yellow",
    ("right", 1): "cyan",
}


@dataclass(frozen=True)
class JointLimits:
    """Joint limits of the Raven II software (rad, insertion in m); grasp opening in rad."""

    lower: tuple[float, ...] = (
        0.0,
        np.deg2rad(45.0),
        0.23,
        np.deg2rad(-182.0),
        np.deg2rad(-75.0),
        np.deg2rad(-89.0),
    )
    upper: tuple[float, ...] = (
        np.deg2rad(90.0),
        np.deg2rad(135.0),
        0.56,
        np.deg2rad(182.0),
        np.deg2rad(75.0),
        np.deg2rad(89.0),
    )
    grasp_max: float = np.deg2rad(89.0)

    def lo(self) -> Array:
        return np.asarray(self.lower, dtype=float)

    def hi(self) -> Array:
        return np.asarray(self.upper, dtype=float)

    def shrunk(self, margin: Array | tuple[float, ...]) -> JointLimits:
        """These limits moved inwards by ``margin`` per joint (rad; insertion m)."""
        m = np.asarray(margin, dtype=float)
        return replace(self, lower=tuple(self.lo() + m), upper=tuple(self.hi() - m))

    def violations(self, q: Array, tol: float = 1e-9) -> list[str]:
        """Human-readable list of the joints of q outside the limits (empty when within)."""
        out = []
        for name, v, lo, hi in zip(JOINT_NAMES, q, self.lower, self.upper):
            if v < lo - tol or v > hi + tol:
                out.append(f"{name}={v:.4f} outside [{lo:.4f}, {hi:.4f}]")
        return out

    def contains(self, q: Array, tol: float = 1e-9) -> bool:
        v = np.asarray(q, dtype=float)
        return bool(np.all(v >= np.asarray(self.lower) - tol) and np.all(v <= np.asarray(self.upper) + tol))


@dataclass(frozen=True)
class Capsule:
    """A segment a-b [m, world frame] swept by a sphere of radius [m]; name says which link."""

    name: str
    a: Array = field(repr=False)
    b: Array = field(repr=False)
    radius: float


def _link_constants(alpha: Array) -> tuple[Array, Array, Array]:
    """An arm's six link transforms with what the joints leave unchanged filled in (6, 4, 4), and
    (cos, sin) and (-sin, cos) of each alpha_{i-1} (6, 2): what ``frames`` fills in around them."""
    ca = np.array([np.cos(a) for a in alpha])
    sa = np.array([np.sin(a) for a in alpha])
    links = np.zeros((6, 4, 4))
    links[:, 0, 3] = _A
    links[:, 1, 2] = -sa
    links[:, 2, 2] = ca
    links[:, 3, 3] = 1.0
    return links, np.stack((ca, sa), axis=1), np.stack((-sa, ca), axis=1)


_LINKS = {arm: _link_constants(alpha) for arm, alpha in _ALPHA.items()}
_D = np.array([0.0, 0.0, 0.0, D4, 0.0, 0.0])  # d_i, but d3 (the insertion)
_EYE = np.eye(4)


def dh_thetas(q: Array, arm: ArmSide) -> Array:
    """DH joint thetas (theta1, theta2, d3, theta4, theta5, theta6) from joint values."""
    return np.asarray(q, dtype=float) + _JOINT_TO_THETA[arm]


def frames(q: Array, arm: ArmSide) -> list[Array]:
    """T_rcm_i for i = 1..6 (frame 0 is the RCM frame of the arm's base).

    Each link is T_{i-1,i} = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i) (modified
    DH), all six filled in at once; the products are taken one by one from the identity, so that
    every value is the same to the last bit as multiplying the links out one at a time (this runs
    tens of thousands of times a trial, and trials replay exactly)."""
    th = dh_thetas(q, arm)
    d = _D.copy()
    d[2] = th[2]
    th[2] = _THETA3[arm]
    ct, st = np.cos(th), np.sin(th)
    template, cs, ms = _LINKS[arm]
    links = template.copy()
    links[:, 0, 0] = ct
    links[:, 0, 1] = -st
    links[:, 1:3, 0] = st[:, None] * cs
    links[:, 1:3, 1] = ct[:, None] * cs
    links[:, 1:3, 3] = d[:, None] * ms
    out = []
    T = _EYE
    for i in range(6):
        T = T @ links[i]
        out.append(T)
    return out


def fk(q: Array, arm: ArmSide) -> Array:
    """T_rcm_gripper: gripper (frame 6) pose in the arm's RCM frame."""
    return frames(q, arm)[-1]


def jacobian(q: Array, arm: ArmSide) -> Array:
    """Geometric Jacobian (6x6) of the gripper origin in the RCM frame: [v; w] = J @ dq.

    Rows 0-2: linear velocity [m/s]; rows 3-5: angular velocity [rad/s]. Joint 3
    (insertion) is prismatic along z of frame 3; the others rotate about their frame's z.
    """
    Fs = frames(q, arm)
    p = Fs[-1][:3, 3]
    J = np.zeros((6, 6))
    # Joint i acts about the z axis of frame i (frames list index i-1).
    for i, T in enumerate(Fs):
        z = T[:3, 2]
        if i == 2:
            J[:3, i] = z
        else:
            J[:3, i] = cross3(z, p - T[:3, 3])
            J[3:, i] = z
    return J


@dataclass(frozen=True)
class IKResult:
    """Outcome of inverse kinematics: a joint vector, or None with the reason it failed."""

    q: Array | None
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.q is not None


def _wrap(a: Array) -> Array:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def ik_candidates(T_rcm_gripper: Array, arm: ArmSide) -> list[Array]:
    """All analytic IK solutions (joint values, unchecked against limits) for a gripper pose.

    The wrist point lies Lw behind the jaw axis, in the direction whose projection on the
    gripper's x-y plane points at the RCM (the shaft, wrist and jaw links are coplanar), so it
    has two candidates; each gives two insertion signs and two elbow branches.
    """
    T = np.asarray(T_rcm_gripper, dtype=float)
    rcm_in_6 = invert(T)[:3, 3]
    proj = np.array([rcm_in_6[0], rcm_in_6[1], 0.0])
    n = np.linalg.norm(proj)
    if n < 1e-12:
        return []
    proj /= n
    alpha = _ALPHA[arm]
    sa1, ca1 = np.sin(alpha[1]), np.cos(alpha[1])
    sa2, ca2 = np.sin(alpha[2]), np.cos(alpha[2])
    flip = make() if alpha[0] == 0.0 else make(np.diag([1.0, -1.0, -1.0]))
    out: list[Array] = []
    for sign_w in (1.0, -1.0):
        p5 = (T @ np.append(sign_w * LW * proj, 1.0))[:3]
        r = np.linalg.norm(p5)
        if r <= 1e-9:
            continue
        for sign_d in (-1.0, 1.0):
            d3 = -D4 + sign_d * r  # d3 + D4 = +-r
            u = (flip[:3, :3].T @ p5) / (d3 + D4)  # shaft direction before the base flip
            # u = Rz(t1) Rx(a1) Rz(t2) Rx(a2) e_z; its z component depends on t2 only.
            c2 = (ca1 * ca2 - u[2]) / (sa1 * sa2)
            if abs(c2) > 1.0 + 1e-10:
                continue
            c2 = float(np.clip(c2, -1.0, 1.0))
            for t2 in (np.arccos(c2), -np.arccos(c2)):
                wx = sa2 * np.sin(t2)
                wy = -ca1 * sa2 * np.cos(t2) - sa1 * ca2
                t1 = np.arctan2(u[1], u[0]) - np.arctan2(wy, wx)
                th = np.array([t1, t2, d3, 0.0, 0.0, 0.0])
                Fs_q = th - _JOINT_TO_THETA[arm]
                T03 = frames(Fs_q, arm)[2]
                T36 = invert(T03) @ T
                c5 = -T36[2, 2]
                s5 = (T36[2, 3] - D4) / LW
                t5 = np.arctan2(s5, c5)
                if abs(c5) > 1e-6:
                    t4 = np.arctan2(T36[1, 3] / (LW * c5), T36[0, 3] / (LW * c5))
                else:
                    t4 = np.arctan2(T36[1, 2] / s5, T36[0, 2] / s5)
                th[3], th[4] = t4, t5
                T05 = frames(th - _JOINT_TO_THETA[arm], arm)[4]
                T56 = invert(T05) @ T
                # T56 = RotX(90) TransX(Lw) RotZ(t6): row 0 and row 2 give cos/sin of t6.
                t6 = np.arctan2(T56[2, 0], T56[0, 0])
                th[5] = t6
                qj = th - _JOINT_TO_THETA[arm]
                qj[[0, 1, 4, 5]] = _wrap(qj[[0, 1, 4, 5]])
                qj[3] = _wrap(qj[3])
                out.append(qj)
    return out


def ik(
    T_rcm_gripper: Array,
    arm: ArmSide,
    limits: JointLimits | None = None,
    q_seed: Array | None = None,
    tol: float = 1e-7,
) -> IKResult:
    """Joint values reaching a gripper pose in the RCM frame within the joint limits.

    Among valid solutions the one nearest q_seed (or the first) is returned. Tool roll may be
    shifted by 2*pi to stay near the seed, since its range exceeds a full turn. A pose that no
    solution reaches, or reaches only outside the limits, fails with the reason.
    """
    limits = limits or JointLimits()
    cands = ik_candidates(T_rcm_gripper, arm)
    if not cands:
        return IKResult(None, "pose is at the remote-centre singularity")
    reached = []
    for qc in cands:
        Tq = fk(qc, arm)
        if np.linalg.norm(Tq[:3, 3] - T_rcm_gripper[:3, 3]) < tol and np.allclose(
            Tq[:3, :3], T_rcm_gripper[:3, :3], atol=1e-6
        ):
            reached.append(qc)
    if not reached:
        return IKResult(None, "pose is not reachable by the arm's geometry")
    valid: list[Array] = []
    for qc in reached:
        variants = [qc]
        for k in (-1, 1):
            v = qc.copy()
            v[3] += 2 * np.pi * k
            variants.append(v)
        valid.extend(v for v in variants if limits.contains(v))
    if not valid:
        worst = min(reached, key=lambda v: len(limits.violations(v)))
        return IKResult(None, "outside joint limits: " + "; ".join(limits.violations(worst)))
    if q_seed is None:
        return IKResult(valid[0])
    seed = np.asarray(q_seed, dtype=float)
    w = np.array([1.0, 1.0, 10.0, 1.0, 1.0, 1.0])
    return IKResult(min(valid, key=lambda v: float(np.sum((w * (v - seed)) ** 2))))


def jaw_directions(T_gripper: Array, jaw_yaw_offsets: tuple[float, float]) -> tuple[Array, Array]:
    """Unit directions of the two fingers in the gripper's frame parent, given finger angles."""
    R = T_gripper[:3, :3]
    dirs = []
    for a in jaw_yaw_offsets:
        dirs.append(R @ np.array([np.cos(a), np.sin(a), 0.0]))
    return dirs[0], dirs[1]


def finger_angles(grasp: float) -> tuple[float, float]:
    """Finger angles about z6 relative to the jaw centre line for an opening angle [rad]."""
    return (-0.5 * grasp, 0.5 * grasp)


def tip_positions(path: Array, arm: ArmSide, T_world_rcm: Array) -> Array:
    """World positions (N, 3) of the tip at each waypoint of a joint path (N, 6) [m]."""
    return np.array([(T_world_rcm @ fk(q, arm))[:3, 3] for q in np.atleast_2d(path)])


def capsules(T_world_rcm: Array, q: Array, arm: ArmSide, grasp: float, Fs: list[Array] | None = None) -> list[Capsule]:
    """Link capsules in the world frame: shaft, wrist link and the two jaw fingers (``Fs``: the
    arm's ``frames(q, arm)``, when the caller has them already)."""
    Fs = frames(q, arm) if Fs is None else Fs
    T5 = T_world_rcm @ Fs[4]
    T6 = T_world_rcm @ Fs[5]
    rcm = T_world_rcm[:3, 3]
    wrist = T5[:3, 3]
    shaft_dir = wrist - rcm
    shaft_dir /= np.linalg.norm(shaft_dir)
    jaw = T6[:3, 3]
    caps = [
        Capsule(f"{arm}.shaft", rcm - SHAFT_BEYOND_RCM * shaft_dir, wrist, SHAFT_RADIUS),
        Capsule(f"{arm}.wrist", wrist, jaw, WRIST_RADIUS),
    ]
    d1, d2 = jaw_directions(T6, finger_angles(grasp))
    caps.append(Capsule(f"{arm}.jaw1", jaw, jaw + JAW_LENGTH * d1, JAW_RADIUS))
    caps.append(Capsule(f"{arm}.jaw2", jaw, jaw + JAW_LENGTH * d2, JAW_RADIUS))
    return caps


def grasp_orientation(jaw_angle: float, tilt: float = MARK_TILT) -> Array:
    """A gripper orientation with the jaws pointing down, closing along the horizontal direction at
    jaw_angle [rad] about world z, tilted by ``tilt`` [rad] about the closing line so that the
    marks (on the +z face of the fingers) turn up towards the cameras."""
    y = np.array([np.cos(jaw_angle), np.sin(jaw_angle), 0.0])
    x = np.array([0.0, 0.0, -1.0])
    z = np.cross(x, y)
    return np.column_stack([x, y, z]) @ rot_y(-tilt)


def grasp_pose(
    x: float, y: float, jaw_angle: float, tip_z: float, tilt: float = MARK_TILT, opening: float = GRASP_OPEN
) -> Array:
    """T_world_gripper centring the jaws over (x, y) [m] with the open finger tips at height tip_z.

    "Centring" puts the middle of the jaw centre line (half the jaw length from the jaw axis)
    over (x, y). The jaws point down, tilted by ``tilt`` so the marks face the cameras, and
    close along the horizontal direction at jaw_angle [rad]; tip_z is the height of the finger
    centre lines' ends at the given opening (subtract JAW_RADIUS for the lowest surface point).
    """
    R = grasp_orientation(jaw_angle, tilt)
    x6 = R[:, 0]
    pivot_z = tip_z - JAW_LENGTH * np.cos(opening / 2) * x6[2]
    pivot = np.array([x, y, pivot_z + x6[2] * JAW_LENGTH / 2]) - x6 * JAW_LENGTH / 2
    return make(R, pivot)


def reach_grasp(
    arm: ArmSide,
    T_world_rcm: Array,
    x: float,
    y: float,
    jaw_angle: float,
    tip_z: float,
    q_seed: Array | None = None,
    limits: JointLimits | None = None,
) -> tuple[Array, Array] | None:
    """(T_world_gripper, q) of a reachable grasp centred on (x, y) closing along jaw_angle, if any.

    Tries the jaw turned by pi (same closing line, fingers swapped) and a few mark-facing tilts.
    """
    for tilt in (MARK_TILT, 0.4, 0.8, 0.25, 1.0):
        for flip in (0.0, np.pi):
            T = grasp_pose(x, y, jaw_angle + flip, tip_z, tilt)
            res = ik(invert(T_world_rcm) @ T, arm, limits, q_seed)
            if res.ok:
                assert res.q is not None
                return T, res.q
    return None


def ik_nearest(
    T_rcm_gripper: Array, arm: ArmSide, q_seed: Array, orientation_weight_m: float = 0.005, iters: int = 8
) -> Array:
    """Joints whose gripper pose is nearest a measured (noisy, maybe unreachable) pose.

    A measured pose rarely satisfies the remote-centre constraint exactly, so the analytic IK
    seeds a damped least-squares refinement of position error plus ``orientation_weight_m``
    metres per radian of orientation error. Limits are not enforced: this reads where the arm
    is, it does not command it.
    """
    cands = ik_candidates(T_rcm_gripper, arm)
    seed = np.asarray(q_seed, dtype=float)
    q = min(cands, key=lambda c: float(np.sum((c - seed) ** 2))) if cands else seed.copy()
    if cands and np.sum((q - seed) ** 2) > 1.0:
        q = seed.copy()
    for _ in range(iters):
        T = fk(q, arm)
        e = np.concatenate(
            [
                T_rcm_gripper[:3, 3] - T[:3, 3],
                orientation_weight_m * (T[:3, :3] @ log_so3(T[:3, :3].T @ T_rcm_gripper[:3, :3])),
            ]
        )
        J = jacobian(q, arm)
        J[3:] *= orientation_weight_m
        dq = np.linalg.solve(J.T @ J + 1e-10 * np.eye(6), J.T @ e)
        q = q + dq
        if np.linalg.norm(dq) < 1e-12:
            break
    return q


def random_grasp(
    arm: ArmSide,
    T_world_rcm: Array,
    rng: np.random.Generator,
    xy_box: tuple[float, float, float, float] = (-0.06, 0.06, -0.06, 0.06),
    tip_z: tuple[float, float] = (0.002, 0.04),
) -> tuple[Array, Array]:
    """A random reachable grasp (T_world_gripper, q) over the box, at any jaw angle."""
    x0, x1, y0, y1 = xy_box
    while True:
        found = reach_grasp(
            arm, T_world_rcm, rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(0, np.pi), rng.uniform(*tip_z)
        )
        if found is not None:
            return found
