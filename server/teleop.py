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
    clamp_from: tuple[float, float, float] | None = None,
) -> str:
    """Send a manual arm's jaws to ``position`` (world, m) with the jaws along ``jaw_angle`` [rad].

    ``clamp_from`` (where the jaws are now): a target outside the workspace or out of reach is
    brought back along the line from there to the last point the arm can reach (a gizmo's
    drag), instead of being refused (a scripted request)."""
    _arm(arm)
    if not all(np.isfinite(v) for v in position):
        raise Refused(422, f"a target position must be finite, not {position}")
    if clamp_from is not None:
        position = tuple(float(np.clip(v, lo, hi)) for v, (lo, hi) in zip(position, WORKSPACE_M))  # type: ignore[assignment]
    for value, (lo, hi), name in zip(position, WORKSPACE_M, "xyz"):
        if not lo <= value <= hi:
            raise Refused(422, f"{name} = {value:.4f} m is outside the workspace [{lo}, {hi}] m")
    sup = _supervisor(worker)
    if sup.arm_mode(arm).mode != "manual":
        raise Refused(409, f"the {arm} arm is under autonomy: switch it to manual first")
    limit = worker.config.sim.servo.tip_speed_mps if worker.config is not None else None
    if speed_mps is not None and limit is not None and speed_mps > limit:
        raise Refused(422, f"a tip speed of {speed_mps:.4f} m/s is above this trial's limit of {limit:.4f} m/s")
    side: ArmSide = "left" if arm == "left" else "right"
    T_rcm = worker.calibration().T_world_rcm[arm]

    def reach(p: Any) -> Any:
        return reach_grasp(side, T_rcm, float(p[0]), float(p[1]), jaw_angle, float(p[2]), None, JointLimits())

    x, y, z = (float(v) for v in position)
    found = reach(position)
    clamped = ""
    if found is None and clamp_from is not None and reach(clamp_from) is not None:
        a, b = np.asarray(clamp_from, dtype=float), np.asarray(position, dtype=float)
        lo, hi = 0.0, 1.0  # reachable at lo, not at hi
        for _ in range(12):  # to 1/4096 of the drag
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if reach(a + mid * (b - a)) is not None else (lo, mid)
        x, y, z = (float(v) for v in a + lo * (b - a))
        found, clamped = reach((x, y, z)), " (as far as its joint limits allow)"
    if found is None:
        raise Refused(422, f"the {arm} arm cannot reach ({x:.4f}, {y:.4f}, {z:.4f}) m within its joint limits")
    current = sup.arm_mode(arm)
    jaws = current.closed if closed is None else closed
    sup.set_mode(arm, ArmMode("manual", found[0], jaws, role, speed_mps))
    return f"{arm} arm: going to ({x:.4f}, {y:.4f}, {z:.4f}) m{clamped}"


def set_jaws(worker: Any, arm: str, closed: bool, role: str) -> str:
    """Close or open a manual arm's jaws where it is."""
    _arm(arm)
    sup = _supervisor(worker)
    current = sup.arm_mode(arm)
    if current.mode != "manual":
        raise Refused(409, f"the {arm} arm is under autonomy: switch it to manual first")
    sup.set_mode(arm, ArmMode("manual", current.target, closed, role, current.speed_mps))
    return f"{arm} arm: jaws {'closed' if closed else 'open'}"


def keep_alive(worker: Any, arm: str) -> str:
    """The person driving a manual arm is still there: it goes on to its target (the deadman's
    word; without one for ``worker.deadman_s`` the arm holds where it is)."""
    _arm(arm)
    sup = _supervisor(worker)
    if sup.arm_mode(arm).mode != "manual":
        raise Refused(409, f"the {arm} arm is under autonomy: only a manual arm is kept going")
    sup.keep_alive(arm)
    return f"{arm} arm: still driven"
