import numpy as np
import pytest

from autonomy.kinematics import jacobian
from autonomy.trajectory import METRIC, time_parameterize

VMAX = np.array([3.0, 3.0, 0.15, 3.0, 3.0, 3.0])
AMAX = np.array([1.0, 1.0, 0.2, 1.0, 1.0, 1.0])


def tip_gain(q, d):
    return float(np.linalg.norm(jacobian(q, "left")[:3] @ d))


def sampled(traj, dt=1e-3):
    ts = np.arange(0.0, traj.duration + dt, dt)
    Q = np.array([traj.sample(t)[0] for t in ts])
    V = np.array([traj.sample(t)[1] for t in ts])
    return ts, Q, V


def test_single_move_from_rest_to_rest_is_the_closed_form_trapezoid():
    q0 = np.array([0.5, 1.5, 0.35, 0.0, 0.0, 0.0])
    q1 = q0 + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0])
    traj = time_parameterize(np.array([q0, q1]), VMAX, AMAX, 10.0, lambda q, d: 0.0, 0.05)
    # 0.4 rad at 1 rad/s^2, never reaching 3 rad/s: a triangle of 2*sqrt(0.4/1) s.
    assert traj.duration == pytest.approx(2 * np.sqrt(0.4), rel=1e-9)
    assert np.allclose(traj.sample(traj.duration)[0], q1)
    assert np.allclose(traj.sample(traj.duration / 2)[0], 0.5 * (q0 + q1))


def test_limits_hold_along_a_multi_waypoint_path():
    rng = np.random.default_rng(0)
    q = np.array([0.6, 1.4, 0.33, 0.2, 0.1, 0.0])
    path = [q]
    for _ in range(8):
        q = q + rng.normal(0, 0.03, 6) * np.array([1, 1, 0.05, 1, 1, 1])
        path.append(q)
    cap = 0.02
    traj = time_parameterize(np.array(path), VMAX, AMAX, cap, tip_gain, 0.05)
    ts, Q, V = sampled(traj)
    assert np.allclose(Q[-1], path[-1]) and np.allclose(V[-1], 0.0)
    assert (np.abs(V) <= VMAX * (1 + 1e-9)).all()
    # Finite-difference velocity agrees with the reported one (away from the corner jumps).
    assert np.percentile(np.abs(np.diff(Q, axis=0) / 1e-3 - V[:-1]), 99) < 0.002
    # Tip speed under the cap.
    speeds = [np.linalg.norm(jacobian(qq, "left")[:3] @ vv) for qq, vv in zip(Q, V)]
    assert max(speeds) <= cap * 1.02
    # Acceleration within limits except the bounded jumps at waypoints (corner blend).
    A = np.diff(V, axis=0) / 1e-3
    assert (np.abs(A) <= AMAX * (1 + 1e-6) + 1e-9).mean() > 0.97
    # Every waypoint is visited.
    for w in path:
        assert np.min(np.linalg.norm((Q - w) * METRIC, axis=1)) < 1e-3


def test_zero_length_path_has_no_duration():
    q = np.zeros(6)
    traj = time_parameterize(np.array([q, q]), VMAX, AMAX, 0.05, tip_gain, 0.05)
    assert traj.duration == 0.0 and np.allclose(traj.sample(1.0)[0], q)
