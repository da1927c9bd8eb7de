"""The trial's side of supervision over queues: questions that do not block, every mode change seen."""

import queue
import threading

import numpy as np
import pytest

from autonomy.ports import ArmMode, PlanReview
from server.supervision import ServerSideSupervisor, TrialSideSupervisor


def pair(mode="supervised"):
    ask, answer, modes = queue.Queue(), queue.Queue(), queue.Queue()
    trial = TrialSideSupervisor(mode, threading.Event(), ask, answer, modes)
    return trial, ServerSideSupervisor(ask, answer, modes)


def test_a_question_does_not_block_and_its_answer_is_taken_when_it_comes():
    from autonomy.ports import PlanDecision

    trial, server = pair()
    q = trial.ask_plan(PlanReview("left", np.zeros((2, 6)), np.eye(4), np.eye(4), 1.0))
    assert q.decision() is None  # returns at once: nobody has answered
    _waiting(server)
    (item,) = server.pending()
    server.decide(item.id, PlanDecision("approve", "surgeon"))
    assert q.decision() == PlanDecision("approve", "surgeon")
    assert q.decision() == PlanDecision("approve", "surgeon")  # kept once taken
    server.close()


def test_an_arm_taken_and_handed_back_between_two_looks_is_seen_both_ways():
    trial, server = pair("auto")
    server.set_mode("right", ArmMode("manual", None, None, "operator"))
    server.set_mode("right", ArmMode("manual", np.eye(4), None, "operator"))  # a target, same mode
    server.set_mode("right", ArmMode())
    assert trial.arm_mode("right").mode == "auto"  # the newest word is what the arm does ...
    passed = trial.passed_modes("right")  # ... and what came before it is kept for the record
    assert [m.mode for m in passed] == ["manual", "manual"] and passed[1].target is not None
    assert trial.passed_modes("right") == () and trial.arm_mode("right").mode == "auto"
    assert trial.arm_mode("left").mode == "auto" and trial.passed_modes("left") == ()
    server.close()


def test_an_arm_halted_for_a_fault_is_put_to_a_person_even_in_auto_supervision():
    from autonomy.ports import FaultDecision, FaultReview

    trial, server = pair("auto")
    q = trial.ask_fault(FaultReview("left", "the gripper was seen 11 mm from where its encoders put it", 8.0))
    assert q.decision() is None
    _waiting(server)
    (item,) = server.pending()
    assert item.kind == "fault" and "11 mm" in item.content["why"]
    server.decide(item.id, FaultDecision("approve", "surgeon", "cable checked"))
    assert q.decision() == FaultDecision("approve", "surgeon", "cable checked")
    server.close()


@pytest.mark.parametrize("supervision", ["auto", "confirm-detections"])
def test_an_arm_backed_off_after_failed_plans_is_put_to_a_person_who_supervises(supervision):
    from autonomy.ports import FaultDecision, FaultReview

    trial, server = pair(supervision)
    q = trial.ask_fault(FaultReview("right", "no plan to the approach pose, three times", 12.0, "stuck"))
    if supervision == "auto":  # nobody watches: it goes on at once, and nothing waits on the server
        decision = q.decision()
        assert decision is not None and decision.action == "approve" and decision.by == "auto"
        threading.Event().wait(0.1)
        assert server.pending() == []
    else:
        assert q.decision() is None
        for _ in range(200):
            if server.pending():
                break
            threading.Event().wait(0.01)
        (item,) = server.pending()
        assert item.kind == "fault" and item.content["kind"] == "stuck" and item.arm == "right"
        server.decide(item.id, FaultDecision("reject", "surgeon", "kept backed off"))
        assert q.decision() == FaultDecision("reject", "surgeon", "kept backed off")
    server.close()


def test_a_fault_review_of_an_unknown_kind_is_refused():
    from autonomy.ports import FaultReview

    with pytest.raises(ValueError, match="'fault' or 'stuck'"):
        FaultReview("left", "why", 1.0, "bored")  # type: ignore[arg-type]


def _waiting(server, n=1):
    for _ in range(300):
        if len(server.pending()) >= n:
            break
        threading.Event().wait(0.01)
    return server.pending()


