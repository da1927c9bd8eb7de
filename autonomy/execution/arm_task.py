"""One arm removing one fragment (paper, Section IV-A): the stages of its state machine.

Above the fragment with the jaws open, down around it, close, lift, check the pickup with the
cameras, over the receptacle, open. Each motion is an MPC move; the outcome says how far it
got and why it stopped, so that the caller can retry, reallocate or record a failure mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from autonomy.execution.coordination import Candidate, FragmentAllocator
from autonomy.execution.mpc import MoveResult, MPCMover
from autonomy.geometry import Array
from autonomy.kinematics import JAW_RADIUS, reach_grasp
from autonomy.perception.fragments import FragmentDetection
from autonomy.perception.markers import pickup_check
from autonomy.planning.collision import Box, receptacle_walls
from autonomy.scene import Receptacle

APPROACH_M = 0.012  # open jaws this far above the fragment's top before descending [m]
GRASP_TIP_Z_M = 0.0022  # finger tips above the surface when closing [m]
LIFT_M = 0.02  # lift after closing [m]
DROP_ABOVE_WALLS_M = 0.015  # finger tips above the receptacle's walls when releasing [m]


@dataclass(frozen=True)
class FragmentOutcome:
    """How one attempt ended: ``stage`` is where (done, approach, descend, lift, pickup, carry)."""

    removed: bool
    stage: str
    reason: str
    replans: int
    planning_s: float
    perception_s: float


def fragment_box(det: FragmentDetection, name: str) -> Box:
    """A detected fragment as a box obstacle: its outline's minimum-area rectangle, surface to top."""
    (cx, cy), (w, h), deg = cv2.minAreaRect(det.outline.astype(np.float32))
    a = np.deg2rad(deg)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    top = float(det.centroid[2])
    return Box(name, np.array([cx, cy, top / 2]), R, np.array([w / 2, h / 2, top / 2]))


def remove_fragment(
    mover: MPCMover, det: FragmentDetection, name: str, others: list[Box], receptacle: Receptacle
) -> FragmentOutcome:
    """Pick the detected fragment up and drop it into the receptacle, with MPC moves."""
    arm, est = mover.arm, mover.est
    side, T_rcm = arm.name, est.T_world_rcm
    world = others + receptacle_walls(receptacle) + [fragment_box(det, name)]
    here = [name]
    totals = {"replans": 0, "planning": 0.0, "perception": 0.0}

    def move(T: Array, ignore: frozenset[str], stage: str) -> FragmentOutcome | None:
        r: MoveResult = mover.move_to(T, ignore=ignore, obstacles=world)
        totals["replans"] += r.replans
        totals["planning"] += r.planning_s
        totals["perception"] += r.perception_s
        if not r.reached:
            return _outcome(False, stage, r.reason, totals)
        return None

    x, y, top = float(det.centroid[0]), float(det.centroid[1]), float(det.centroid[2])
    above = reach_grasp(side, T_rcm, x, y, det.jaw_angle, top + APPROACH_M, arm.joints())
    if above is None:
        return _outcome(False, "approach", "no reachable grasp over the fragment", totals)
    down = reach_grasp(side, T_rcm, x, y, det.jaw_angle, GRASP_TIP_Z_M + JAW_RADIUS, above[1])
    if down is None:
        return _outcome(False, "descend", "no reachable grasp at the fragment", totals)
    arm.set_grasp(False)
    mover.clock.wait_until_still()
    if (failed := move(above[0], frozenset(), "approach")) is not None:
        return failed
    if (failed := move(down[0], frozenset(here), "descend")) is not None:
        return failed
    arm.set_grasp(True)
    mover.clock.wait_until_still()
    lift = down[0].copy()
    lift[2, 3] += LIFT_M
    if (failed := move(lift, frozenset(here), "lift")) is not None:
        return failed
    frame = mover.camera.capture()
    check = pickup_check(
        frame.left, frame.right, mover.perception.calib, est.estimate(arm.joints()), arm.grasp(), mover.perception.cfg
    )
    if not check.holding:
        arm.set_grasp(False)
        mover.clock.wait_until_still()
        return _outcome(False, "pickup", "nothing seen between the jaws after lifting", totals)
    cx, cy = receptacle.centre
    drop = reach_grasp(side, T_rcm, cx, cy, det.jaw_angle, receptacle.wall_height + DROP_ABOVE_WALLS_M, arm.joints())
    if drop is None:
        return _outcome(False, "carry", "no reachable pose over the receptacle", totals)
    if (failed := move(drop[0], frozenset(here), "carry")) is not None:
        return failed
    arm.set_grasp(False)
    mover.clock.wait_until_still()
    return _outcome(True, "done", "", totals)


def _outcome(removed: bool, stage: str, reason: str, totals: dict[str, float]) -> FragmentOutcome:
    return FragmentOutcome(removed, stage, reason, int(totals["replans"]), totals["planning"], totals["perception"])


def clear_surface(
    mover: MPCMover, allocator: FragmentAllocator, receptacle: Receptacle, max_attempts: int = 12
) -> list[FragmentOutcome]:
    """One arm removes fragments until the cameras see none left (or attempts run out).

    Each round looks afresh, asks the allocator for this arm's fragment among the detections,
    treats the other detections as obstacles, and gives the fragment back when done (removed,
    or for another try). The detections' indices change from look to look; the allocator only
    needs them within one round.
    """
    outcomes: list[FragmentOutcome] = []
    side = mover.arm.name
    for _ in range(max_attempts):
        dets = list(mover.perception.detect(mover.camera.capture()).fragments)
        if not dets:
            break
        cands = [Candidate(i, float(d.centroid[0]), float(d.centroid[1])) for i, d in enumerate(dets)]
        pick = allocator.request(side, cands, mover.clock.now())
        if pick is None:
            break
        others = [fragment_box(d, f"fragment{i}") for i, d in enumerate(dets) if i != pick.index]
        outcome = remove_fragment(mover, dets[pick.index], f"fragment{pick.index}", others, receptacle)
        allocator.release(side, mover.clock.now(), outcome.removed)
        outcomes.append(outcome)
    return outcomes
