"""The read cache that many polling pages share: each trial read from the database at most once
per its time to live, the events it serves the same as the database's, and a write through the
API seen at once by the writer."""

import random

from sqlalchemy import select

from autonomy.events import FragmentAllocated
from autonomy.harness.trial import TrialSpec
from server.api.read_cache import ReadCache
from server.api.routes.common import annotated
from server.api.schemas import EventOut
from server.db import open_db
from server.models import EventRow
from server.store import create_trial, event_row


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _store(tmp_path):
    _, factory = open_db(tmp_path / "d.sqlite")
    spec = TrialSpec(1, 1, 0, "fast", ())
    with factory() as s:
        tid = create_trial(s, spec, spec.config(), "autonomous", None, []).id
    return factory, tid


def _add(factory, tid, seqs):
    with factory() as s:
        for k in seqs:
            s.add(event_row(tid, k, FragmentAllocated(0.01 * k, "left", k, 0.0, 0.0)))
        s.commit()


def _db(factory, tid):
    def read(after, limit):
        q = select(EventRow).where(EventRow.trial_id == tid, EventRow.seq > after).order_by(EventRow.seq).limit(limit)
        with factory() as s:
            return [EventOut.model_validate(e, from_attributes=True) for e in s.scalars(q)]

    return read


def test_a_trial_is_read_once_per_time_to_live_and_again_after_a_write(tmp_path):
    factory, tid = _store(tmp_path)
    clock = Clock()
    cache = ReadCache(factory, annotated, ttl_s=0.1, clock=clock)
    for _ in range(100):  # many pollers within 0.1 s: one read
        assert cache.trial(tid).id == tid
    assert cache.reads == 1
    clock.t += 0.11
    cache.trial(tid)
    assert cache.reads == 2
    cache.clear()  # a write through the API
    cache.trial(tid)
    assert cache.reads == 3
    assert cache.trial(tid + 1) is None and cache.trial(tid + 1) is None  # no such trial, remembered too
    assert cache.reads == 4


def test_the_events_served_are_the_databases_for_any_after_and_limit(tmp_path):
    """Against a plain query after every step: events stored in batches as a trial stores them,
    pollers at random places asking for random page sizes, the tail trimmed past its size."""
    import server.api.read_cache as rc

    factory, tid = _store(tmp_path)
    clock = Clock()
    cache = ReadCache(factory, annotated, ttl_s=0.1, clock=clock)
    read = _db(factory, tid)
    rng = random.Random(3)
    old_tail, rc.TAIL = rc.TAIL, 50  # small, so that it is trimmed
    try:
        seq = 0
        for _ in range(60):
            n = rng.randint(0, 12)
            _add(factory, tid, range(seq + 1, seq + n + 1))
            seq += n
            clock.t += 0.11  # the tail goes stale: what was stored is read on
            for _ in range(5):
                after, limit = rng.randint(0, seq + 2), rng.choice((1, 5, 200))
                got = cache.events(tid, after, limit, read)
                assert [e.seq for e in got] == [e.seq for e in read(after, limit)]
        reads = cache.reads
        for _ in range(50):  # pollers that keep up, within the time to live: no read at all
            assert cache.events(tid, seq, 200, read) == []
            assert [e.seq for e in cache.events(tid, seq - 3, 200, read)] == [seq - 2, seq - 1, seq]
        assert cache.reads == reads
    finally:
        rc.TAIL = old_tail


def test_a_read_begun_before_a_write_is_not_kept_and_the_cache_stays_small(tmp_path):
    """A poller's read that a write (its clear) overtakes is answered but not kept, so the
    writer's next read is fresh; many trials asked for keep at most ``KEPT`` entries."""
    import server.api.read_cache as rc

    factory, tid = _store(tmp_path)
    clock = Clock()
    cache = None

    def annotate_then_write(s, trials):
        out = annotated(s, trials)
        cache.clear()  # a note is posted while this read runs
        return out

    cache = ReadCache(factory, annotate_then_write, ttl_s=0.1, clock=clock)
    assert cache.trial(tid).id == tid
    assert cache.peek_trial(tid) == (False, None)  # not kept: the next read goes to the database
    plain = ReadCache(factory, annotated, ttl_s=0.1, clock=clock)
    for k in range(1, 500):
        plain.trial(k)
        clock.t += 0.001
    assert len(plain._trials) <= rc.KEPT


def test_a_first_read_of_a_long_history_is_one_query_and_a_poller_after_it_reads_nothing(tmp_path):
    factory, tid = _store(tmp_path)
    _add(factory, tid, range(1, 3001))
    clock = Clock()
    cache = ReadCache(factory, annotated, ttl_s=0.1, clock=clock)
    read = _db(factory, tid)
    got = cache.events(tid, 0, 10000, read)
    assert [e.seq for e in got] == list(range(1, 3001)) and cache.reads == 1
    assert [e.seq for e in cache.events(tid, 2990, 200, read)] == list(range(2991, 3001))
    assert cache.reads == 1  # served from the tail kept by the first read