def test_per_fragment_asks_once_per_fragment_with_its_detection_on_the_camera_image():
    """The rule: detections are not asked as a set; a fragment's first plan is (with the detection
    drawn on the image); approved, every later plan about that fragment passes, as does a move
    to a safe pose; a plan about another fragment is asked."""
    from autonomy.camera import CameraModel
    from autonomy.events import ListSink, SupervisionChanged
    from autonomy.ports import DetectionReview, PlanDecision

    ask, answer, modes = queue.Queue(), queue.Queue(), queue.Queue()
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    T_world_left = np.array([[1.0, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0.3], [0, 0, 0, 1]])  # looking down
    cam = CameraModel(K, np.zeros(5), T_world_left, 640, 480)
    trial = TrialSideSupervisor("per-fragment", threading.Event(), ask, answer, modes, camera=cam)
    server = ServerSideSupervisor(ask, answer, modes)
    square = np.array([[0.01, 0.02], [0.02, 0.02], [0.02, 0.03], [0.01, 0.03]])
    image = np.zeros((480, 640, 3), np.uint8)
    shown = DetectionReview(
        "left", ((0.015, 0.025, 0.004), (-0.03, 0.0, 0.004)), 1.0, (square, square - 0.04), (image, image)
    )
    assert trial.ask_detections(shown).decision().by == "per-fragment"  # not asked as a set
    path = np.zeros((3, 6))

    def plan(stage, toward):
        return trial.ask_plan(PlanReview("left", path, np.eye(4), np.eye(4), 2.0, stage, toward))

    q = plan("approach", (0.015, 0.025))
    assert q.decision() is None
    (item,) = _waiting(server)
    c = item.content
    assert c["fragment"] == 0 and c["stage"] == "approach" and c["images"] is True
    (outline,) = c["outlines_px"]  # the fragment's own detection alone, in the JPEG's pixels
    import cv2

    T_cw = np.linalg.inv(T_world_left)
    rvec, _ = cv2.Rodrigues(T_cw[:3, :3])
    px, _ = cv2.projectPoints(np.column_stack([square, np.full(4, 0.004)]), rvec, T_cw[:3, 3], K, np.zeros(5))
    expected = px.reshape(-1, 2) * (480 / 640)  # OpenCV's projection, at the JPEG's scale
    assert outline["index"] == 0 and np.allclose(outline["px"], expected, atol=0.06)
    assert server.image(item.id, "left")[:2] == b"\xff\xd8"  # a JPEG
    server.decide(item.id, PlanDecision("approve", "surgeon"))
    assert q.decision().action == "approve"
    assert plan("descend", (0.016, 0.024)).decision().note == "the fragment was approved"
    assert plan("carry", (0.015, 0.025)).decision().by == "per-fragment"
    assert plan("home", None).decision().by == "per-fragment"
    assert plan("approach", (-0.03, 0.0)).decision() is None  # another fragment: asked
    # A change of mode during the trial is taken at the next question, and recorded.
    sink = ListSink()
    trial.bind(sink, None)
    server.set_supervision("operator (api)", "auto", 0.008)
    assert plan("approach", (0.05, 0.05)).decision().by == "auto"
    (changed,) = [e for e in sink.events if isinstance(e, SupervisionChanged)]
    assert changed.supervision == "auto" and changed.corridor_m == 0.008 and changed.by == "operator (api)"
    with pytest.raises(ValueError, match="supervision is one of"):
        server.set_supervision("x", "lenient")
    server.close()


def test_a_page_waits_for_the_next_change_of_what_is_pending():
    from autonomy.ports import PlanDecision

    trial, server = pair("supervised")
    v0 = server.version
    t0 = threading.Event()
    assert server.wait_change(v0, 0.05) == v0  # nothing changed: back after the timeout
    got = []
    waiter = threading.Thread(target=lambda: got.append(server.wait_change(v0, 10.0)))
    waiter.start()
    trial.ask_plan(PlanReview("left", np.zeros((2, 6)), np.eye(4), np.eye(4), 1.0))
    waiter.join(timeout=5)
    assert got and got[0] > v0 and len(server.pending()) == 1 and not t0.is_set()
    (item,) = server.pending()
    assert item.created > 0 and item.waited_s() >= 0
    v1 = server.version
    server.decide(item.id, PlanDecision("approve", "surgeon"))
    assert server.wait_change(v1, 1.0) > v1
    server.close()
