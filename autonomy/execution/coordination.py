"""Coordination of the two arms (paper, Section IV): the shared fragment allocator and the
receptacle token.

The allocator is greedy, as in the paper: the left arm is given the left-most fragment no arm
holds, the right arm the right-most, one fragment per arm at a time, so that the arms work
their own sides and cross as little as possible. Only one arm at a time may move to the
receptacle: it must hold the token, and an arm that waits for it has the wait recorded.
Both are plain objects driven by the trial loop (no threads), with a lock so that a console
callback may query them safely.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass

from autonomy.events import EventSink, FragmentAllocated, FragmentReleased, NullSink, TokenAcquired, TokenReleased
from autonomy.kinematics import ARMS, ArmSide


@dataclass(frozen=True)
class Candidate:
    """A detected fragment the allocator may hand out: its index in the detections and world x, y [m]."""

    index: int
    x: float
    y: float


class FragmentAllocator:
    """Greedy left-most / right-most allocation, one fragment per arm at a time."""

    def __init__(self, sink: EventSink | None = None) -> None:
        self._sink = sink or NullSink()
        self._held: dict[ArmSide, Candidate] = {}
        self._lock = threading.Lock()

    def held(self, arm: ArmSide) -> Candidate | None:
        """The fragment an arm holds, if any."""
        with self._lock:
            return self._held.get(arm)

    def request(self, arm: ArmSide, fragments: Sequence[Candidate], t: float) -> Candidate | None:
        """The fragment for ``arm`` among the current detections (None when none is free).

        An arm that already holds a fragment keeps it (it is returned again); fragments held by
        the other arm are not offered.
        """
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}: choose 'left' or 'right'")
        with self._lock:
            if arm in self._held:
                return self._held[arm]
            taken = {c.index for a, c in self._held.items() if a != arm}
            free = [c for c in fragments if c.index not in taken]
            if not free:
                return None
            pick = min(free, key=lambda c: c.x) if arm == "left" else max(free, key=lambda c: c.x)
            self._held[arm] = pick
        self._sink.emit(FragmentAllocated(t, arm, pick.index, pick.x, pick.y))
        return pick

    def release(self, arm: ArmSide, t: float, removed: bool) -> None:
        """The arm is done with its fragment: removed, or given back for another try."""
        with self._lock:
            if arm not in self._held:
                raise ValueError(f"the {arm} arm holds no fragment to release")
            c = self._held.pop(arm)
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
