"""The robot's single worker: queued trials run one at a time, in order, each in a process of
its own (so that the robot's computing and the API's answering do not share one interpreter).

The trial's process writes its events to the database itself (SQLite in WAL lets the server
read meanwhile) and talks to the server only about supervision (``server.supervision``).
Cancelling a queued trial takes it off the queue; cancelling the running one (or the e-stop)
stops its executor at the next cycle and rejects what waits for a decision. The e-stop is
latched: no trial starts until it is reset.
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import threading
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from autonomy.events import Event, FragmentReleased
from autonomy.harness.snapshots import LiveMessage, TrialEnded
from autonomy.harness.trial import TrialSpec
from autonomy.ports import ArmMode
from server.models import Trial
from server.store import fail_trial, mark_stopping, run_and_store
from server.supervision import ServerSideSupervisor, TrialSideSupervisor

_SPAWN = mp.get_context("spawn")
LIVE_QUEUE = 90  # snapshots in flight to the console (3 s at 30 Hz) before the newest are dropped  # a fresh interpreter: forking a threaded server is not safe


def trial_process(
    db: str, tid: int, calibration: str | None, stop: Any, ask: Any, answer: Any, modes: Any, live: Any = None
) -> None:
    """Run one queued trial from the database at ``db`` (the body of the trial's process).

    ``live``: a queue for the console's snapshots of the trial (dropped when the console lags)."""
    import os
    import queue as queues
    import time

    from autonomy.harness.rig_calibration import load_or_calibrate
    from server.db import make_engine, sessions

    parent = os.getppid()

    def orphaned() -> None:  # the server died (even by SIGKILL): end at once, as a crash would
        while True:
            if os.getppid() != parent:
                os._exit(3)
            time.sleep(0.2)

    threading.Thread(target=orphaned, name="orphan-watch", daemon=True).start()
    engine = make_engine(db)
    factory = sessions(engine)
    with factory() as s:
        t = s.get(Trial, tid)
        if t is None or t.status != "queued":
            return
        spec = TrialSpec(t.arms, t.fragments, t.seed, t.profile, tuple(t.overrides))
        supervision, pace = t.supervision, t.pace
    removed = [0]

    def progress(event: Event) -> None:
        if isinstance(event, FragmentReleased) and event.removed:
            removed[0] += 1
            with factory() as s2:
                row = s2.get(Trial, tid)
                if row is not None:
                    row.progress = removed[0] / max(spec.fragments, 1)
                    s2.commit()

    config = spec.config()
    calib = load_or_calibrate(calibration, config)
    sup = TrialSideSupervisor(supervision, stop, ask, answer, modes, dict(calib.T_world_rcm))

    def publish(snapshot: LiveMessage) -> None:
        try:
            live.put_nowait(snapshot)
        except queues.Full:
            pass  # the console is behind: it gets the next one

    kw: dict[str, Any] = {"pace": pace, "live": publish if live is not None else None}
    try:
        run_and_store(factory, spec, calib, config, trial_id=tid, supervisor=sup, stop=stop, on_event=progress, **kw)
    finally:
        engine.dispose()


class TrialWorker:
    """Runs trials from the database's queue; ``calibration`` is loaded (or made) before the first."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        db: Path | str,
        calibration: Path | str | None,
        say: Callable[[str], None] = print,
        on_live: Callable[[int, LiveMessage], None] | None = None,
    ):
        self.factory = factory
        self.on_live = on_live  # the console: each running trial's snapshots, in the server's process
        self.db = str(db)
        self.calibration_path = calibration
        self.say = say
        self.activity = ""  # what the robot is busy with before a trial can start (shown in the console)
        self._queue: queue.Queue[int | None] = queue.Queue()
        self._calib: Any = None
        self._lock = threading.Lock()
        self.running: int | None = None
        self.config: Any = None
        self.supervisor: ServerSideSupervisor | None = None
        self._stop: Any = threading.Event()  # the running trial's (a process-shared event)
        self._closing = threading.Event()
        self.estop = threading.Event()
        self.estop_by = ""
        self._thread = threading.Thread(target=self._loop, name="trial-worker", daemon=True)

    def start(self) -> None:
        with (
            self.factory() as s
        ):  # a restart: trials that were running when the server died are failed, queued ones run
            for t in s.query(Trial).filter(Trial.status == "running"):
                fail_trial(s, t.id, "the server stopped while the trial ran")
            waiting = [t.id for t in s.query(Trial).filter(Trial.status == "queued").order_by(Trial.id)]
        for tid in waiting:
            self._queue.put(tid)
        self._thread.start()

    def submit(self, trial_id: int) -> None:
        self._queue.put(trial_id)

    def shutdown(self) -> None:
        self._closing.set()
        self._stop.set()
        self._queue.put(None)

    def cancel(self, trial_id: int) -> bool:
        """Cancel a queued or running trial; False when it is neither."""
        with self.factory() as s:
            t = s.get(Trial, trial_id)
            if t is None or t.status not in ("queued", "running"):
                return False
        with self._lock:
            if self.running == trial_id:
                self._stop_running("cancelled")
                return True
        with self.factory() as s:
            t = s.get(Trial, trial_id)
            if t is None or t.status != "queued":
                return False
            t.status = "cancelled"
            s.commit()
        return True

    def engage_estop(self, by: str) -> None:
        self.estop.set()
        self.estop_by = by
        with self._lock:
            if self.running is not None:
                self._stop_running(f"e-stop by {by}")

    def _stop_running(self, why: str) -> None:
        """Stop the running trial (the lock held): why first, so that it ends ``cancelled`` with it."""
        assert self.running is not None
        with self.factory() as s:
            mark_stopping(s, self.running, why)
        self._stop.set()

    def reset_estop(self) -> None:
        self.estop.clear()
        self.estop_by = ""

    # ---- the thread ------------------------------------------------------------------------------
    def calibration(self) -> Any:
        """The rig's calibration the running trial uses (loaded before its first trial)."""
        if self._calib is None:
            raise RuntimeError("no calibration is loaded yet: it is loaded before the first trial")
        return self._calib

    def _calibration(self, config: Any) -> Any:
        if self._calib is None:
            from autonomy.harness.rig_calibration import load_or_calibrate

            def progress(message: str) -> None:
                self.activity = f"calibrating the rig (once, before the first trial): {message}"
                self.say(message)

            try:
                self._calib = load_or_calibrate(self.calibration_path, config, progress)
            finally:
                self.activity = ""
        return self._calib

    def _relay(self, tid: int, live: Any, done: threading.Event) -> None:
        """Hand the trial's snapshots to the console until the trial ends, then say it ended."""
        while not done.is_set():
            try:
                snap = live.get(timeout=0.1)
            except (queue.Empty, EOFError, OSError):
                continue
            self._show(tid, snap)
        with self.factory() as s:
            row = s.get(Trial, tid)
            self._show(tid, TrialEnded(row.status if row is not None else "gone"))

    def _show(self, tid: int, snap: LiveMessage) -> None:
        try:
            assert self.on_live is not None
            self.on_live(tid, snap)
        except Exception as e:  # noqa: BLE001 - a view's error never stops a trial
            self.say(f"console: {type(e).__name__}: {e}")

    def _loop(self) -> None:
        while True:
            tid = self._queue.get()
            if tid is None:
                return
            while self.estop.is_set() and not self._closing.is_set():  # latched: nothing starts until reset
                self._closing.wait(0.1)
            if self._closing.is_set():
                return
            self._run(tid)

    def _run(self, tid: int) -> None:
        with self.factory() as s:
            t = s.get(Trial, tid)
            if t is None or t.status != "queued":
                return
            spec = TrialSpec(t.arms, t.fragments, t.seed, t.profile, tuple(t.overrides))
            by_hand = list(t.manual_arms or [])
        stop, ask, answer, modes = _SPAWN.Event(), _SPAWN.Queue(), _SPAWN.Queue(), _SPAWN.Queue()
        config = spec.config()
        try:
            self._calibration(config)  # made here once if missing (and used for manual targets)
        except Exception as e:  # noqa: BLE001 - stored with the trial
            with self.factory() as s:
                fail_trial(s, tid, f"calibration: {type(e).__name__}: {e}")
            return
        sup = ServerSideSupervisor(ask, answer, modes)
        for arm in by_hand:  # queued before the trial's first look, so it starts by hand
            sup.set_mode(arm, ArmMode("manual", None, None, "operator"))
        calib = None if self.calibration_path is None else str(self.calibration_path)
        live = _SPAWN.Queue(maxsize=LIVE_QUEUE) if self.on_live is not None else None
        proc = _SPAWN.Process(
            target=trial_process,
            args=(self.db, tid, calib, stop, ask, answer, modes, live),
            name=f"trial-{tid}",
            daemon=True,
        )
        done = threading.Event()
        if live is not None:
            threading.Thread(target=self._relay, args=(tid, live, done), name="live-relay", daemon=True).start()
        with self._lock:
            self.running, self.supervisor, self._stop = tid, sup, stop
            self.config = config  # the running trial's limits, for checking manual targets
        try:
            proc.start()
            while proc.is_alive():
                proc.join(timeout=0.2)
                if self._closing.is_set():
                    stop.set()
            with self.factory() as s:
                row = s.get(Trial, tid)
                if row is not None and row.status in ("queued", "running"):  # the process died without a word
                    fail_trial(s, tid, f"the trial's process ended with code {proc.exitcode}")
        except Exception as e:  # noqa: BLE001 - the worker goes on
            self.say(f"trial {tid} failed: {type(e).__name__}: {e}\n{traceback.format_exc()}")
        finally:
            done.set()
            sup.close()
            with self._lock:
                self.running, self.supervisor, self.config = None, None, None
