"""A person driving an arm: the one place a manual mode or target is checked and handed on.

The REST API and the 3D console's gizmo both come here, after their own check of the
operator's token, so that a target is refused for the same reasons whichever way it came:
outside the workspace, out of the arm's reach within its joint limits, faster than the
trial's speed limit, or with no trial running or the arm under autonomy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from autonomy.kinematics import ARMS, ArmSide, JointLimits, reach_grasp
from autonomy.ports import ArmMode

WORKSPACE_M = ((-0.08, 0.08), (-0.09, 0.08), (0.002, 0.10))  # x, y, z ranges a manual target may take [m]
DEFAULT_JAW_ANGLE = float(np.pi / 2)


class Refused(Exception):
    """A request the robot will not act on: ``status`` (HTTP-like) and the reason."""

    def __init__(self, status: int, detail: str) -> None:
        super().__init__(detail)
        self.status, self.detail = status, detail


def _arm(arm: str) -> None:
    if arm not in ARMS:
        raise Refused(404, f"no arm {arm!r}: choose left or right")


def _supervisor(worker: Any) -> Any:
    if worker.supervisor is None:
        raise Refused(409, "no trial is running: an arm is driven within a trial")
    return worker.supervisor


def set_mode(worker: Any, arm: str, mode: str, role: str) -> str:
    """Hand the arm to a person (``manual``) or back to autonomy (``auto``)."""
    _arm(arm)
    if mode not in ("auto", "manual"):
        raise Refused(422, f"an arm's mode is auto or manual, not {mode!r}")
    sup = _supervisor(worker)
    current = sup.arm_mode(arm)
    manual = mode == "manual"
    target, speed = (current.target, current.speed_mps) if manual else (None, None)
    sup.set_mode(arm, ArmMode(mode, target, current.closed, role, speed))
    return f"{arm} arm: {mode}"


def drive(
    worker: Any,
    arm: str,
    position: tuple[float, float, float],
    role: str,
    jaw_angle: float = DEFAULT_JAW_ANGLE,
    closed: bool | None = None,
    speed_mps: float | None = None,
) -> str:
    """Send a manual arm's jaws to ``position`` (world, m) with the jaws along ``jaw_angle`` [rad]."""
    _arm(arm)
    for value, (lo, hi), name in zip(position, WORKSPACE_M, "xyz"):
        if not np.isfinite(value) or not lo <= value <= hi:
            raise Refused(422, f"{name} = {value:.4f} m is outside the workspace [{lo}, {hi}] m")
    sup = _supervisor(worker)
    if sup.arm_mode(arm).mode != "manual":
        raise Refused(409, f"the {arm} arm is under autonomy: switch it to manual first")
    limit = worker.config.sim.servo.tip_speed_mps if worker.config is not None else None
    if speed_mps is not None and limit is not None and speed_mps > limit:
        raise Refused(422, f"a tip speed of {speed_mps:.4f} m/s is above this trial's limit of {limit:.4f} m/s")
    x, y, z = (float(v) for v in position)
    side: ArmSide = "left" if arm == "left" else "right"
    found = reach_grasp(side, worker.calibration().T_world_rcm[arm], x, y, jaw_angle, z, None, JointLimits())
    if found is None:
        raise Refused(422, f"the {arm} arm cannot reach ({x:.4f}, {y:.4f}, {z:.4f}) m within its joint limits")
    current = sup.arm_mode(arm)
    jaws = current.closed if closed is None else closed
    sup.set_mode(arm, ArmMode("manual", found[0], jaws, role, speed_mps))
    return f"{arm} arm: going to ({x:.4f}, {y:.4f}, {z:.4f}) m"


def set_jaws(worker: Any, arm: str, closed: bool, role: str) -> str:
    """Close or open a manual arm's jaws where it is."""
    _arm(arm)
    sup = _supervisor(worker)
    current = sup.arm_mode(arm)
    if current.mode != "manual":
        raise Refused(409, f"the {arm} arm is under autonomy: switch it to manual first")
    sup.set_mode(arm, ArmMode("manual", current.target, closed, role, current.speed_mps))
    return f"{arm} arm: jaws {'closed' if closed else 'open'}"
