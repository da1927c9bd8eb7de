"""The pieces of a planning problem as plain data: each arm's task, the sub-sampling of a
plan's waypoint intervals, and the linearised model the QP is built from."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autonomy.geometry import Array
from autonomy.kinematics import JointLimits
from autonomy.planning.arm_model import ArmGeometry


@dataclass(frozen=True)
class ArmTask:
    """One arm in a planning problem.

    target: T_world_gripper to reach (orientation ignored when ``position_only``); ignore: the
    obstacle names this arm may touch (the fragment it is about to grasp, the receptacle walls
    when it reaches in). ``path`` (T, 6) instead of a target: the arm is not planned but
    follows this path, and the planned arm must keep clear of it. ``limits``: this arm's joint
    limits, when they differ from the problem's (the executor's limits in estimated joints).
    """

    geometry: ArmGeometry
    q_start: Array
    target: Array | None = None
    position_only: bool = False
    ignore: frozenset[str] = frozenset()
    path: Array | None = None
    limits: JointLimits | None = None

    def limits_or(self, default: JointLimits) -> JointLimits:
        return self.limits if self.limits is not None else default

    @property
    def planned(self) -> bool:
        return self.path is None


@dataclass
class Linearization:
    """Everything the QP needs at one set of waypoints, and the true violations there."""

    X: list[Array]  # per arm (T, 6) waypoints, including the start
    smoothness: float
    target_err: Array  # (n_planned, 6) scaled residuals (mm, 0.1 rad)
    target_jac: Array  # (n_planned, 6, 6) scaled Jacobians of the residuals
    coll_d: Array  # (n_coll_rows,) scaled signed clearance minus required (>= 0 is fine)
    coll_g: Array  # (n_coll_rows, n_cols_per_row) scaled gradients, in the fixed column order
    cam_c: Array  # (n_cam_rows,) scaled facing minus required
    cam_g: Array  # (n_cam_rows, 6)
    coll_source: Array  # (n_coll_rows, 3) per row: (task index or -1 for arm-arm, sample, pair); -1 when unused
    min_clearance: float  # [m] smallest sampled clearance, motion bound applied
    clearance_slack: float  # [m] smallest clearance beyond what each pair requires, buffer included (>= 0: kept)
    worst: str = ""

    def violation(self) -> float:
        """l1 violation in the QP's scaled units (what the penalty multiplies)."""
        return float(
            np.abs(self.target_err).sum() + np.maximum(-self.coll_d, 0.0).sum() + np.maximum(-self.cam_c, 0.0).sum()
        )


@dataclass(frozen=True)
class Sampling:
    """Sub-samples of a plan: sample j lies in waypoint interval ``interval[j]`` at fraction
    ``tau[j]``; ``interval_samples[i]`` are the samples of interval i, both ends included."""

    interval: Array
    tau: Array
    interval_samples: Array

    @classmethod
    def uniform(cls, T: int, k: int) -> Sampling:
        j = np.arange((T - 1) * k + 1)
        interval = np.minimum(j // k, T - 2)
        tau = (j - interval * k) / k
        return cls(interval, tau, np.arange(T - 1)[:, None] * k + np.arange(k + 1)[None, :])

    def configurations(self, Xa: Array) -> Array:
        """Joints at every sample (S, 6), moving linearly in joint space between waypoints."""
        t = self.tau[:, None]
        return (1.0 - t) * Xa[self.interval] + t * Xa[self.interval + 1]
