"""Supervision modes: what a person is asked under each, and the approved corridors of confirm-plans."""

from __future__ import annotations

import queue
import threading

import numpy as np
import pytest

from autonomy.config import RigConfig
from autonomy.execution.corridor import Corridors, distance_to_polyline
from autonomy.kinematics import fk, reach_grasp, tip_positions
from autonomy.ports import DetectionReview, PlanReview
from autonomy.scene import nominal_mount
from server.supervision import TrialSideSupervisor

T_RCM = {"left": nominal_mount(RigConfig(), "left")}


def test_distance_to_a_polyline_matches_a_dense_sampling_of_it():
    rng = np.random.default_rng(4)
    line = np.cumsum(rng.normal(0, 0.01, (6, 3)), axis=0)
    pts = rng.normal(0, 0.02, (40, 3))
    dense = np.vstack([a + s * (b - a) for a, b in zip(line[:-1], line[1:]) for s in np.linspace(0, 1, 2001)])
    brute = np.min(np.linalg.norm(pts[:, None] - dense[None], axis=2), axis=1)
    np.testing.assert_allclose(distance_to_polyline(pts, line), brute, atol=2e-7)
    assert distance_to_polyline(pts[:1], line[:1])[0] == pytest.approx(np.linalg.norm(pts[0] - line[0]))


def _path(x: float, y: float, z0: float = 0.06, z1: float = 0.02) -> np.ndarray:
    """A joint path (8, 6) of the left arm going down from z0 to z1 over (x, y) [m]."""
    return np.array([reach_grasp("left", T_RCM["left"], x, y, np.pi / 2, z)[1] for z in np.linspace(z0, z1, 8)])


def test_tip_positions_are_forward_kinematics_of_each_waypoint():
    P = _path(0.01, 0.02)
    tips = tip_positions(P, "left", T_RCM["left"])
    np.testing.assert_allclose(tips[3], (T_RCM["left"] @ fk(P[3], "left"))[:3, 3])
    T_end = reach_grasp("left", T_RCM["left"], 0.01, 0.02, np.pi / 2, 0.02)[0]
    np.testing.assert_allclose(tips[-1], T_end[:3, 3], atol=1e-9)


class Person:
    """Answers the trial's questions from another thread, and counts them."""

    def __init__(self, action: str = "approve") -> None:
        self.ask, self.answer, self.modes = queue.Queue(), queue.Queue(), queue.Queue()
        self.stop = threading.Event()
        self.action, self.asked = action, []
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while True:
            q = self.ask.get()
            self.asked.append(q["kind"])
            self.answer.put({"id": q["id"], "action": self.action, "by": "surgeon"})

    def supervisor(self, mode: str) -> TrialSideSupervisor:
        return TrialSideSupervisor(mode, self.stop, self.ask, self.answer, self.modes, T_RCM)


def answer(question, timeout_s: float = 10.0):
    """The decision on a question, once the person in the other thread has given it."""
    import time

    t0 = time.monotonic()
    while (d := question.decision()) is None:
        assert time.monotonic() - t0 < timeout_s, "no answer came"
        time.sleep(0.005)
    return d


def _plan(path: np.ndarray) -> PlanReview:
    return PlanReview("left", path, np.eye(4), np.eye(4), 0.0)


def test_each_supervision_mode_asks_what_it_says():
    det = DetectionReview("left", ((0.0, 0.0, 0.0),), 0.0)
    for mode, want in (
        ("auto", []),
        ("confirm-detections", ["detections"]),
        ("confirm-plans", ["detections", "plan"]),
        ("supervised", ["detections", "plan", "plan"]),
    ):
        person = Person()
        sup = person.supervisor(mode)
        assert answer(sup.ask_detections(det)).action == "approve"
        for _ in range(2):  # the same plan twice: confirm-plans asks once, supervised twice
            assert answer(sup.ask_plan(_plan(_path(0.0, 0.0)))).action == "approve"
        assert person.asked == want, mode
    with pytest.raises(ValueError, match="supervision is one of"):
        Person().supervisor("sometimes")


def test_a_replan_inside_an_approved_corridor_passes_and_one_outside_asks_again():
    person = Person()
    sup = person.supervisor("confirm-plans")
    assert answer(sup.ask_plan(_plan(_path(0.0, 0.0)))).by == "surgeon"
    inside = answer(sup.ask_plan(_plan(_path(0.003, 0.0, 0.05))))  # 3 mm aside, from lower down: the MPC's replan
    assert (inside.action, inside.by) == ("approve", "corridor")
    outside = answer(sup.ask_plan(_plan(_path(0.008, 0.0))))  # 8 mm aside: leaves the 5 mm corridor
    assert outside.by == "surgeon" and person.asked == ["plan", "plan"]
    person.action = "reject"
    assert answer(sup.ask_plan(_plan(_path(0.02, 0.0)))).action == "reject"
    person.action = "approve"
    sup.corridors.clear()
    assert answer(sup.ask_plan(_plan(_path(0.0, 0.0)))).by == "surgeon"  # nothing approved stands any more


def test_a_corridor_radius_is_positive():
    with pytest.raises(ValueError, match="positive"):
        Corridors(0.0)
