import numpy as np
import pytest

from autonomy.config import RigConfig
from autonomy.geometry import invert
from autonomy.kinematics import (
    ARMS,
    LW,
    JointLimits,
    capsules,
    fk,
    frames,
    ik,
    jacobian,
    reach_grasp,
)
from autonomy.scene import nominal_mount

LIMITS = JointLimits()


def random_q(rng, limits=LIMITS):
    q = rng.uniform(limits.lo(), limits.hi())
    # Keep the wrist clear of the remote centre, where IK is singular (the software's -2 case).
    while abs(q[2] - 0.47) < LW + 0.002:
        q[2] = rng.uniform(limits.lo()[2], limits.hi()[2])
    return q


@pytest.mark.parametrize("arm", ARMS)
def test_fk_ik_round_trip_over_the_joint_limits(arm):
    rng = np.random.default_rng(10)
    for _ in range(500):
        q = random_q(rng)
        T = fk(q, arm)
        res = ik(T, arm, q_seed=q)
        assert res.ok, res.reason
        assert np.linalg.norm(fk(res.q, arm)[:3, 3] - T[:3, 3]) <= 1e-9
        assert np.allclose(fk(res.q, arm)[:3, :3], T[:3, :3], atol=1e-9)
        assert LIMITS.contains(res.q)
        assert np.allclose(res.q, q, atol=1e-7)


@pytest.mark.parametrize("arm", ARMS)
def test_shaft_passes_through_the_remote_centre(arm):
    rng = np.random.default_rng(11)
    for _ in range(200):
        Fs = frames(random_q(rng), arm)
        shaft_point, wrist = Fs[2][:3, 3], Fs[4][:3, 3]
        axis = Fs[2][:3, 2]
        # The RCM (origin) lies on the line through frame 3 along the shaft axis z3,
        # and the wrist lies on that line too.
        for p in (shaft_point, wrist):
            assert np.linalg.norm(np.cross(axis, p)) < 1e-12


@pytest.mark.parametrize("arm", ARMS)
def test_jacobian_matches_finite_differences(arm):
    rng = np.random.default_rng(12)
    for _ in range(30):
        q = random_q(rng)
        J = jacobian(q, arm)
        T0 = fk(q, arm)
        h = 1e-7
        for i in range(6):
            dq = np.zeros(6)
            dq[i] = h
            Tp, Tm = fk(q + dq, arm), fk(q - dq, arm)
            v = (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
            dR = (Tp[:3, :3] - Tm[:3, :3]) / (2 * h) @ T0[:3, :3].T
            w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
            assert np.allclose(J[:3, i], v, atol=1e-6)
            assert np.allclose(J[3:, i], w, atol=1e-6)


def test_unreachable_pose_is_reported_not_solved():
    T = fk(np.array([0.7, 1.4, 0.3, 0.2, 0.3, 0.1]), "left")
    far = T.copy()
    far[:3, 3] *= 4.0  # same orientation, beyond the insertion travel
    res = ik(far, "left")
    assert not res.ok
    assert "reachable" in res.reason or "limits" in res.reason


def test_pose_outside_joint_limits_names_the_joint():
    q = np.array([np.deg2rad(100.0), np.deg2rad(90.0), 0.35, 0.0, 0.0, 0.0])  # shoulder past 90 deg
    res = ik(fk(q, "left"), "left", q_seed=q)
    if res.ok:  # another branch may reach the pose legally; it must then be within limits
        assert LIMITS.contains(res.q)
    else:
        assert "outside joint limits" in res.reason


def test_joint_limit_violations_are_listed():
    q = np.array([0.5, 0.1, 0.3, 0.0, 2.0, 0.0])
    bad = LIMITS.violations(q)
    assert any(v.startswith("elbow") for v in bad) and any(v.startswith("wrist") for v in bad)


@pytest.mark.parametrize("arm", ARMS)
def test_both_arms_reach_the_whole_fragment_area_and_the_receptacle(arm):
    """The mount design: every grasp position at any jaw angle, and the drop zone, within limits."""
    T_world_rcm = nominal_mount(RigConfig(), arm)
    for x in np.linspace(-0.06, 0.06, 5):
        for y in np.linspace(0.005, 0.06, 4):
            for jaw in np.linspace(0, np.pi, 6, endpoint=False):
                assert reach_grasp(arm, T_world_rcm, x, y, jaw, tip_z=0.002) is not None, (x, y, jaw)
    for x in (-0.03, 0.0, 0.03):
        for y in (-0.065, -0.035):
            assert reach_grasp(arm, T_world_rcm, x, y, 0.0, tip_z=0.04) is not None


def test_arms_are_mirror_images():
    rig = RigConfig()
    L, R = nominal_mount(rig, "left"), nominal_mount(rig, "right")
    assert np.allclose(R[:3, 3], L[:3, 3] * [-1, 1, 1])
    assert abs(np.linalg.det(R[:3, :3]) - 1.0) < 1e-12
    rng = np.random.default_rng(13)
    for _ in range(10):
        q = random_q(rng)
        # The shoulder-elbow-insertion chain is mirrored exactly: same joints, mirrored wrist point.
        wl = (L @ frames(q, "left")[4])[:3, 3]
        wr = (R @ frames(q, "right")[4])[:3, 3]
        assert np.allclose(wr, wl * [-1, 1, 1], atol=1e-12)


def test_capsules_follow_the_links():
    q = np.array([0.7, 1.4, 0.3, 0.2, 0.3, 0.1])
    T = nominal_mount(RigConfig(), "left")
    caps = {c.name: c for c in capsules(T, q, "left", grasp=0.5)}
    Fs = frames(q, "left")
    assert np.allclose(caps["left.shaft"].b, (T @ Fs[4])[:3, 3])
    assert np.allclose(caps["left.wrist"].b, (T @ Fs[5])[:3, 3])
    assert caps["left.shaft"].radius == pytest.approx(0.004)
    jaw_gap = np.linalg.norm(caps["left.jaw1"].b - caps["left.jaw2"].b)
    assert jaw_gap == pytest.approx(2 * 0.010 * np.sin(0.25), rel=1e-9)
    assert np.allclose(invert(T) @ T, np.eye(4))


@pytest.mark.parametrize("arm", ARMS)
def test_the_frames_are_the_dh_links_multiplied_out_one_at_a_time(arm):
    """``frames`` fills in all six links at once; every frame must be the product of the modified
    DH links RotX(alpha) TransX(a) RotZ(theta) TransZ(d), taken one at a time, to the last bit
    (trials replay exactly), signs of zeros included."""
    from autonomy.kinematics import _A, _ALPHA, _JOINT_TO_THETA, _THETA3, D4

    def link(alpha, a, theta, d):
        ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
        return np.array(
            [[ct, -st, 0.0, a], [st * ca, ct * ca, -sa, -sa * d], [st * sa, ct * sa, ca, ca * d], [0, 0, 0, 1.0]]
        )

    rng = np.random.default_rng(4)
    for _ in range(300):
        q = random_q(rng)
        th = q + _JOINT_TO_THETA[arm]
        thetas, ds = [th[0], th[1], _THETA3[arm], th[3], th[4], th[5]], [0.0, 0.0, th[2], D4, 0.0, 0.0]
        T = np.eye(4)
        for i, F in enumerate(frames(q, arm)):
            T = T @ link(_ALPHA[arm][i], _A[i], thetas[i], ds[i])
            assert np.array_equal(F, T) and np.array_equal(np.signbit(F), np.signbit(T))
