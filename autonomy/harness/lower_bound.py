"""The motion lower bound: how long the arms would need with perfect knowledge [s].

It reads the sim's truth (true fragments, mounts and joints), so it is harness, never brain.
"""

from __future__ import annotations

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.execution.poses import drop_pose, grasp_poses, home_pose
from autonomy.geometry import invert
from autonomy.kinematics import GRASP_OPEN, ArmSide, ik_nearest, jacobian
from autonomy.perception.fragments import narrow_axis
from autonomy.sim.world import SimWorld
from autonomy.trajectory import time_parameterize


def motion_lower_bound(world: SimWorld, arms: tuple[ArmSide, ...], cfg: ExecutionConfig) -> float:
    """Seconds the arms would need with perfect knowledge and no stops but at the jaws [s].

    Each arm moves straight in joint space through the same poses the task uses (over the
    fragment, down, lift, over the receptacle, and at the end home, where a trial ends) at the
    servo's limits, stopping only to close and open the jaws; fragments are shared out
    greedily as the allocator would (the arm that is free first takes its left-most or
    right-most), and the receptacle token is ignored.
    """
    sv = world.config.servo
    rec = world.scene.receptacle
    clocks = {arm: 0.0 for arm in arms}
    q_now = {arm: world.truth.joints(arm) for arm in arms}
    left = [fs.fragment for fs in world.truth.fragments() if fs.status == "surface"]
    jaw_s = GRASP_OPEN / sv.grasp_speed_rps

    def duration(arm: ArmSide, path: np.ndarray) -> float:
        def gain(q: np.ndarray, d: np.ndarray) -> float:
            return float(np.linalg.norm(jacobian(q, arm)[:3] @ d))

        traj = time_parameterize(
            path, np.asarray(sv.velocity_max), np.asarray(sv.accel_max), sv.tip_speed_mps, gain, sv.corner_blend_s
        )
        return float(traj.duration)

    while left:
        arm = min(arms, key=lambda a: clocks[a])
        f = min(left, key=lambda f: f.x) if arm == "left" else max(left, key=lambda f: f.x)
        left.remove(f)
        T_rcm = world.truth.T_world_rcm(arm)
        a, _ = narrow_axis(f.outline_world())  # the jaw angle perception would give, from the true outline
        poses = grasp_poses(arm, T_rcm, f.x, f.y, a, f.height, cfg, q_now[arm])
        drop = None if poses is None else drop_pose(arm, T_rcm, rec, a, cfg, poses[1][1])
        if poses is None or drop is None:
            continue
        above, down, T_lift = poses
        q_lift = ik_nearest(invert(T_rcm) @ T_lift, arm, down[1])
        clocks[arm] += duration(arm, np.array([q_now[arm], above[1], down[1]])) + jaw_s
        clocks[arm] += duration(arm, np.array([down[1], q_lift, drop[1]])) + jaw_s
        q_now[arm] = drop[1]
    for arm in arms:  # and back home, where the task ends
        home = home_pose(arm, world.truth.T_world_rcm(arm), cfg, q_now[arm])
        if home is not None and not np.allclose(home[1], q_now[arm]):
            clocks[arm] += duration(arm, np.array([q_now[arm], home[1]]))
    return max(clocks.values()) if clocks else 0.0
