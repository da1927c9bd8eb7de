"""Time-optimal timing of a piecewise-linear joint path under velocity, acceleration and tip-speed limits.

The path is followed exactly; its progress sigma is the arc length in a weighted joint metric
(insertion metres count 5x, so 1 unit is about 1 rad or 0.2 m). On each segment the joint
velocity is ``d * sigma_dot`` with d the segment's unit direction; the limits become bounds on
sigma_dot and sigma_ddot, and a forward-backward pass over the waypoints gives the fastest
trapezoidal profile. At an interior waypoint the direction changes instantly, so the speed
there is bounded by what the acceleration limit allows within the servo's corner-blend time.
Used by the simulated servo and for the motion lower bound of a trial.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autonomy.geometry import Array

METRIC = np.array([1.0, 1.0, 5.0, 1.0, 1.0, 1.0])


def _metric(n: int) -> Array:
    """The joint metric for a vector of n joints: one arm's (6), or several arms' stacked."""
    if n % 6:
        raise ValueError(f"a joint vector has 6 entries per arm, got {n}")
    return np.tile(METRIC, n // 6)


TipGain = Callable[[Array, Array], float]
"""tip_gain(q, d): tip speed [m/s] per unit sigma_dot when moving along direction d at q."""


@dataclass(frozen=True)
class Segment:
    q0: Array
    direction: Array  # unit in METRIC; joint velocity = direction * sigma_dot
    length: float
    t0: float
    v_in: float
    v_peak: float
    v_out: float
    accel: float
    t_acc: float
    t_cruise: float
    t_dec: float

    @property
    def duration(self) -> float:
        return self.t_acc + self.t_cruise + self.t_dec

    def progress(self, tau: float) -> tuple[float, float]:
        """Arc length and sigma_dot at time tau since the segment start."""
        a = self.accel
        if tau <= self.t_acc:
            return self.v_in * tau + 0.5 * a * tau**2, self.v_in + a * tau
        s_acc = self.v_in * self.t_acc + 0.5 * a * self.t_acc**2
        tau -= self.t_acc
        if tau <= self.t_cruise:
            return s_acc + self.v_peak * tau, self.v_peak
        tau = min(tau - self.t_cruise, self.t_dec)
        s = s_acc + self.v_peak * self.t_cruise + self.v_peak * tau - 0.5 * a * tau**2
        return min(s, self.length), self.v_peak - a * tau


@dataclass(frozen=True)
class JointTrajectory:
    """A timed joint path starting at time 0; ``sample(t)`` gives (q, qdot)."""

    segments: tuple[Segment, ...]
    q_end: Array

    @property
    def duration(self) -> float:
        if not self.segments:
            return 0.0
        last = self.segments[-1]
        return last.t0 + last.duration

    def sample(self, t: float) -> tuple[Array, Array]:
        if not self.segments or t >= self.duration:
            return self.q_end.copy(), np.zeros_like(self.q_end)
        t = max(t, 0.0)
        for seg in self.segments:
            if t < seg.t0 + seg.duration:
                s, v = seg.progress(t - seg.t0)
                return seg.q0 + seg.direction * s, seg.direction * v
        return self.q_end.copy(), np.zeros_like(self.q_end)


def _profile(length: float, v_in: float, v_out: float, v_max: float, a: float) -> tuple[float, float, float, float]:
    """Peak speed and accel/cruise/decel times of the fastest trapezoid over a segment."""
    v_peak = min(v_max, np.sqrt(max((2 * a * length + v_in**2 + v_out**2) / 2.0, 0.0)))
    v_peak = max(v_peak, v_in, v_out)
    t_acc = (v_peak - v_in) / a
    t_dec = (v_peak - v_out) / a
    l_acc = (v_peak**2 - v_in**2) / (2 * a)
    l_dec = (v_peak**2 - v_out**2) / (2 * a)
    l_cruise = max(length - l_acc - l_dec, 0.0)
    t_cruise = l_cruise / v_peak if v_peak > 0 else 0.0
    return v_peak, t_acc, t_cruise, t_dec


def corner_speed(d_prev: Array, d_next: Array, accel_max: Array, corner_blend_s: float) -> float:
    """Largest speed [sigma/s] at which the path may turn from d_prev to d_next (unit directions)."""
    jump = np.abs(np.asarray(d_next) - np.asarray(d_prev))
    nz = jump > 1e-12
    if not nz.any():
        return float("inf")
    return float(np.min(np.asarray(accel_max)[nz] * corner_blend_s / jump[nz]))


def unit_direction(dq: Array) -> Array:
    """dq scaled to unit length in METRIC (zero stays zero)."""
    n = float(np.linalg.norm(np.asarray(dq) * _metric(len(dq))))
    return np.zeros_like(dq) if n < 1e-15 else np.asarray(dq) / n


def time_parameterize(
    waypoints: Array,
    velocity_max: Array,
    accel_max: Array,
    tip_speed_max: float,
    tip_gain: TipGain,
    corner_blend_s: float,
    v_start: float = 0.0,
) -> JointTrajectory:
    """Fastest timing of the path through ``waypoints`` (N, 6), starting at speed v_start, ending at rest.

    Several arms stacked ((N, 12) waypoints with limits tiled) are timed as one path: every arm
    reaches each waypoint at the same instant and moves linearly between them in step with the
    others, which is what a centralized plan assumes.
    """
    P = np.atleast_2d(np.asarray(waypoints, dtype=float))
    metric = _metric(P.shape[1])
    vmax = np.asarray(velocity_max, dtype=float)
    amax = np.asarray(accel_max, dtype=float)
    keep = [P[0]]
    for q in P[1:]:
        if np.linalg.norm((q - keep[-1]) * metric) > 1e-12:
            keep.append(q)
    P = np.array(keep)
    if len(P) < 2:
        return JointTrajectory((), P[-1].copy())
    dirs, lengths, seg_v, seg_a = [], [], [], []
    for q0, q1 in zip(P[:-1], P[1:]):
        dq = q1 - q0
        L = float(np.linalg.norm(dq * metric))
        d = dq / L
        ad = np.abs(d)
        nz = ad > 1e-15
        v = float(np.min(vmax[nz] / ad[nz]))
        gain = max(tip_gain(q0, d), tip_gain(q1, d), tip_gain(0.5 * (q0 + q1), d))
        if gain > 1e-12:
            v = min(v, tip_speed_max / gain)
        dirs.append(d)
        lengths.append(L)
        seg_v.append(v)
        seg_a.append(float(np.min(amax[nz] / ad[nz])))
    n = len(dirs)
    node = np.zeros(n + 1)
    node[0] = min(v_start, seg_v[0])
    for k in range(1, n):
        node[k] = min(corner_speed(dirs[k - 1], dirs[k], amax, corner_blend_s), seg_v[k - 1], seg_v[k])
    node[n] = 0.0
    for k in range(n - 1, -1, -1):  # backward: be able to slow down in time
        node[k] = min(node[k], np.sqrt(node[k + 1] ** 2 + 2 * seg_a[k] * lengths[k]))
    for k in range(n):  # forward: be able to speed up in time
        node[k + 1] = min(node[k + 1], np.sqrt(node[k] ** 2 + 2 * seg_a[k] * lengths[k]))
    segments = []
    t = 0.0
    for k in range(n):
        v_peak, ta, tc, td = _profile(lengths[k], node[k], node[k + 1], seg_v[k], seg_a[k])
        seg = Segment(P[k].copy(), dirs[k], lengths[k], t, node[k], v_peak, node[k + 1], seg_a[k], ta, tc, td)
        segments.append(seg)
        t += seg.duration
    return JointTrajectory(tuple(segments), P[-1].copy())
