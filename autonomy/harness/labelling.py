"""The paper's nine failure modes, labelled from the sim's truth as a trial's events arrive.

With :mod:`autonomy.harness.lower_bound` and the live ghost this is one of the few places
outside the sim where truth is read: it compares what the robot believed (the events) with
what was true at that instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal, get_args

import cv2
import numpy as np

from autonomy.events import DetectionsReviewed, Event, FragmentAllocated, JawsCommanded, PickupChecked
from autonomy.kinematics import ARMS, capsules
from autonomy.planning.collision import segment_segment
from autonomy.sim.world import SimWorld

FailureMode = Literal[
    "fragment_false_negative",
    "fragment_false_positive",
    "pickup_false_negative",
    "pickup_false_positive",
    "grasp_failure",
    "multiple_grasp",
    "pickup_failure",
    "drop_en_route",
    "dropoff_failure",
]
FAILURE_MODES: tuple[str, ...] = get_args(FailureMode)  # the paper's nine, in its order
MATCH_M = 0.008  # a detection within this of a true fragment (or inside its outline) is that fragment
OCCLUDED_M = 0.025  # a fragment this close (x-y) to a jaw may be hidden by it: not a false negative


@dataclass(frozen=True)
class Failure:
    """One failure-mode occurrence: when, which arm, which true fragment (or -1), what."""

    t: float
    arm: str
    mode: str
    fragment: int
    detail: str


class TruthLabeller:
    """Listens to a trial's events and labels failure modes from the sim's truth as they
    arrive. It is a listener of the trial's event bus, never handed to the brain."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world
        self.failures: list[Failure] = []
        self._missed: set[int] = set()
        self._closed_at: dict[str, float] = {}
        self._released: list[tuple[float, str, int]] = []
        self.allocated: dict[tuple[str, float], int] = {}  # (arm, t) of each allocation: its true fragment (-1: none)

    def _add(self, t: float, arm: str, mode: str, fragment: int, detail: str) -> None:
        self.failures.append(Failure(t, arm, mode, fragment, detail))

    def emit(self, event: Event) -> None:
        truth = self.world.truth
        if isinstance(event, DetectionsReviewed):
            jaws = [truth.T_world_gripper(a)[:2, 3] for a in ARMS]
            for fs in truth.fragments():  # the fragments to remove: healthy tissue left unseen is no miss
                if fs.status != "surface" or fs.fragment.id in self._missed or fs.fragment.tissue != "diseased":
                    continue
                c = fs.T_world_fragment[:2, 3]
                if any(np.linalg.norm(c - j) < OCCLUDED_M for j in jaws) or self._hidden(fs):
                    continue
                if not any(_matches(fs, np.array(p[:2])) for p in event.positions):
                    self._missed.add(fs.fragment.id)
                    self._add(
                        event.t, event.arm, "fragment_false_negative", fs.fragment.id, "on the surface, not detected"
                    )
        elif isinstance(event, FragmentAllocated):
            p = np.array([event.x, event.y])
            hit = [fs for fs in truth.fragments() if fs.status == "surface" and _matches(fs, p)]
            near = min(hit, key=lambda fs: float(np.linalg.norm(fs.T_world_fragment[:2, 3] - p)), default=None)
            self.allocated[(event.arm, round(float(event.t), 9))] = near.fragment.id if near is not None else -1
            if near is None:
                self._add(
                    event.t, event.arm, "fragment_false_positive", -1, f"allocated ({event.x:.4f}, {event.y:.4f})"
                )
        elif isinstance(event, JawsCommanded):
            if event.closed:
                self._closed_at[event.arm] = event.t
            else:
                for fs in truth.fragments():
                    if fs.carried_by == event.arm and fs.status == "carried":
                        self._released.append((event.t, event.stage, fs.fragment.id))
        elif isinstance(event, PickupChecked):
            t_close = self._closed_at.get(event.arm, -np.inf)
            grasps = [g for g in truth.grasp_events() if g.arm == event.arm and g.t >= t_close - 1e-9]
            captured = set().union(*(g.captured for g in grasps)) if grasps else set()
            held = {fs.fragment.id for fs in truth.fragments() if fs.carried_by == event.arm}
            if not captured:
                self._add(event.t, event.arm, "grasp_failure", -1, "the jaws closed on nothing")
            elif len(captured) > 1:
                self._add(event.t, event.arm, "multiple_grasp", min(captured), f"fragments {sorted(captured)}")
            if held and not event.holding:
                self._add(event.t, event.arm, "pickup_false_negative", min(held), "held, but the check saw nothing")
            if not held and event.holding:
                self._add(event.t, event.arm, "pickup_false_positive", -1, "the check saw a fragment that is not held")

    def fragment_of(self, arm: str, t_start: float) -> int:
        """The true fragment an attempt (of ``arm``, begun at ``t_start``) went for, or -1."""
        return self.allocated.get((arm, round(float(t_start), 9)), -1)

    def _hidden(self, fs: Any) -> bool:
        """Whether a tool hides the fragment's top centre from either camera (the sight line from
        the camera passes through an arm's capsule): a frame that cannot show it is no miss."""
        truth = self.world.truth
        top = fs.T_world_fragment[:3, 3] + np.array([0.0, 0.0, fs.fragment.height])
        caps = [c for a in ARMS for c in capsules(truth.T_world_rcm(a), truth.joints(a), a, truth.grasp(a))]
        a, b = np.array([c.a for c in caps]), np.array([c.b for c in caps])
        radius = np.array([c.radius for c in caps])
        for cam in (truth.rig.left, truth.rig.right):
            o = np.broadcast_to(np.asarray(cam.centre, dtype=float), a.shape)
            if (segment_segment(o, np.broadcast_to(top, a.shape), a, b)[0] < radius).any():
                return True
        return False

    def finish(self) -> list[Failure]:
        """Failures only the fragments' later history tells: slips, drops, missed receptacles."""
        over_receptacle = {(fid, round(t, 6)) for t, stage, fid in self._released if stage == "release"}
        for fs in self.world.truth.fragments():
            fid = fs.fragment.id
            for t, what in fs.history:
                if what.startswith("slipped out on lifting"):
                    self._add(t, "", "pickup_failure", fid, what)
                elif what.startswith("slipped out while carried") and "on the worksurface" in what:
                    self._add(t, "", "drop_en_route", fid, what)
                elif "landed on the worksurface" in what and (
                    what.startswith("fell off the open jaw") or (fid, round(t, 6)) in over_receptacle
                ):
                    self._add(t, "", "dropoff_failure", fid, what)
        self.failures.sort(key=lambda f: f.t)
        return self.failures


def _matches(fs: Any, p: np.ndarray) -> bool:
    """A detected point belongs to a true fragment: near its centre or inside its outline."""
    T = fs.T_world_fragment
    if np.linalg.norm(T[:2, 3] - p) <= MATCH_M:
        return True
    local = np.linalg.inv(T[:2, :2]) @ (p - T[:2, 3])
    return cv2.pointPolygonTest(fs.fragment.outline.astype(np.float32), (float(local[0]), float(local[1])), False) >= 0
