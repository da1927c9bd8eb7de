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


def test_a_token_per_side_lets_both_arms_over_the_receptacle_and_each_gives_back_its_own():
    sink = ListSink()
    token = ReceptacleToken(sink, per_side=True)
    assert token.try_acquire("left", 10.0) and token.try_acquire("right", 11.0)
    assert token.holds("left") and token.holds("right") and token.holder is None
    assert token.waited_s == {"left": 0.0, "right": 0.0}
    token.release("left", 12.0)
    assert not token.holds("left") and token.holds("right")
    with pytest.raises(ValueError, match="does not hold its side"):
        token.release("left", 13.0)
    assert [(e.arm, e.t) for e in sink.of(TokenAcquired)] == [("left", 10.0), ("right", 11.0)]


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


# ---- the planned allocation ----------------------------------------------------------------
DROPS = {"left": (-0.025, -0.05, 0.03), "right": (0.025, -0.05, 0.03)}


def _makespan(alloc, arm, pick, free, start, other_left):
    """By brute force over every assignment of the rest to the two arms, with the shares not
    crossing: the longer share's travel [m] when ``arm`` takes ``pick`` first from ``start``."""
    import itertools

    other = "right" if arm == "left" else "left"
    rest = [c for c in free if c is not pick]
    best = float("inf")
    for side in itertools.product((arm, other), repeat=len(rest)):
        mine = [pick] + [c for c, s in zip(rest, side) if s == arm]
        theirs = [c for c, s in zip(rest, side) if s == other]
        left, right = (mine, theirs) if arm == "left" else (theirs, mine)
        if left and right and max(c.x for c in left) > min(c.x for c in right):
            continue  # crossing shares
        # the arm's own share: best first from here, the others from its drop point
        own = min(alloc.cost(arm, f, start) + sum(alloc.cost(arm, c) for c in mine if c is not f) for f in mine)
        best = min(best, max(own, other_left + sum(alloc.cost(other, c) for c in theirs)))
    return best


def test_the_planned_allocator_gives_the_fragment_of_the_split_that_ends_soonest():
    """Against brute force over every non-crossing split of random scenes: the fragment given
    leads to the least longest share (of tip travel), whichever arm asks."""
    import numpy as np

    from autonomy.execution.coordination import PlannedAllocator

    rng = np.random.default_rng(4)
    for trial in range(40):
        n = int(rng.integers(2, 8))
        free = [Candidate(k, float(x), float(y)) for k, (x, y) in enumerate(rng.uniform(-0.1, 0.1, (n, 2)))]
        alloc = PlannedAllocator(DROPS)
        arm = "left" if trial % 2 else "right"
        start = tuple(rng.uniform(-0.05, 0.05, 3))
        pick = alloc.request(arm, free, 0.0, start)
        best = min(_makespan(alloc, arm, c, free, start, 0.0) for c in free)
        assert _makespan(alloc, arm, pick, free, start, 0.0) == pytest.approx(best, abs=1e-9)


def test_the_planned_allocator_never_reaches_across_the_other_arms_share_and_alone_takes_the_best_first():
    from autonomy.execution.coordination import PlannedAllocator

    row = [Candidate(k, x, 0.03) for k, x in enumerate((-0.08, -0.05, -0.02, 0.01, 0.04, 0.07))]
    alloc = PlannedAllocator(DROPS)
    a = alloc.request("left", row, 0.0, (-0.06, 0.0, 0.05))
    b = alloc.request("right", row, 0.0, (0.06, 0.0, 0.05))
    assert a.x < b.x  # each on its own side
    # One arm alone: the fragment it takes first is the one that saves most from where it is
    # (every later one starts from its drop point, so only the first is a choice).
    alone = PlannedAllocator(DROPS, arms=("left",))
    here = (0.07, 0.03, 0.02)
    first = alone.request("left", row, 0.0, here)
    assert first.index == min(row, key=lambda c: alone.cost("left", c, here) - alone.cost("left", c)).index
    with pytest.raises(ValueError, match="allocation"):
        from dataclasses import replace

        from autonomy.config import ExecutionConfig

        replace(ExecutionConfig(), allocation="random")
