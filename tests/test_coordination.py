"""The fragment allocator and the receptacle token, alone and under contention."""

import pytest

from autonomy.events import FragmentAllocated, FragmentReleased, ListSink, TokenAcquired
from autonomy.execution.coordination import Candidate, FragmentAllocator, ReceptacleToken

FRAGS = [Candidate(0, 0.01, 0.02), Candidate(1, -0.03, 0.0), Candidate(2, 0.04, 0.03), Candidate(3, -0.01, 0.05)]


def test_left_gets_the_left_most_and_right_the_right_most():
    alloc = FragmentAllocator()
    assert alloc.request("left", FRAGS, 0.0).index == 1
    assert alloc.request("right", FRAGS, 0.0).index == 2


def test_one_fragment_per_arm_at_a_time_and_never_the_other_arms():
    sink = ListSink()
    alloc = FragmentAllocator(sink)
    first = alloc.request("left", FRAGS, 0.0)
    assert alloc.request("left", FRAGS, 1.0) == first  # asking again returns what it holds
    # Only the left arm's fragment remains: the right arm gets nothing.
    assert alloc.request("right", [first], 1.0) is None
    alloc.release("left", 2.0, removed=True)
    assert alloc.held("left") is None
    assert [type(e) for e in sink.events] == [FragmentAllocated, FragmentReleased]
    assert sink.events[1].removed is True


def test_contention_for_the_last_fragment_goes_to_the_first_to_ask():
    alloc = FragmentAllocator()
    last = [Candidate(7, 0.0, 0.0)]
    assert alloc.request("right", last, 0.0).index == 7
    assert alloc.request("left", last, 0.0) is None
    alloc.release("right", 1.0, removed=False)  # a failed grasp gives it back
    assert alloc.request("left", last, 1.0).index == 7


def test_releasing_nothing_or_an_unknown_arm_is_refused():
    alloc = FragmentAllocator()
    with pytest.raises(ValueError, match="holds no fragment"):
        alloc.release("left", 0.0, removed=True)
    with pytest.raises(ValueError, match="unknown arm"):
        alloc.request("middle", FRAGS, 0.0)


def test_the_token_is_exclusive_and_waits_are_accounted():
    sink = ListSink()
    token = ReceptacleToken(sink)
    assert token.try_acquire("left", 10.0)
    assert not token.try_acquire("right", 11.0)  # starts waiting at 11 s
    assert not token.try_acquire("right", 12.5)
    token.release("left", 14.0)
    assert token.try_acquire("right", 14.0)
    assert token.waited_s == {"left": 0.0, "right": pytest.approx(3.0)}
    acquired = sink.of(TokenAcquired)
    assert [(e.arm, e.waited_s) for e in acquired] == [("left", 0.0), ("right", pytest.approx(3.0))]
    with pytest.raises(ValueError, match="does not hold"):
        token.release("left", 15.0)


def test_fragments_are_told_apart_by_place_across_looks():
    alloc = FragmentAllocator()
    assert alloc.request("left", [Candidate(0, -0.03, 0.02), Candidate(1, 0.03, 0.02)], 0.0).index == 0
    # The next look numbers them differently: the right arm is not offered the left arm's fragment.
    relook = [Candidate(0, 0.031, 0.021), Candidate(1, -0.0302, 0.0199)]
    assert alloc.request("right", relook, 1.0).x == pytest.approx(0.031)
    alloc.release("right", 2.0, removed=True)
    assert alloc.request("right", [Candidate(0, -0.0301, 0.02)], 2.0) is None


def test_a_place_is_given_up_after_repeated_failures():
    alloc = FragmentAllocator(attempts_per_spot=2)
    spot = [Candidate(0, 0.0, 0.03)]
    for t in (0.0, 1.0):
        assert alloc.request("left", spot, t) is not None
        alloc.release("left", t + 0.5, removed=False)
    assert alloc.given_up(spot[0]) and alloc.request("left", spot, 2.0) is None
    assert alloc.request("left", [Candidate(0, 0.02, 0.03)], 2.0) is not None  # elsewhere is fine


def test_the_planner_barrier_charges_the_early_arm_its_wait():
    from autonomy.events import ArmWaited
    from autonomy.execution.accounting import PlannerBarrier

    sink = ListSink()
    barrier = PlannerBarrier(sink)
    barrier.arrive("left", 10.0)  # left finished its step first
    barrier.arrive("right", 12.5)
    assert barrier.waiting() == ["left", "right"]
    assert barrier.release(12.5) == {"left": pytest.approx(2.5), "right": 0.0}
    barrier.arrive("right", 20.0)
    barrier.arrive("left", 21.0)
    barrier.release(21.0)
    assert barrier.waited_s == {"left": pytest.approx(2.5), "right": pytest.approx(1.0)}
    assert [(e.arm, e.seconds) for e in sink.of(ArmWaited)] == [
        ("left", pytest.approx(2.5)),
        ("right", pytest.approx(1.0)),
    ]
    barrier.arrive("left", 30.0)
    with pytest.raises(ValueError, match="already waits"):
        barrier.arrive("left", 30.5)
    with pytest.raises(ValueError, match="before an arm has asked"):
        barrier.release(29.0)
