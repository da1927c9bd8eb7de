"""Cheap reads of a trial that many pages poll: its API shape and its newest events, read from
the database at most once per ``ttl_s`` whatever the number of clients.

The robot's process writes a running trial's progress, events and end to the database itself,
so the server cannot be told of each change; a read at most ``ttl_s`` old (0.1 s, against the
page's 0.5 s polling) is what a poller would see anyway. Anything written through the API (a
note, a label, a cancel) clears the cache, so that the writer reads its own change at once.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from server.api.schemas import EventOut, TrialOut
from server.models import Trial

TTL_S = 0.1
TAIL = 2000  # events kept per trial, the newest: a poller that keeps up is served from them
KEPT = 64  # trials kept at most; past it, the entries gone stale are dropped


class ReadCache:
    """Each trial's ``TrialOut`` and newest events (up to ``TAIL``), each at most ``ttl_s`` old."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        annotate: Callable[[Session, list[Trial]], list[TrialOut]],
        ttl_s: float = TTL_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.factory, self.annotate, self.ttl_s, self.clock = factory, annotate, ttl_s, clock
        self._lock = threading.Lock()
        self._trials: dict[int, tuple[float, TrialOut | None]] = {}
        self._tails: dict[int, tuple[float, int, list[EventOut]]] = {}  # read at, seq before the first, events
        self.reads = 0  # database reads made (tests and the bench count them)
        self._generation = 0  # bumped by every clear: a read begun before one is not kept

    def _fresh(self, kept: dict[int, tuple[float, Any]], key: int) -> tuple[bool, Any]:
        with self._lock:
            hit = kept.get(key)
        if hit is not None and self.clock() - hit[0] <= self.ttl_s:
            return True, hit[1]
        return False, None

    def peek_trial(self, trial_id: int) -> tuple[bool, TrialOut | None]:
        """(fresh, the trial) from memory only: ``fresh`` False when it must be read."""
        return self._fresh(self._trials, trial_id)

    def trial(self, trial_id: int) -> TrialOut | None:
        """The trial as ``GET /api/trials/{id}`` answers (None: no such trial)."""
        ok, out = self._fresh(self._trials, trial_id)
        if ok:
            return out  # type: ignore[no-any-return]
        now, generation = self.clock(), self._generation
        with self.factory() as s:
            t = s.get(Trial, trial_id)
            out = None if t is None else self.annotate(s, [t])[0]
        self.reads += 1
        self._keep(self._trials, trial_id, (now, out), generation)
        return out

    def _keep(self, kept: dict[int, Any], key: int, value: Any, generation: int) -> None:
        """Keep a read, unless the cache was cleared since it began (it may predate a write);
        past ``KEPT`` trials, drop the stale ones first."""
        with self._lock:
            if generation != self._generation:
                return
            if len(kept) >= KEPT and key not in kept:
                now = self.clock()
                for k in [k for k, v in kept.items() if now - v[0] > self.ttl_s]:
                    del kept[k]
                if len(kept) >= KEPT:
                    kept.pop(next(iter(kept)))  # the oldest kept
            kept[key] = value

    def peek_events(self, trial_id: int, after: int, limit: int) -> list[EventOut] | None:
        """The events after ``after`` from memory, when the kept tail is fresh and reaches back
        to ``after`` (None: they must be read)."""
        with self._lock:
            tail = self._tails.get(trial_id)
        if tail is None or self.clock() - tail[0] > self.ttl_s or after < tail[1]:
            return None
        return _after(tail[2], after, limit)

    def events(
        self, trial_id: int, after: int, limit: int, read: Callable[[int, int], list[EventOut]]
    ) -> list[EventOut]:
        """The events after ``after`` (at most ``limit``): from the tail, read on from its last
        one when it is stale; ``read(after, limit)`` reads the database."""
        kept = self.peek_events(trial_id, after, limit)
        if kept is not None:
            return kept
        now, generation = self.clock(), self._generation
        with self._lock:
            tail = self._tails.get(trial_id)
        if tail is None or after < tail[1]:
            self.reads += 1
            got = read(after, limit)
            if tail is None and len(got) < limit:  # all there is after ``after``: the tail from here
                base = after if len(got) <= TAIL else got[-TAIL - 1].seq
                self._keep(self._tails, trial_id, (now, base, got[-TAIL:]), generation)
            return got  # a client catching up (or behind the tail) reads the database, one query
        base, events = tail[1], list(tail[2])
        last = events[-1].seq if events else base
        while True:  # read on until nothing more (a trial's events come in hundreds per second at most)
            more = read(last, 1000)
            self.reads += 1
            events += more
            if len(more) < 1000:
                break
            last = more[-1].seq
        if len(events) > TAIL:
            drop = len(events) - TAIL
            base, events = events[drop - 1].seq, events[drop:]
        self._keep(self._tails, trial_id, (now, base, events), generation)
        return _after(events, after, limit) if after >= base else read(after, limit)

    def clear(self) -> None:
        """Forget everything (after any write through the API)."""
        with self._lock:
            self._generation += 1
            self._trials.clear()
            self._tails.clear()


def _after(events: list[EventOut], after: int, limit: int) -> list[EventOut]:
    """The events (in order of seq) after ``after``, at most ``limit``."""
    import bisect

    k = bisect.bisect_right([e.seq for e in events], after)
    return events[k : k + limit]
