"""The supervisor review: a question holds only its arm, answers taken when they come, manual arms."""

import numpy as np
import pytest
from fakes import FakeArm, FakeClock, FakeEstimator, FakeSupervisor

from autonomy.config import ExecutionConfig, SimConfig
from autonomy.events import DetectionsReviewed, ListSink, ModeChanged, PlanReviewed
from autonomy.execution.arm_task import Move
from autonomy.execution.look import Look
from autonomy.execution.review import Review, added_fragment
from autonomy.execution.slots import ArmSlot
from autonomy.kinematics import reach_grasp
from autonomy.perception.pipeline import Detections
from autonomy.ports import ArmMode, AutoSupervisor, DetectionDecision, PlanDecision, StereoFrame
from autonomy.scene import nominal_mount

T_RCM = nominal_mount(SimConfig().rig, "left")
Q0 = reach_grasp("left", T_RCM, -0.03, 0.03, 0.0, 0.03)[1]


def slot_for(arm="left", clock=None):
    clock = clock or FakeClock()
    T = nominal_mount(SimConfig().rig, arm)
    q = reach_grasp(arm, T, 0.03 if arm == "right" else -0.03, 0.03, 0.0, 0.03)[1]
    return ArmSlot(arm, FakeArm(arm, T, q, clock), FakeEstimator(arm, T), None, True)


def look_of(points, t=5.0):
    frags = tuple(added_fragment(x, y) for x, y in points)
    blank = np.zeros((4, 4, 3), np.uint8)
    return Look(StereoFrame(blank, blank, t), Detections(t, frags, {}), t, frags, {}, 0.012)


def positions(fragments):
    return [tuple(np.round(d.centroid[:2], 6)) for d in fragments]


def test_an_answer_given_at_once_is_applied_with_its_edits():
    class Surgeon(AutoSupervisor):
        def review_detections(self, review):
            return DetectionDecision("edit", "surgeon", drop=(0,), add=((0.02, 0.04),))

    sink, slot = ListSink(), slot_for()
    shown = look_of([(-0.03, 0.03), (0.01, 0.02)]).surface
    got = Review(Surgeon(), sink, ExecutionConfig()).detections(slot, shown, 1.0)
    assert positions(got) == [(0.01, 0.02), (0.02, 0.04)] and not slot.held
    (ev,) = sink.of(DetectionsReviewed)
    assert ev.action == "edit" and ev.by == "surgeon" and len(ev.positions) == 2


def test_a_person_names_the_tissue_of_a_detection_over_what_its_colour_said():
    """Detection 0 named healthy, 1 diseased: the arms are given them with the person's word as
    certain; the question showed the colour's probabilities; naming one both ways is refused."""
    from dataclasses import replace

    class Surgeon(AutoSupervisor):
        shown = None

        def review_detections(self, review):
            Surgeon.shown = review.p_diseased
            return DetectionDecision("edit", "surgeon", healthy=(0,), diseased=(1,))

    shown = tuple(replace(d, p_diseased=p) for d, p in zip(look_of([(-0.03, 0.03), (0.01, 0.02)]).surface, (0.97, 0.3)))
    got = Review(Surgeon(), ListSink(), ExecutionConfig()).detections(slot_for(), shown, 1.0)
    assert Surgeon.shown == (0.97, 0.3)
    assert [d.p_diseased for d in got] == [0.0, 1.0] and [d.tissue for d in got] == ["healthy", "diseased"]
    # Answered later, the detections as seen now carry the person's word, not the colour's again.
    sup, slot = FakeSupervisor(), slot_for()
    review = Review(sup, ListSink(), ExecutionConfig())
    assert review.detections(slot, shown, 1.0) is None
    sup.asked[0].answer(DetectionDecision("edit", "surgeon", drop=(0,), healthy=(1,)))
    later = look_of([(-0.03, 0.03), (0.01, 0.0201)], t=9.0)
    later = replace(later, surface=tuple(replace(d, p_diseased=0.95) for d in later.surface))
    _, got = review.answered(slot, later, 9.0)
    assert positions(got) == [(0.01, 0.0201)] and [d.p_diseased for d in got] == [0.0]
    with pytest.raises(ValueError, match=r"\[0\] are named both"):
        DetectionDecision("edit", "surgeon", healthy=(0,), diseased=(0,))
    with pytest.raises(ValueError, match="go with action 'edit'"):
        DetectionDecision("approve", "surgeon", healthy=(0,))


