import numpy as np
import pytest

from autonomy import geometry as g


def random_pose(rng):
    return g.make(g.exp_so3(rng.normal(size=3)), rng.normal(size=3))


def test_invert_gives_identity():
    rng = np.random.default_rng(0)
    for _ in range(20):
        T = random_pose(rng)
        assert np.allclose(T @ g.invert(T), np.eye(4), atol=1e-12)


def test_log_inverts_exp_up_to_pi():
    rng = np.random.default_rng(1)
    for angle in [1e-9, 1e-5, 0.3, 2.0, np.pi - 1e-3, np.pi - 1e-6]:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        w = g.log_so3(g.exp_so3(axis * angle))
        assert np.allclose(g.exp_so3(w), g.exp_so3(axis * angle), atol=1e-8)
        assert abs(np.linalg.norm(w) - angle) < 1e-6


def test_interp_endpoints_and_midpoint():
    rng = np.random.default_rng(2)
    T0, T1 = random_pose(rng), random_pose(rng)
    assert np.allclose(g.interp(T0, T1, 0.0), T0, atol=1e-10)
    assert np.allclose(g.interp(T0, T1, 1.0), T1, atol=1e-10)
    mid = g.interp(T0, T1, 0.5)
    assert np.allclose(mid[:3, 3], 0.5 * (T0[:3, 3] + T1[:3, 3]))
    _, a0 = g.pose_error(T0, mid)
    _, a1 = g.pose_error(mid, T1)
    assert a0 == pytest.approx(a1, abs=1e-9)


def test_quaternion_matches_rotation():
    rng = np.random.default_rng(3)
    for _ in range(20):
        R = g.exp_so3(rng.normal(size=3))
        w, x, y, z = g.quat_wxyz(R)
        Rq = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        assert np.allclose(R, Rq, atol=1e-10)


def test_cross3_gives_numpys_cross_to_the_last_bit():
    """The hot paths' cross product (render, Jacobian) equals np.cross exactly, for one vector
    against one and one against many, over magnitudes from 1e-5 to 1e3."""
    from autonomy.geometry import cross3

    rng = np.random.default_rng(4)
    for n in (None, 1, 9):
        for _ in range(300):
            a = rng.normal(size=3 if n is None else (1, 3)) * 10 ** rng.uniform(-5, 3)
            b = rng.normal(size=3 if n is None else (n, 3)) * 10 ** rng.uniform(-5, 3)
            assert np.array_equal(cross3(a, b), np.cross(a, b))
