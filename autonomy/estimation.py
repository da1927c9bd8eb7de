"""Pose estimation between camera updates: the paper's adjustment matrices, then better.

* :class:`AdjustmentEstimator`: Kehoe et al. 2014, Eq. 1-4 on poses, as printed (or with
  changes in the world frame); :class:`PaperEstimator`, the paper's estimator for a trial, in
  the reading ``estimation.paper_reading`` chooses.
* :class:`JointErrorModel`: an offline calibration of the systematic (cable) error, learned
  from camera observations across the workspace: a Gaussian-process (kernel ridge) model of the
  joint-space error, plus the backlash half-width of each joint.
* :class:`CalibratedEstimator`: the model online, with a Kalman filter on the per-trial joint
  offset and drift, the backlash tracked from the encoder history, and its own uncertainty.

Poses are T_world_gripper (4x4, metres); joints follow ``autonomy.kinematics``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from autonomy.config import PAPER_READINGS
from autonomy.geometry import Array, interp, invert
from autonomy.kinematics import ArmSide, JointLimits, fk, ik_nearest, jacobian


class Estimator(Protocol):
    """What execution needs of a pose estimator (ours or the paper's), for one arm.

    Poses are T_world_gripper [m]; joints are (6,) vectors, encoder (``q_encoder``) or estimated
    true (``q_true``); ``t`` is trial time [s]."""

    arm: ArmSide
    T_world_rcm: Array

    def track(self, q_encoder: Array) -> None:
        """Follow the encoders between detections (no detection this look)."""
        ...

    def observe(self, T_detected: Array, q_encoder: Array, t: float) -> None:
        """Take a detected gripper pose, seen with the arm still at ``q_encoder``."""
        ...

    def estimate(self, q_encoder: Array) -> Array:
        """The believed true T_world_gripper at ``q_encoder``."""
        ...

    def joint_estimate(self, q_encoder: Array) -> Array:
        """The believed true joints at ``q_encoder``."""
        ...

    def command_for(self, q_true: Array, q_seed: Array | None = None, iterations: int = 5) -> Array:
        """The encoder command that should bring the arm to true joints ``q_true``."""
        ...

    def sigma_m(self, q_encoder: Array, t: float) -> float:
        """Predicted tip error at ``q_encoder`` [m] (inf when the estimator cannot tell)."""
        ...

    def reset(self) -> None:
        """Forget what the detections so far taught: the next one sets the estimate (after a
        fault that moved the arm from where the estimate put it)."""
        ...


class AdjustmentEstimator:
    """The paper's adjustment matrices on poses, updated alternately (Kehoe et al. 2014, Eq. 1-4).

    dT_c = T_AL dT_K T_AR (Eq. 1) relates the change of the detected pose between two detections
    to the change of the calculated pose. T_AL is updated first, from the previous T_AR:
    T_AL <- interp(T_AL, dT_c (dT_K T_AR)^-1); then, at the next detection, T_AR from T_AL:
    T_AR <- interp(T_AR, (T_AL dT_K)^-1 dT_c). The paper prints the right update as
    interp(T_AR, (T_AL dT_c)^-1 dT_K), with c and K swapped; solving Eq. 1 for T_AR gives the
    form used here. ``interp`` is lerp of position and slerp of orientation by ``alpha``.

    ``frame``: where a change is expressed. ``tool`` (as printed): dT = T_1^-1 T_2, and the
    estimate T_c,1 T_AL dT_K T_AR (Eq. 2-4). ``world``: dT = T_2 T_1^-1, and the estimate
    T_AL dT_K T_AR T_c,1.
    """

    def __init__(self, alpha: float, frame: str = "tool") -> None:
        if not 0.0 < alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {alpha}")
        if frame not in ("tool", "world"):
            raise ValueError(f"frame must be 'tool' or 'world', got {frame!r}")
        self.alpha, self.frame = alpha, frame
        self.T_AL = np.eye(4)
        self.T_AR = np.eye(4)
        self._last: tuple[Array, Array] | None = None
        self._left_next = True

    @property
    def ready(self) -> bool:
        return self._last is not None

    def _delta(self, T1: Array, T2: Array) -> Array:
        return invert(T1) @ T2 if self.frame == "tool" else T2 @ invert(T1)

    def observe(self, T_detected: Array, T_calculated: Array) -> None:
        """A new detected pose, with the calculated pose at the same instant."""
        if self._last is not None:
            Tc0, TK0 = self._last
            dT_c = self._delta(Tc0, T_detected)
            dT_K = self._delta(TK0, T_calculated)
            if self._left_next:
                self.T_AL = interp(self.T_AL, dT_c @ invert(dT_K @ self.T_AR), self.alpha)
            else:
                self.T_AR = interp(self.T_AR, invert(self.T_AL @ dT_K) @ dT_c, self.alpha)
            self._left_next = not self._left_next
        self._last = (np.array(T_detected, dtype=float), np.array(T_calculated, dtype=float))

    def estimate(self, T_calculated: Array) -> Array:
        """The detected pose carried by the adjusted change of the calculated one (Eq. 2-4)."""
        if self._last is None:
            raise ValueError("no detection yet: the adjustment estimator needs one to start from")
        Tc0, TK0 = self._last
        dT = self.T_AL @ self._delta(TK0, T_calculated) @ self.T_AR
        return Tc0 @ dT if self.frame == "tool" else dT @ Tc0

    def command_for(self, T_desired: Array) -> Array:
        """Inverse control: the calculated pose to command so that the estimate reaches T_desired
        (Eq. 2-4 solved for the calculated pose)."""
        if self._last is None:
            raise ValueError("no detection yet: cannot invert the adjustment")
        Tc0, TK0 = self._last
        AL, AR = invert(self.T_AL), invert(self.T_AR)
        if self.frame == "tool":
            return TK0 @ AL @ invert(Tc0) @ T_desired @ AR
        return AL @ T_desired @ invert(Tc0) @ AR @ TK0


PREDICTIONS_KEPT = 8  # encoder readings whose model prediction an estimator keeps


def _normalise(q: Array, limits: JointLimits) -> Array:
    lo, hi = limits.lo(), limits.hi()
    span = hi - lo
    span[2] = 0.24  # insertion: the working travel
    return (np.atleast_2d(q) - lo) / span


@dataclass
class JointErrorModel:
    """Systematic joint error q_true - q_encoder as a function of q_encoder (one arm).

    A Gaussian-process posterior mean (RBF kernel on joints normalised by their range, i.e.
    kernel ridge regression) over a constant mean, and per-joint backlash half-widths.
    ``residual_rad`` is the held-out RMS error per joint, used as the model's uncertainty.
    """

    arm: ArmSide
    X: Array  # normalised training inputs (N, 6)
    alpha: Array  # (N, 6) dual coefficients
    mean: Array  # (6,)
    length_scale: float
    backlash_rad: Array  # (6,)
    residual_rad: Array  # (6,)
    detection_noise_rad: Array = field(default_factory=lambda: np.full(6, 1e-3))  # (6,) per observation
    samples: int = 0
    limits: JointLimits = field(default_factory=JointLimits)

    def predict(self, q: Array) -> Array:
        """Predicted systematic joint error (6,) or (M, 6) at encoder joints q (no backlash)."""
        Z = _normalise(q, self.limits)
        d2 = ((Z[:, None, :] - self.X[None, :, :]) ** 2).sum(axis=2)
        out = self.mean + np.exp(-0.5 * d2 / self.length_scale**2) @ self.alpha
        return out[0] if np.ndim(q) == 1 else out

    def to_dict(self) -> dict[str, object]:
        return {
            "arm": self.arm,
            "X": self.X.tolist(),
            "alpha": self.alpha.tolist(),
            "mean": self.mean.tolist(),
            "length_scale": self.length_scale,
            "backlash_rad": self.backlash_rad.tolist(),
            "residual_rad": self.residual_rad.tolist(),
            "detection_noise_rad": self.detection_noise_rad.tolist(),
            "samples": self.samples,
        }

    @classmethod
    def from_dict(cls, d: dict[str, object]) -> JointErrorModel:
        return cls(
            arm=d["arm"],  # type: ignore[arg-type]
            X=np.array(d["X"]),
            alpha=np.array(d["alpha"]),
            mean=np.array(d["mean"]),
            length_scale=float(d["length_scale"]),  # type: ignore[arg-type]
            backlash_rad=np.array(d["backlash_rad"]),
            residual_rad=np.array(d["residual_rad"]),
            detection_noise_rad=np.array(d["detection_noise_rad"]),
            samples=int(d["samples"]),  # type: ignore[call-overload]
        )


def fit_joint_error_model(
    arm: ArmSide,
    q_encoder: Array,
    q_observed: Array,
    approach: Array,
    length_scales: tuple[float, ...] = (0.3, 0.5, 0.8, 1.2, 2.0, 3.0),
    noise: float = 1e-2,
    limits: JointLimits | None = None,
    frames: int = 1,
) -> JointErrorModel:
    """Fit the systematic error from observations (one arm).

    q_encoder (N, 6): encoder joints at each sample; q_observed (N, 6): joints that reproduce the
    detected pose; approach (N, 6): the sign (+1/-1) of each joint's last motion before the
    sample. Samples come in pairs at the same pose approached from opposite directions (rows 2k
    and 2k+1), from which the backlash half-widths are read. The length scale is chosen by
    held-out error (every fifth pose held out). ``frames``: camera frames averaged per sample;
    the detection noise stored is that of one frame, what the online filter sees.
    """
    limits = limits or JointLimits()
    E = np.asarray(q_observed) - np.asarray(q_encoder)
    s = np.asarray(approach, dtype=float)
    # Arriving while moving up leaves the distal side lagging by b; moving down, leading by b.
    pairs = (E[0::2] - E[1::2]) * -s[0::2] / 2.0
    backlash = np.clip(np.median(pairs, axis=0), 0.0, None)
    # What is left of a pair's difference once backlash is accounted for is observation noise.
    left_over = (E[0::2] - E[1::2]) + 2.0 * backlash * s[0::2]
    # Each sample averaged ``frames`` frames; one detection alone is sqrt(frames) noisier.
    detection_noise = np.sqrt(np.mean(left_over**2, axis=0) / 2.0 * frames)
    target = E + s * backlash  # remove the play offset (-b s) of each sample
    X = _normalise(np.asarray(q_encoder), limits)
    poses = np.arange(len(X)) // 2
    held = poses % 5 == 0
    best = None
    for ls in length_scales:
        alpha, mean = _krr(X[~held], target[~held], ls, noise)
        K = np.exp(-0.5 * ((X[held][:, None] - X[~held][None]) ** 2).sum(axis=2) / ls**2)
        err = target[held] - (mean + K @ alpha)
        rms = np.sqrt(np.mean(err**2, axis=0))
        score = float(np.sum(rms / (np.std(target, axis=0) + 1e-12)))
        if best is None or score < best[0]:
            best = (score, ls, rms)
    assert best is not None
    _, ls, rms = best
    alpha, mean = _krr(X, target, ls, noise)
    return JointErrorModel(arm, X, alpha, mean, ls, backlash, rms, detection_noise, len(X), limits)


def _krr(X: Array, Y: Array, ls: float, noise: float) -> tuple[Array, Array]:
    mean = Y.mean(axis=0)
    K = np.exp(-0.5 * ((X[:, None] - X[None]) ** 2).sum(axis=2) / ls**2)
    alpha = np.linalg.solve(K + noise * np.eye(len(X)), Y - mean)
    return alpha, mean


class CalibratedEstimator:
    """Ours: the learned systematic error, the backlash tracked from the encoders, and a Kalman
    filter on the remaining joint offset (per-trial offset and drift) fed by each detection.

    estimate(q) = T_world_rcm fk(q + model(q) + play + offset). ``sigma_m`` is the predicted
    1-sigma tip position error [m], which grows with the configuration change since the last
    detection (the model's residual decorrelates over its length scale) and with time (drift).
    """

    def __init__(
        self,
        model: JointErrorModel,
        T_world_rcm: Array,
        drift_rad_per_sqrt_s: float = 0.0003,
        detection_noise_rad: Array | None = None,
    ) -> None:
        self.model = model
        self.arm = model.arm
        self.T_world_rcm = T_world_rcm
        self.offset = np.zeros(6)
        self.P0 = np.diag(np.maximum(model.residual_rad, 1e-4) ** 2 * 25.0)
        self.P = self.P0.copy()
        self.Q = drift_rad_per_sqrt_s**2
        r = model.detection_noise_rad if detection_noise_rad is None else detection_noise_rad
        self.R = np.diag(np.maximum(r, 1e-5) ** 2)
        self._play: Array | None = None
        self._last_q: Array | None = None
        self._last_t: float | None = None
        # The model's prediction and the last pose, by the joints they came from: the safety monitor
        # asks again and again at the same joints whether a belief moved, each a kernel sum and a
        # forward kinematics. The very values computed before, so nothing changes by a bit.
        self._predicted: dict[bytes, Array] = {}
        self._posed: tuple[bytes, bytes, Array] | None = None

    def _predict(self, q: Array) -> Array:
        """The model's systematic error at encoder joints q (6,), kept for the last few q."""
        if q.ndim != 1:
            return self.model.predict(q)
        key = q.tobytes()
        out = self._predicted.get(key)
        if out is None:
            if len(self._predicted) >= PREDICTIONS_KEPT:
                self._predicted.pop(next(iter(self._predicted)))
            out = self._predicted[key] = self.model.predict(q)
        return out

    def track(self, q_encoder: Array) -> None:
        """Feed each encoder reading (at the servo rate, or at least at every direction change)."""
        q = np.asarray(q_encoder, dtype=float)
        b = self.model.backlash_rad
        if self._play is None:
            self._play = q - b
        self._play = np.clip(self._play, q - b, q + b)

    def _joint_estimate(self, q: Array) -> Array:
        play = (
            np.zeros(6)
            if self._play is None
            else np.clip(self._play, q - self.model.backlash_rad, q + self.model.backlash_rad) - q
        )
        return q + self._predict(q) + play + self.offset

    def observe(self, T_detected: Array, q_encoder: Array, t: float) -> None:
        """A detection: update the offset filter with the joint residual it implies."""
        q = np.asarray(q_encoder, dtype=float)
        self.track(q)
        if self._last_t is not None:
            self.P = self.P + np.eye(6) * self.Q * max(t - self._last_t, 0.0)
        predicted = self._joint_estimate(q)
        measured = ik_nearest(invert(self.T_world_rcm) @ T_detected, self.model.arm, predicted)
        innovation = measured - predicted
        S = self.P + self.R
        K = self.P @ np.linalg.inv(S)
        self.offset = self.offset + K @ innovation
        self.P = (np.eye(6) - K) @ self.P
        self._last_q, self._last_t = q, t

    def estimate(self, q_encoder: Array) -> Array:
        """T_world_gripper estimated from the encoders."""
        q = self._joint_estimate(np.asarray(q_encoder, dtype=float))
        key, mount = q.tobytes(), self.T_world_rcm.tobytes()
        if self._posed is None or self._posed[:2] != (key, mount):
            self._posed = (key, mount, self.T_world_rcm @ fk(q, self.model.arm))
        return self._posed[2].copy()

    def joint_estimate(self, q_encoder: Array) -> Array:
        """The true joints estimated from an encoder reading (what the planner plans from)."""
        return self._joint_estimate(np.asarray(q_encoder, dtype=float))

    def command_for(self, q_true: Array, q_seed: Array | None = None, iterations: int = 5) -> Array:
        """Inverse control: the encoder command whose estimated true joints are q_true.

        Fixed-point iteration q <- q_true - correction(q); the correction (learned error, play,
        offset) changes slowly with q, so a few rounds converge to well under a microradian.
        """
        target = np.asarray(q_true, dtype=float)
        q = target.copy() if q_seed is None else np.asarray(q_seed, dtype=float) + 0.0
        for _ in range(iterations):
            q = target - (self._joint_estimate(q) - q)
        return q

    def reset(self) -> None:
        """The offset's certainty back to where it started, and as wide as the arm's reach
        on the insertion, so that the next detection sets the offset (a slipped cable)."""
        self.P = self.P0.copy()
        self.P[2, 2] = max(self.P[2, 2], 0.01**2)
        self._last_q = self._last_t = None

    def sigma_m(self, q_encoder: Array, t: float) -> float:
        """Predicted 1-sigma tip position error [m] at encoder joints q and time t."""
        q = np.asarray(q_encoder, dtype=float)
        J = jacobian(self._joint_estimate(q), self.model.arm)[:3]
        P = self.P.copy()
        if self._last_t is not None:
            P += np.eye(6) * self.Q * max(t - self._last_t, 0.0)
        if self._last_q is not None:
            d = float(np.linalg.norm(_normalise(q, self.model.limits) - _normalise(self._last_q, self.model.limits)))
            decor = 1.0 - np.exp(-0.5 * (d / self.model.length_scale) ** 2)
            P += np.diag(self.model.residual_rad**2) * 2.0 * decor
        return float(np.sqrt(np.trace(J @ P @ J.T)))


class PaperEstimator:
    """The paper's estimator (Eq. 1-4) behind the same interface as :class:`CalibratedEstimator`,
    in one of three readings of its equations (``estimation.paper_reading``):

    * ``printed``: Eq. 2-4 as printed, changes in the tool frame and the adjustments learned
      alternately (:class:`AdjustmentEstimator`, with the right update solved from Eq. 1 where
      the print swaps c and K): T̂ = T_c,1 T_AL (T_K,1^-1 T_K) T_AR. The
      alternating updates do not keep T_AL T_AR = I, so right after a detection (zero travel)
      the estimate is off by the adjustments themselves (several mm).
    * ``tool_frame``: the adjustments taken as the paper's offsets, T_AR = E and T_AL = E^-1
      with E = T_K,1^-1 T_c,1, the last detection's offset in the tool frame. Eq. 2 then reads
      T̂ = T_c,1 E^-1 (T_K,1^-1 T_K) E = T_K E: the detection itself at zero travel, the
      calculated motion after, not turned by the orientation error. Inverse control:
      T_cmd = T_want E^-1. Nothing is interpolated (``alpha`` is unused).
    * ``world_frame``: the printed learning with changes in the world frame
      (:class:`AdjustmentEstimator` with ``frame="world"``): T̂ = T_AL (T_K T_K,1^-1) T_AR T_c,1.

    Poses are T_world_gripper [m] from the calculated pose T_world_rcm fk(q); joints are read
    back through the nearest IK solution, so the planner and the MPC executor work with any
    estimator unchanged. It keeps no uncertainty: ``sigma_m`` is infinite, so an
    uncertainty-driven step policy falls back to the fixed step.
    """

    smooth_correction = (
        True  # its correction (an inverse kinematics) varies smoothly with q: a monitor may reuse it nearby
    )

    def __init__(self, arm: ArmSide, T_world_rcm: Array, alpha: float = 0.5, reading: str = "tool_frame") -> None:
        if reading not in PAPER_READINGS:
            raise ValueError(f"estimation.paper_reading must be one of {', '.join(PAPER_READINGS)}, got {reading!r}")
        self.arm, self.T_world_rcm, self.alpha, self.reading = arm, T_world_rcm, alpha, reading
        self.offset: Array | None = None  # tool_frame: E = T_K,1^-1 T_c,1
        self.reset()  # the adjustment estimator refuses a bad alpha, whatever the reading

    def _calculated(self, q: Array) -> Array:
        return self.T_world_rcm @ fk(np.asarray(q, dtype=float), self.arm)

    @property
    def ready(self) -> bool:
        return self.offset is not None if self.reading == "tool_frame" else self.adjustment.ready

    def track(self, q_encoder: Array) -> None:
        """Encoder readings between detections carry nothing the adjustment uses."""
        return None

    def observe(self, T_detected: Array, q_encoder: Array, t: float) -> None:
        T_K = self._calculated(q_encoder)
        if self.reading == "tool_frame":
            self.offset = invert(T_K) @ np.asarray(T_detected, dtype=float)
        else:
            self.adjustment.observe(T_detected, T_K)

    def estimate(self, q_encoder: Array) -> Array:
        T = self._calculated(q_encoder)
        if not self.ready:
            return T
        if self.reading == "tool_frame":
            return T @ self.offset  # type: ignore[operator]
        return self.adjustment.estimate(T)

    def joint_estimate(self, q_encoder: Array) -> Array:
        q = np.asarray(q_encoder, dtype=float)
        return ik_nearest(invert(self.T_world_rcm) @ self.estimate(q), self.arm, q)

    def command_for(self, q_true: Array, q_seed: Array | None = None, iterations: int = 5) -> Array:
        """The encoder joints whose estimated pose is fk(q_true) (inverse of the adjustment)."""
        target = np.asarray(q_true, dtype=float)
        if not self.ready:
            return target.copy()
        T_want = self.T_world_rcm @ fk(target, self.arm)
        if self.reading == "tool_frame":
            T_cmd = T_want @ invert(self.offset)  # type: ignore[arg-type]
        else:
            T_cmd = self.adjustment.command_for(T_want)
        seed = target if q_seed is None else np.asarray(q_seed, dtype=float)
        return ik_nearest(invert(self.T_world_rcm) @ T_cmd, self.arm, seed)

    def sigma_m(self, q_encoder: Array, t: float) -> float:
        return float("inf")

    def reset(self) -> None:
        self.offset = None
        self.adjustment = AdjustmentEstimator(self.alpha, "world" if self.reading == "world_frame" else "tool")
