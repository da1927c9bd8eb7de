"""The task's target poses (T_world_gripper, q): over and around a fragment, lifted, over the
receptacle, and home; each within the joint limits, well inside them when it can be."""

from __future__ import annotations

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.geometry import Array, invert
from autonomy.kinematics import JAW_RADIUS, ArmSide, JointLimits, ik, reach_grasp
from autonomy.scene import Receptacle

POSE_MARGIN = (0.03, 0.03, 0.005, 0.2, 0.2, 0.2)  # target poses keep this inside the limits when they can


def reach(
    arm: ArmSide, T_world_rcm: Array, x: float, y: float, angle: float, tip_z: float, seed: Array, limits: JointLimits
) -> tuple[Array, Array] | None:
    """A grasp-like pose (T_world_gripper, q) within ``limits``, well inside them when possible."""
    found = reach_grasp(arm, T_world_rcm, x, y, angle, tip_z, seed, limits.shrunk(POSE_MARGIN))
    return found if found is not None else reach_grasp(arm, T_world_rcm, x, y, angle, tip_z, seed, limits)


def _at(arm: ArmSide, T_world_rcm: Array, T: Array, seed: Array, limits: JointLimits) -> tuple[Array, Array] | None:
    """The pose ``T`` itself (T, q) within ``limits``, well inside them when possible."""
    for lim in (limits.shrunk(POSE_MARGIN), limits):
        res = ik(invert(T_world_rcm) @ T, arm, lim, seed)
        if res.ok and res.q is not None:
            return T, res.q
    return None


def grasp_poses(
    arm: ArmSide,
    T_world_rcm: Array,
    x: float,
    y: float,
    jaw_angle: float,
    top: float,
    cfg: ExecutionConfig,
    seed: Array,
    limits: JointLimits | None = None,
    base: float = 0.0,
) -> tuple[tuple[Array, Array], tuple[Array, Array], Array] | None:
    """The task's poses at a fragment centred on (x, y) with its top at ``top`` [m] on the
    surface at height ``base`` [m]: over it (T, q), down around it (T, q), and lifted (T), or
    None when out of reach.

    Down is straight below over, turned the same way when it can be: the other finger order or
    mark tilt would turn the wrist (by up to pi) on the way down, which costs time and, for an
    estimator that carries its error in the tool frame (the paper's), centimetres of error."""
    lim = limits if limits is not None else JointLimits()
    above = reach(arm, T_world_rcm, x, y, jaw_angle, top + cfg.approach_m, seed, lim)
    if above is None:
        return None
    T_down = above[0].copy()
    T_down[2, 3] += base + cfg.grasp_tip_z_m + JAW_RADIUS - (top + cfg.approach_m)
    down = _at(arm, T_world_rcm, T_down, above[1], lim) or reach(
        arm, T_world_rcm, x, y, jaw_angle, base + cfg.grasp_tip_z_m + JAW_RADIUS, above[1], lim
    )
    if down is None:
        return None
    lift = down[0].copy()
    lift[2, 3] += cfg.lift_m
    return above, down, lift


def home_pose(
    arm: ArmSide, T_world_rcm: Array, cfg: ExecutionConfig, seed: Array, limits: JointLimits | None = None
) -> tuple[Array, Array] | None:
    """Where an arm waits when it has nothing to do (T, q): jaws down at ``home_tip_m``, mirrored for the right arm."""
    x, y, z = cfg.home_tip_m
    lim = limits if limits is not None else JointLimits()
    return reach(arm, T_world_rcm, x if arm == "left" else -x, y, np.pi / 2, z, seed, lim)


def drop_pose(
    arm: ArmSide,
    T_world_rcm: Array,
    receptacle: Receptacle,
    jaw_angle: float,
    cfg: ExecutionConfig,
    seed: Array,
    limits: JointLimits | None = None,
) -> tuple[Array, Array] | None:
    """Over this arm's side of the receptacle (T, q); the jaws' direction is free, so the one
    that turns the wrist least from ``seed``."""
    lim = limits if limits is not None else JointLimits()
    cx, cy = receptacle.centre
    dx = -cfg.drop_offset_m if arm == "left" else cfg.drop_offset_m
    z = receptacle.wall_height + cfg.drop_above_walls_m
    turns = (0.0, np.pi / 4, -np.pi / 4, np.pi / 2)
    found = [o for a in turns if (o := reach(arm, T_world_rcm, cx + dx, cy, jaw_angle + a, z, seed, lim)) is not None]
    return min(found, key=lambda o: float(np.abs(o[1] - seed)[3:].sum())) if found else None
