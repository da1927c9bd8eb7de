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
    for _ in range(200):
        if server.pending():
            break
        threading.Event().wait(0.01)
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
    for _ in range(200):
        if server.pending():
            break
        threading.Event().wait(0.01)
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
