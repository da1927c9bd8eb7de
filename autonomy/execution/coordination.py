"""Coordination of the two arms (paper, Section V-C): the shared fragment allocator and the
receptacle token (the centralized planner's barrier is in ``autonomy.execution.accounting``).

The allocator is greedy, as in the paper: the left arm is given the left-most fragment no arm
holds, the right arm the right-most, one fragment per arm at a time, so that the arms work
their own sides and cross as little as possible. ``PlannedAllocator`` (ours) instead gives the
fragment with which the split of all that is left ends soonest (an assignment of the fragments
to the arms by their tip travel, searched whole). Only one arm at a time may move to the
receptacle: it must hold the token, and an arm that waits for it has the wait recorded.
Both are plain objects driven by the executor (no threads), with a lock so that a console
callback may query them safely.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass

from autonomy.config import ExecutionConfig
from autonomy.events import (
    EventSink,
    FragmentAllocated,
    FragmentReleased,
    NullSink,
    TokenAcquired,
    TokenReleased,
)
from autonomy.kinematics import ARMS, ArmSide
from autonomy.scene import Receptacle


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
        self._since: dict[ArmSide, float] = {}  # when each arm was given the fragment it holds [s]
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

    def request(
        self, arm: ArmSide, fragments: Sequence[Candidate], t: float, at: Sequence[float] | None = None
    ) -> Candidate | None:
        """The fragment for ``arm`` among the current detections (None when none is free).

        An arm that already holds a fragment keeps it (it is returned again); fragments held by
        the other arm, and places given up, are not offered. ``at``: the arm's jaw tip now
        (world [m]), for an allocator that weighs the travel.
        """
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}: choose 'left' or 'right'")
        with self._lock:
            if arm in self._held:
                return self._held[arm]
        free = self.free(arm, fragments)
        if not free:
            return None
        pick = self._pick(arm, free, t, at)
        with self._lock:
            self._held[arm] = pick
            self._since[arm] = t
        self._sink.emit(FragmentAllocated(t, arm, pick.index, pick.x, pick.y))
        return pick

    def _pick(self, arm: ArmSide, free: list[Candidate], t: float, at: Sequence[float] | None) -> Candidate:
        """The paper's rule: the left arm's left-most, the right arm's right-most."""
        return min(free, key=lambda c: c.x) if arm == "left" else max(free, key=lambda c: c.x)

    def release(self, arm: ArmSide, t: float, removed: bool) -> None:
        """The arm is done with its fragment: removed, or given back (an attempt failed there)."""
        with self._lock:
            if arm not in self._held:
                raise ValueError(f"the {arm} arm holds no fragment to release")
            c = self._held.pop(arm)
            if not removed:
                self._failures.append((c.x, c.y))
        self._sink.emit(FragmentReleased(t, arm, c.index, removed))


class PlannedAllocator(FragmentAllocator):
    """Gives ``arm`` the fragment with which everything left is cleared soonest.

    Each fragment's cost to an arm is its tip's travel [m]: from where it is (the first) or from
    its drop point over the receptacle (every later one) to over the fragment, and on to its
    drop point, plus the same descent and lift for all. Every split of the free fragments into a
    left and a right share (never crossing: arms that reach past each other wait on each other)
    is weighed, with the other arm's fragment under way counted as its travel not yet done (by
    the time it has held it, at the pace its earlier fragments went), and ``arm`` takes the
    fragment of its share that saves most by being first, of the split whose longer share is
    the shortest (ties: the least travel in all, then the paper's rule).
    """

    def __init__(
        self,
        drops: dict[ArmSide, tuple[float, float, float]],
        arms: Sequence[ArmSide] = ARMS,
        sink: EventSink | None = None,
        same_m: float = 0.006,
        attempts_per_spot: int = 3,
        fixed_m: float = 0.064,
    ) -> None:
        super().__init__(sink, same_m, attempts_per_spot)
        self.drops = drops
        self.arms = tuple(arms)
        self.fixed_m = fixed_m  # the descent, lift and the jaws' time, as tip travel [m]: the same for every fragment
        self._cost: dict[ArmSide, float] = {}  # the travel of the fragment each arm holds [m]
        self._pace: list[float] = [0.0, 0.0]  # seconds and metres of fragments done

    def cost(self, arm: ArmSide, c: Candidate, start: Sequence[float] | None = None) -> float:
        """Tip travel for ``arm`` to take ``c`` and drop it [m], from ``start`` (default: its drop point)."""
        d = self.drops[arm]
        p = d if start is None else start
        z = 0.0  # fragments lie on the surface; the heights' differences are alike for all
        return math.dist(p, (c.x, c.y, z)) + math.dist((c.x, c.y, z), d) + self.fixed_m

    def _remaining(self, other: ArmSide, t: float) -> float:
        """The other arm's travel still to go on the fragment it holds [m]."""
        c = self._held.get(other)
        if c is None:
            return 0.0
        total = self._cost.get(other, self.cost(other, c))
        seconds, metres = self._pace
        if metres <= 0 or seconds <= 0:
            return total / 2  # no pace known yet: half done, on average
        return max(total - (t - self._since.get(other, t)) * metres / seconds, 0.0)

    def _pick(self, arm: ArmSide, free: list[Candidate], t: float, at: Sequence[float] | None) -> Candidate:
        others = [a for a in self.arms if a != arm]
        with self._lock:
            rem = {o: self._remaining(o, t) for o in others}
            held = [self._held[o] for o in others if o in self._held]
        first = {c.index: self.cost(arm, c, at) for c in free}
        later = {(a, c.index): self.cost(a, c) for a in (arm, *others) for c in free}
        greedy = super()._pick(arm, free, t, at)

        def share(block: list[Candidate]) -> tuple[float, Candidate]:
            """This arm's time for a block, taking first the fragment that saves most from here."""
            f = min(block, key=lambda c: (first[c.index] - later[(arm, c.index)], c is not greedy))
            return first[f.index] + sum(later[(arm, c.index)] for c in block if c is not f), f

        if not others:  # one arm: the order matters only for the first (from here)
            return share(free)[1]
        o = others[0]
        row = sorted(free, key=lambda c: c.x)  # the arms' shares never cross: the left arm's all left of the right's
        best: tuple[tuple[float, float, bool], Candidate] | None = None
        for k, side_of_held in [(k, True) for k in range(len(row) + 1)] + [(k, False) for k in range(len(row) + 1)]:
            if not side_of_held and best is not None:
                break  # a split on its own side of the other arm's fragment was found: no need to cross
            mine_block, their_block = (row[:k], row[k:]) if arm == "left" else (row[k:], row[:k])
            if not mine_block:
                continue
            # the fragment the other arm works on is in its share: this one stays on its own side of it
            if side_of_held and any((c.x > h.x) == (arm == "left") for c in mine_block for h in held):
                continue
            mine, pick = share(mine_block)
            theirs = rem[o] + sum(later[(o, c.index)] for c in their_block)
            score = (round(max(mine, theirs), 9), round(mine + theirs, 9), pick is not greedy)
            if best is None or score < best[0]:
                best = (score, pick)
        assert best is not None
        with self._lock:
            self._cost[arm] = first[best[1].index]
        return best[1]

    def release(self, arm: ArmSide, t: float, removed: bool) -> None:
        with self._lock:
            since, cost = self._since.get(arm), self._cost.pop(arm, None)
        if removed and since is not None and cost is not None and t > since:
            self._pace[0] += t - since
            self._pace[1] += cost
        super().release(arm, t, removed)


