"""Model predictive control of one arm's motion (paper, Section IV-B): look, estimate, plan,
travel at most ``max_step_m``, and look again, until the estimated pose is at the target.

Plans are made in the arm's estimated true joints (what the cameras and the learned error
model say the joints are) and turned into encoder commands through the estimator's inverse,
so that the arm's true pose follows the plan despite the cable errors.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from autonomy.config import ExecutionConfig, PlanningConfig
from autonomy.estimation import CalibratedEstimator
from autonomy.events import EventSink, NullSink, PlanComputed, PlanReviewed
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import ArmSide, fk
from autonomy.perception.pipeline import Perception
from autonomy.planning.arm_model import ArmGeometry
from autonomy.planning.collision import Box
from autonomy.planning.planner import plan
from autonomy.planning.problem import ArmTask
from autonomy.ports import ArmDriver, AutoSupervisor, Clock, PlanReview, StereoCamera, Supervisor


@dataclass(frozen=True)
class MoveResult:
    """How a move ended: reached (estimated pose within tolerance) or not, and what it took."""

    reached: bool
    reason: str
    replans: int
    looks: int
    planning_s: float  # measured compute [s]
    perception_s: float


def truncate(path: Array, arm: ArmSide, T_world_rcm: Array, max_step_m: float) -> Array:
    """The start of a joint path up to ``max_step_m`` of tip travel (chord per waypoint) [m]."""
    tips = np.array([(T_world_rcm @ fk(q, arm))[:3, 3] for q in path])
    travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(tips, axis=0), axis=1))])
    if travelled[-1] <= max_step_m:
        return path
    k = int(np.searchsorted(travelled, max_step_m))
    f = (max_step_m - travelled[k - 1]) / max(travelled[k] - travelled[k - 1], 1e-12)
    return np.vstack([path[:k], path[k - 1] + f * (path[k] - path[k - 1])])


class MPCMover:
    """Moves one arm to a target pose by repeated look-plan-step cycles."""

    def __init__(
        self,
        arm: ArmDriver,
        camera: StereoCamera,
        clock: Clock,
        perception: Perception,
        estimator: CalibratedEstimator,
        obstacles: list[Box],
        execution: ExecutionConfig | None = None,
        planning: PlanningConfig | None = None,
        camera_position: Array | None = None,
        grasp_opening: float = 0.0,
        supervisor: Supervisor | None = None,
        sink: EventSink | None = None,
    ) -> None:
        self.arm, self.camera, self.clock = arm, camera, clock
        self.supervisor = supervisor or AutoSupervisor()
        self.sink = sink or NullSink()
        self.perception, self.est = perception, estimator
        self.obstacles = obstacles
        self.exec = execution or ExecutionConfig()
        self.plan_cfg = planning or PlanningConfig()
        self.camera_position = camera_position if camera_position is not None else perception.calib.T_world_left[:3, 3]
        self.geometry = ArmGeometry(arm.name, estimator.T_world_rcm, grasp_opening)

    def look(self) -> float:
        """One detection fed to the estimator; returns the measured compute time [s]."""
        frame = self.camera.capture()
        det = self.perception.detect(frame)
        q = self.arm.joints()
        g = det.grippers[self.arm.name]
        if g.seen:
            assert g.T_world_gripper is not None
            self.est.observe(g.T_world_gripper, q, self.clock.now())
        else:
            self.est.track(q)
        return det.timings["total"]

    def move_to(
        self,
        T_target: Array,
        tol_m: float = 0.0005,
        tol_rad: float = np.deg2rad(1.0),
        max_replans: int = 40,
        ignore: frozenset[str] = frozenset(),
        obstacles: list[Box] | None = None,
    ) -> MoveResult:
        """Look, plan, travel at most max_step_m, repeat until the estimate is at T_target.

        ``ignore``: obstacle names the jaws may touch on this move (the fragment being grasped);
        ``obstacles`` replaces the mover's own list for this move.
        """

        planning_s = perception_s = 0.0
        looks = 0
        for replan in range(max_replans):
            perception_s += self.look()
            looks += 1
            q = self.arm.joints()
            dp, dr = pose_error(self.est.estimate(q), T_target)
            if dp <= tol_m and dr <= tol_rad:
                return MoveResult(True, "", replan, looks, planning_s, perception_s)
            q_true = self.est.joint_estimate(q)
            t0 = time.perf_counter()
            geometry = replace(self.geometry, grasp=self.arm.grasp())
            result = plan(
                [ArmTask(geometry, q_true, T_target, ignore=ignore)],
                self.obstacles if obstacles is None else obstacles,
                self.plan_cfg,
                self.camera_position,
            )
            planning_s += time.perf_counter() - t0
            now = self.clock.now()
            self.sink.emit(
                PlanComputed(
                    now, self.arm.name, result.status, result.compute_s, result.iterations, result.min_clearance_m
                )
            )
            if not result.ok:
                return MoveResult(False, f"{result.status}: {result.reason}", replan, looks, planning_s, perception_s)
            path = result.paths[self.arm.name]
            decision = self.supervisor.review_plan(PlanReview(self.arm.name, path, self.est.estimate(q), T_target, now))
            self.sink.emit(PlanReviewed(now, self.arm.name, decision.action, decision.by))
            if decision.action != "approve":
                why = f"plan rejected by {decision.by}" + (f": {decision.note}" if decision.note else "")
                return MoveResult(False, why, replan, looks, planning_s, perception_s)
            step = truncate(path, self.arm.name, self.est.T_world_rcm, self.exec.max_step_m)
            commands = np.array([self.est.command_for(qt, q) for qt in step[1:]])
            self.arm.follow(commands)
            self.clock.wait_until_still()
        return MoveResult(
            False, f"not at the target after {max_replans} replans", max_replans, looks, planning_s, perception_s
        )
