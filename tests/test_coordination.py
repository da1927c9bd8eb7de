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