class ReceptacleToken:
    """Exclusive right to move to the receptacle; waits are measured in trial time [s].

    ``per_side``: each arm has a token of its own, for its own side of the receptacle (the arms
    drop ``drop_offset_m`` to either side of its centre): neither waits for the other there, and
    the planner, the schedule and the safety monitor keep them apart as anywhere else."""

    def __init__(self, sink: EventSink | None = None, per_side: bool = False) -> None:
        self._sink = sink or NullSink()
        self.per_side = per_side
        self._sides: set[ArmSide] = set()  # per side: the arms holding their own side's token
        self._holder: ArmSide | None = None
        self._waiting_since: dict[ArmSide, float] = {}
        self.waited_s: dict[ArmSide, float] = {arm: 0.0 for arm in ARMS}
        self._lock = threading.Lock()

    @property
    def holder(self) -> ArmSide | None:
        """The arm holding the one token (None: free, or a token per side)."""
        with self._lock:
            return self._holder

    def holds(self, arm: ArmSide) -> bool:
        """Whether ``arm`` holds the token (its side's, per side)."""
        with self._lock:
            return arm in self._sides if self.per_side else self._holder == arm

    def try_acquire(self, arm: ArmSide, t: float) -> bool:
        """Take the token if it is free (or already ours); otherwise start or continue waiting."""
        if arm not in ARMS:
            raise ValueError(f"unknown arm {arm!r}: choose 'left' or 'right'")
        if self.per_side:
            with self._lock:
                if arm in self._sides:
                    return True
                self._sides.add(arm)
            self._sink.emit(TokenAcquired(t, arm, 0.0))
            return True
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
            if self.per_side:
                if arm not in self._sides:
                    raise ValueError(f"the {arm} arm does not hold its side's receptacle token")
                self._sides.remove(arm)
            elif self._holder != arm:
                raise ValueError(f"the {arm} arm does not hold the receptacle token (holder: {self._holder})")
            else:
                self._holder = None
        self._sink.emit(TokenReleased(t, arm))


def allocator_for(
    cfg: ExecutionConfig, receptacle: Receptacle, arms: Sequence[ArmSide], sink: EventSink | None = None
) -> FragmentAllocator:
    """The configured allocator: the paper's greedy one, or ``planned`` with each arm's drop point
    (its side of the receptacle, as ``autonomy.execution.poses.drop_pose`` puts it)."""
    if cfg.allocation == "greedy":
        return FragmentAllocator(sink, attempts_per_spot=cfg.attempts_per_spot)
    cx, cy = receptacle.centre
    z = receptacle.wall_height + cfg.drop_above_walls_m
    drops = {arm: (cx + (-cfg.drop_offset_m if arm == "left" else cfg.drop_offset_m), cy, z) for arm in ARMS}
    return PlannedAllocator(drops, arms, sink, attempts_per_spot=cfg.attempts_per_spot)