def test_an_edit_that_drops_an_unknown_detection_is_refused():
    class Sloppy(AutoSupervisor):
        def review_detections(self, review):
            return DetectionDecision("edit", "surgeon", drop=(5,))

    with pytest.raises(ValueError, match=r"unknown indices \[5\] of 1"):
        Review(Sloppy(), ListSink(), ExecutionConfig()).detections(slot_for(), look_of([(0.0, 0.03)]).surface, 1.0)


def test_an_unanswered_question_holds_the_arm_until_the_answer_comes():
    sup, sink, slot = FakeSupervisor(), ListSink(), slot_for()
    review = Review(sup, sink, ExecutionConfig())
    first = look_of([(-0.03, 0.03), (0.01, 0.02)], t=1.0)
    assert review.detections(slot, first.surface, 1.0) is None
    assert slot.held and sink.events == []
    assert review.answered(slot, first, 2.0) is None and slot.held  # not yet
    sup.asked[0].answer(DetectionDecision("edit", "surgeon", add=((0.04, 0.05),)))
    # Answered later: the fragment at (0.01, 0.02) was taken meanwhile (no longer seen), so it
    # is left out, the other is taken as it is seen now, and the one the surgeon added stays.
    later = look_of([(-0.03, 0.0301)], t=9.0)
    held, got = review.answered(slot, later, 9.0)
    assert not slot.held and held.kind == "detections"
    assert positions(got) == [(-0.03, 0.0301), (0.04, 0.05)]
    (ev,) = sink.of(DetectionsReviewed)  # the record: what the person approved, as they saw it
    assert ev.t == 9.0 and [p[:2] for p in ev.positions] == [(-0.03, 0.03), (0.04, 0.05)]


def test_a_plan_question_is_answered_later_and_a_withdrawn_one_is_told():
    sup, sink, slot = FakeSupervisor(), ListSink(), slot_for()
    review = Review(sup, sink, ExecutionConfig())
    move = Move("approach", T_RCM, 0.002, 0.05, None)
    path = np.repeat(Q0[None], 3, 0)
    assert review.plan(slot, path, move, np.eye(4), 1.0) is None and slot.held
    sup.asked[0].answer(PlanDecision("approve", "surgeon"))
    held, decision = review.answered(slot, look_of([]), 4.0)
    assert decision.action == "approve" and held.stage == "approach" and np.array_equal(held.path, path)
    assert [(e.t, e.action, e.by) for e in sink.of(PlanReviewed)] == [(4.0, "approve", "surgeon")]
    assert review.plan(slot, path, move, np.eye(4), 5.0) is None
    review.withdraw(slot)
    assert sup.asked[1].withdrawn and not slot.held


def test_a_manual_arm_is_not_asked_about_its_own_target():
    sup, sink, slot = FakeSupervisor(), ListSink(), slot_for()
    slot.mode, slot.mode_by = "manual", "operator"
    move = Move("manual", T_RCM, 0.001, 0.05, None)
    decision = Review(sup, sink, ExecutionConfig()).plan(slot, np.repeat(Q0[None], 3, 0), move, np.eye(4), 1.0)
    assert decision.action == "approve" and decision.by == "operator (by hand)" and sup.asked == []


def test_taking_an_arm_by_hand_is_an_event_and_drops_its_question():
    sup, sink = FakeSupervisor(), ListSink()
    slots = {"left": slot_for("left"), "right": slot_for("right")}
    review = Review(sup, sink, ExecutionConfig())
    review.detections(slots["right"], (), 1.0)
    sup.modes["right"] = ArmMode("manual", None, None, "operator")
    manual = review.modes(slots, 2.0, lambda arm, jaws: None)
    assert list(manual) == ["right"] and not slots["right"].held and sup.asked[0].withdrawn
    assert [(e.arm, e.mode, e.by) for e in sink.of(ModeChanged)] == [("right", "manual", "operator")]
    sup.modes["right"] = ArmMode()
    review.modes(slots, 3.0, lambda arm, jaws: None)
    assert [e.mode for e in sink.of(ModeChanged)] == ["manual", "auto"]


