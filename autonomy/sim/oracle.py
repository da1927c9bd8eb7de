"""Truth-driven control: put the *true* jaws where you want them. For tests and benchmarks only.

The brain never gets this: it inverts the sim's cable model using ground truth. Tests use it to
construct exact grasp cases; benchmarks use it as the perfect-knowledge reference.
"""

from __future__ import annotations

import numpy as np

from autonomy.geometry import Array, invert
from autonomy.kinematics import ArmSide, ik, reach_grasp
from autonomy.sim.world import SimWorld


def motor_for_true_joints(world: SimWorld, arm: ArmSide, q_true: Array, iters: int = 30) -> Array:
    """Motor joints whose true (distal) joints are q_true, with the current backlash state."""
    cable = world._arms[arm].cable
    q_m = np.asarray(q_true, dtype=float).copy()
    for _ in range(iters):
        q_m = q_true - (cable.true_joints(q_m) - q_m)
    return q_m


def drive_true(world: SimWorld, arm: ArmSide, T_world_gripper: Array, settle: int = 3) -> None:
    """Move the arm until its true gripper pose is T_world_gripper (to about 1e-7 m)."""
    T_rcm = invert(world.mounts[arm]) @ T_world_gripper
    res = ik(T_rcm, arm, world.limits, world.truth.joints(arm))
    if not res.ok:
        raise ValueError(f"{arm}: true target unreachable: {res.reason}")
    assert res.q is not None
    for _ in range(settle):
        q_m = motor_for_true_joints(world, arm, res.q)
        world.arms[arm].move(q_m)
        world.clock.wait_until_still()


def true_grasp_pose(world: SimWorld, arm: ArmSide, x: float, y: float, jaw_angle: float, tip_z: float) -> Array:
    """A true gripper pose centring the jaws on (x, y) along jaw_angle that the arm can reach."""
    found = reach_grasp(arm, world.mounts[arm], x, y, jaw_angle, tip_z, world.truth.joints(arm), world.limits)
    if found is None:
        raise ValueError(f"{arm}: no reachable grasp at ({x:.3f}, {y:.3f}) along {jaw_angle:.2f} rad")
    return found[0]
