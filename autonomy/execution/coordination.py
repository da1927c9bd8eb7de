"""Coordination of the two arms (paper, Section V-C): the shared fragment allocator and the
receptacle token (the centralized planner's barrier is in ``autonomy.execution.accounting``).

The allocator is greedy, as in the paper: the left arm is given the left-most fragment no arm
holds, the right arm the right-most, one fragment per arm at a time, so that the arms work
their own sides and cross as little as possible. Only one arm at a time may move to the
receptacle: it must hold the token, and an arm that waits for it has the wait recorded.
Both are plain objects driven by the executor (no threads), with a lock so that a console
callback may query them safely.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass

from autonomy.events import (
    EventSink,
    FragmentAllocated,
    FragmentReleased,
    NullSink,
    TokenAcquired,
    TokenReleased,
)
from autonomy.kinematics import ARMS, ArmSide


@dataclass(frozen=True)
class Candidate:
    """A detected fragment the allocator may hand out: its index in the detections and world x, y [m]."""

    index: int
    x: float
    y: float


class FragmentAllocator:
    """Greedy left-most / right-most allocation, one fragment per arm at a time.

    Detections are renumbered at every look, so fragments are told apart by place: a candidate
    within ``same_m`` of a fragment the other arm holds is that fragment. A place where
    ``attempts_per_spot`` attempts failed is left alone (a false detection, or out of reach).
    """

    def __init__(self, sink: EventSink | None = None, same_m: float = 0.006, attempts_per_spot: int = 3) -> None:
        self._sink = sink or NullSink()
        self._held: dict[ArmSide, Candidate] = {}
        self._failures: list[tuple[float, float]] = []
        self.same_m = same_m
        self.attempts_per_spot = attempts_per_spot
        self._lock = threading.Lock()

    def _near(self, a: Candidate, x: float, y: float) -> bool:
        return (a.x - x) ** 2 + (a.y - y) ** 2 <= self.same_m**2

    def given_up(self, c: Candidate) -> bool:
        """True when attempts at this place failed too often for another try."""
        with self._lock:
            return sum(self._near(c, x, y) for x, y in self._failures) >= self.attempts_per_spot

    def free(self, arm: ArmSide, fragments: Sequence[Candidate]) -> list[Candidate]:
        """The candidates ``arm`` could be given: not the other arm's, not given up."""
        with self._lock:
            others = [c for a, c in self._held.items() if a != arm]
            failures = list(self._failures)
        return [
            c
            for c in fragments
            if not any(self._near(c, o.x, o.y) for o in others)
            and sum(self._near(c, x, y) for x, y in failures) < self.attempts_per_spot
        ]

    def held(self, arm: ArmSide) -> Candidate | None:
        """The fragment an arm holds, if any."""
        with self._lock:
            return self._held.get(arm)

    def request(self, arm: ArmSide, fragments: Sequence[Candidate], t: float) -> Candidate | None:
        """The fragment for ``arm`` among the current detections (None when none is free).

        An arm that already holds a fragment keeps it (it is returned again); fragments held by
        the other arm, and places given up, are not offered.
        """
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}: choose 'left' or 'right'")
        with self._lock:
            if arm in self._held:
                return self._held[arm]
        free = self.free(arm, fragments)
        if not free:
            return None
        pick = min(free, key=lambda c: c.x) if arm == "left" else max(free, key=lambda c: c.x)
        with self._lock:
            self._held[arm] = pick
        self._sink.emit(FragmentAllocated(t, arm, pick.index, pick.x, pick.y))
        return pick

    def release(self, arm: ArmSide, t: float, removed: bool) -> None:
        """The arm is done with its fragment: removed, or given back (an attempt failed there)."""
        with self._lock:
            if arm not in self._held:
                raise ValueError(f"the {arm} arm holds no fragment to release")
            c = self._held.pop(arm)
            if not removed:
                self._failures.append((c.x, c.y))
        self._sink.emit(FragmentReleased(t, arm, c.index, removed))


class ReceptacleToken:
    """Exclusive right to move to the receptacle; waits are measured in trial time [s]."""

    def __init__(self, sink: EventSink | None = None) -> None:
        self._sink = sink or NullSink()
        self._holder: ArmSide | None = None
        self._waiting_since: dict[ArmSide, float] = {}
        self.waited_s: dict[ArmSide, float] = {arm: 0.0 for arm in ARMS}
        self._lock = threading.Lock()

    @property
    def holder(self) -> ArmSide | None:
        with self._lock:
            return self._holder

    def try_acquire(self, arm: ArmSide, t: float) -> bool:
        """Take the token if it is free (or already ours); otherwise start or continue waiting."""
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}: choose 'left' or 'right'")
        with self._lock:
            if self._holder == arm:
                return True
            if self._holder is not None:
                self._waiting_since.setdefault(arm, t)
                return False
            self._holder = arm
            since = self._waiting_since.pop(arm, t)
            waited = max(t - since, 0.0)
            self.waited_s[arm] += waited
        self._sink.emit(TokenAcquired(t, arm, waited))
        return True

    def release(self, arm: ArmSide, t: float) -> None:
        """Give the token back (only its holder may)."""
        with self._lock:
            if self._holder != arm:
                raise ValueError(f"the {arm} arm does not hold the receptacle token (holder: {self._holder})")
            self._holder = None
        self._sink.emit(TokenReleased(t, arm))