def test_modes_passed_between_two_looks_are_each_recorded_and_the_newest_is_acted_on():
    class Quick(FakeSupervisor):
        def passed_modes(self, arm):
            return (ArmMode("manual", None, None, "operator"), ArmMode()) if arm == "right" else ()

    sup, sink = Quick(), ListSink()
    sup.modes["right"] = ArmMode("manual", np.eye(4), None, "operator")
    slots = {"left": slot_for("left"), "right": slot_for("right")}
    slots["right"].kept["home"] = object()  # planned by autonomy before the person took the arm
    manual = Review(sup, sink, ExecutionConfig()).modes(slots, 2.0, lambda arm, jaws: None)
    assert [(e.arm, e.mode) for e in sink.of(ModeChanged)] == [
        ("right", "manual"),
        ("right", "auto"),
        ("right", "manual"),
    ]
    assert manual["right"].target is not None and slots["right"].mode == "manual" and slots["right"].kept == {}


def test_a_fragment_in_low_jaws_is_judged_from_halfway_along_them_not_from_the_gripper():
    """A look does not offer a detection that lies under an arm's low jaws, judged from halfway
    along them, where a held fragment is: one just inside ``under_jaws_m`` of that point, on the
    jaws' far side, is not offered though it lies beyond ``under_jaws_m`` of the gripper's origin
    (on held-out seed 10002 a fragment being lifted was given to the other arm so); one farther
    along is."""
    from types import SimpleNamespace

    from fakes import FakeCamera

    from autonomy.execution.look import Looker
    from autonomy.harness.rig_calibration import KNOWN_RIGS
    from autonomy.kinematics import JAW_LENGTH
    from autonomy.perception.calibration import StereoCalibration
    from autonomy.perception.markers import GripperDetection
    from autonomy.sim.scene_gen import generate_scene

    cfg, clock = ExecutionConfig(), FakeClock()
    q = reach_grasp("left", T_RCM, -0.03, 0.03, 0.0, 0.01)[1]  # jaw tips 1 cm over the surface
    slot = ArmSlot("left", FakeArm("left", T_RCM, q, clock), FakeEstimator("left", T_RCM), None, True)
    T = slot.est.estimate(slot.driver.joints())
    assert T[2, 3] < cfg.under_jaws_z_m  # the jaws are low
    origin, mid = T[:2, 3], (T[:3, 3] + T[:3, 0] * 0.5 * JAW_LENGTH)[:2]
    u = (mid - origin) / np.linalg.norm(mid - origin)
    assert np.linalg.norm(mid - origin) > 0.0015
    inside = mid + u * (cfg.under_jaws_m - 0.001)  # 11 mm past the midpoint, over 12 mm from the origin
    beyond = mid + u * (cfg.under_jaws_m + 0.004)
    assert np.linalg.norm(inside - origin) > cfg.under_jaws_m
    frags = tuple(added_fragment(float(x), float(y)) for x, y in (inside, beyond))
    det = Detections(0.0, frags, {"left": GripperDetection("left", None, reason="not looked for")})
    calib = StereoCalibration.load(KNOWN_RIGS / "sim-stereo-2014-1280x960.json")
    perception = SimpleNamespace(detect=lambda frame: replace_t(det, frame.t), calib=calib)
    rec = generate_scene(SimConfig().scene, 0).receptacle
    looker = Looker(FakeCamera(clock), perception, clock, rec, cfg, ListSink())
    look = looker.look({"left": slot}, set())
    assert positions(look.choices()) == [tuple(np.round(beyond, 6))]
    # The fake camera's blank frames show no surface to measure: the plane is kept, and why is
    # said; the next looks try again, three in all.
    assert look.relief is None and "too few worksurface points" in (looker.survey_note or "")
    for _ in range(3):
        looker.look({"left": slot}, set())
    failed = [e for e in looker.sink.events if type(e).__name__ == "SurfaceSurveyed"]
    assert [e.outcome for e in failed] == ["failed"] * 3 and looker.surveys == 3


def replace_t(det, t):
    from dataclasses import replace

    return replace(det, t=t, timings={"total": 0.001})
