"""The robot's single worker: queued trials run one at a time, in order, each in a process of
its own (so that the robot's computing and the API's answering do not share one interpreter).

The trial's process writes its events to the database itself (SQLite in WAL lets the server
read meanwhile) and talks to the server only about supervision (``server.supervision``).
Cancelling a queued trial takes it off the queue; cancelling the running one (or the e-stop)
halts its arms at the robot process's next servo tick, through shared memory
(``server.channel``), and withdraws what waits for a decision. The e-stop is latched and
pauses the queue: no trial starts until it is reset and an operator resumes the queue. Every
robot process dies with the server and holds a lock beside the database (``server.robot_process``).
"""

from __future__ import annotations

import multiprocessing as mp
import queue
import re
import threading
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session, sessionmaker

from autonomy.events import Event, FragmentReleased
from autonomy.harness.snapshots import LiveMessage, TrialEnded
from autonomy.harness.trial import TrialSpec
from autonomy.ports import ArmMode
from server.channel import WATCHDOG_S, Channel, Heart, RobotSide
from server.models import Trial
from server.store import fail_trial, mark_stopping, run_and_store
from server.supervision import ServerSideSupervisor, TrialSideSupervisor

DEADMAN_S = 0.5  # a manual arm holds when the person driving it has said nothing for this long [s]
_SPAWN = mp.get_context("spawn")  # a fresh interpreter: forking a threaded server is not safe
TRUTH_TAP = "DEBRIDE_TRUTH_TAP"  # a folder for a benchmark's record of the true arms (autonomy.harness.truth_tap)
HALTED = 4  # the exit code of a robot process that the e-stop halted
LIVE_QUEUE = 90  # snapshots in flight to the console (3 s at 30 Hz) before the newest are dropped


def trial_process(
    db: str,
    tid: int,
    calibration: str | None,
    channel: Channel,
    ask: Any,
    answer: Any,
    modes: Any,
    live: Any = None,
    parent_alive: Callable[[], bool] = lambda: True,
) -> None:
    """Run one queued trial from the database at ``db`` (the body of the trial's process, entered
    through ``server.robot_process.trial_main``, which has made it die with the server).

    ``channel``: the e-stop and the heartbeat, polled at every servo tick. ``live``: a queue for
    the console's snapshots of the trial (dropped when the console lags)."""
    import os
    import queue as queues
    import sys

    from autonomy.harness.rig_calibration import load_or_calibrate
    from server.db import make_engine, sessions

    def tripped(since_s: float) -> None:
        print(f"trial {tid}: no heartbeat from the server for {since_s * 1e3:.0f} ms: arms held", file=sys.stderr)

    stop = RobotSide(channel, parent_alive, tripped)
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
                if row is not None and row.status == "running":
                    row.progress = min(removed[0] / max(spec.fragments, 1), 1.0)  # belief: a healthy one taken counts
                    s2.commit()

    config = spec.config()
    calib = load_or_calibrate(calibration, config, stop=stop.is_set)
    sup = TrialSideSupervisor(
        supervision,
        stop,
        ask,
        answer,
        modes,
        dict(calib.T_world_rcm),
        calib.camera("left"),
        config.planning.safety_margin_m,
    )

    def publish(snapshot: LiveMessage) -> None:
        try:
            live.put_nowait(snapshot)
        except queues.Full:
            pass  # the console is behind: it gets the next one

    kw: dict[str, Any] = {"pace": pace, "live": publish if live is not None else None}
    if os.environ.get(TRUTH_TAP):  # a benchmark watching the true arms from outside (bench/estop.py)
        from autonomy.harness.truth_tap import TruthTap

        kw["tap"] = TruthTap(Path(os.environ[TRUTH_TAP]) / f"trial-{tid}.tap")
    try:
        run_and_store(factory, spec, calib, config, trial_id=tid, supervisor=sup, stop=stop, on_event=progress, **kw)
    finally:
        engine.dispose()


def calibration_process(
    path: str | None,
    spec: tuple[Any, ...],
    channel: Channel,
    progress: Any,
    parent_alive: Callable[[], bool] = lambda: True,
) -> None:
    """Make the rig's calibration (saved at ``path``) for the trial of ``spec`` (TrialSpec's fields,
    plain data) in a robot process, telling ``progress``;
    ends with code ``HALTED`` when the e-stop halted it (nothing saved)."""
    import os

    from autonomy.harness.rig_calibration import load_or_calibrate
    from autonomy.ports import ArmsHalted

    stop = RobotSide(channel, parent_alive)
    config = TrialSpec(*spec).config()
    tap = None
    if os.environ.get(TRUTH_TAP):
        from autonomy.harness.truth_tap import TruthTap

        tap = TruthTap(Path(os.environ[TRUTH_TAP]) / "calibration.tap")
    try:
        load_or_calibrate(path, config, lambda m: progress.put(m), stop=stop.is_set, tap=tap)
    except ArmsHalted:
        os._exit(HALTED)


class RobotBusy(RuntimeError):
    """Another server holds the robot (its lock file beside the database)."""


class TrialWorker:
    """Runs trials from the database's queue; ``calibration`` is loaded (or made, in a robot
    process of its own) before the first. The e-stop pauses the queue: its reset does not resume it."""

    def __init__(
        self,
        factory: sessionmaker[Session],
        db: Path | str,
        calibration: Path | str | None,
        say: Callable[[str], None] = print,
        on_live: Callable[[int, LiveMessage], None] | None = None,
        watchdog_s: float = WATCHDOG_S,
        deadman_s: float = DEADMAN_S,
    ):
        self.factory = factory
        self.on_live = on_live  # the console: each running trial's snapshots, in the server's process
        self.db = str(db)
        self.calibration_path = calibration
        self.say = say
        self.watchdog_s = watchdog_s
        self.deadman_s = deadman_s  # a manual arm holds when its driver is quiet this long (0: never)
        self.activity = ""  # what the robot is busy with before a trial can start (shown in the console)
        self.activity_progress: float | None = None  # its share done (0-1), when it says
        self.activity_eta_s: float | None = None  # and the wall time it expects to take still [s]
        self._queue: queue.Queue[int | None] = queue.Queue()
        self._calib: Any = None
        self._lock = threading.Lock()
        self.running: int | None = None
        self.config: Any = None
        self.supervisor: ServerSideSupervisor | None = None
        self.questions = threading.Condition()  # told when what waits for a person changes, in any trial
        self.questions_version = 0
        self._channel: Channel | None = None  # the robot process's (trial or calibration) e-stop channel
        self._closing = threading.Event()
        self.estop = threading.Event()
        self.estop_by = ""
        self.paused = threading.Event()  # the queue waits for an operator to resume it
        self.paused_why = ""
        self.heart = Heart(self._deadman)
        self._server_lock: int | None = None
        self._thread = threading.Thread(target=self._loop, name="trial-worker", daemon=True)

    def start(self) -> None:
        """Take the robot (refuse when another server has it; reap a robot process of a server
        before this one), fail the trials that were running, and hold the queue of any left."""
        self._take_robot()
        with self.factory() as s:  # a restart: trials that were running when the server died are failed
            for t in s.query(Trial).filter(Trial.status == "running"):
                fail_trial(s, t.id, "the server stopped while the trial ran")
            waiting = [t.id for t in s.query(Trial).filter(Trial.status == "queued").order_by(Trial.id)]
        if waiting:  # nothing moves after a restart until a person says so
            self.pause("the server restarted with trials queued: resume the queue to run them")
        for tid in waiting:
            self._queue.put(tid)
        self._thread.start()

    def _take_robot(self) -> None:
        import fcntl
        import os
        import signal
        import time

        from server.robot_process import trial_lock_path

        lock = Path(f"{self.db}.server.lock")
        lock.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise RobotBusy(f"another server (pid {other}) runs the robot of {self.db}: stop it first") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._server_lock = fd
        held = trial_lock_path(self.db)
        if not held.exists():
            return
        pfd = os.open(held, os.O_RDWR)
        try:
            deadline = time.monotonic() + 2.0
            while True:
                try:
                    fcntl.flock(pfd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:  # a robot process of a server before this one: end it
                    pid = os.pread(pfd, 32, 0).decode(errors="replace").strip()
                    if pid.isdigit():
                        self.say(f"ending robot process {pid}, left by a server before this one")
                        try:
                            os.kill(int(pid), signal.SIGKILL)
                        except ProcessLookupError:
                            pass
                    if time.monotonic() > deadline:
                        raise RobotBusy(f"a robot process (pid {pid}) holds {held} and does not end") from None
                    time.sleep(0.01)
            fcntl.flock(pfd, fcntl.LOCK_UN)
        finally:
            os.close(pfd)

    def _deadman(self) -> None:
        """Hold a manual arm that is on its way to a target when its driver has been quiet for
        more than ``deadman_s``: halted at the next servo tick, its target dropped."""
        with self._lock:
            sup, channel = self.supervisor, self._channel
        if sup is None or channel is None or self.deadman_s <= 0:
            return
        for arm in ("left", "right"):
            mode = sup.arm_mode(arm)
            if mode.mode == "manual" and mode.target is not None and sup.quiet_for(arm) > self.deadman_s:
                channel.hold(arm)
                sup.set_mode(arm, ArmMode("manual", None, mode.closed, "deadman", mode.speed_mps))
                self.say(f"the {arm} arm holds: no word from the person driving it for {self.deadman_s:.1f} s")

    def submit(self, trial_id: int) -> None:
        self._queue.put(trial_id)

    def shutdown(self) -> None:
        self._closing.set()
        with self._lock:
            if self._channel is not None:
                self._channel.set()
        self._queue.put(None)
        self._thread.join(timeout=10)
        self.heart.close()
        if self._server_lock is not None:
            import os

            os.close(self._server_lock)
            self._server_lock = None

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
        """Halt the robot process's arms at its next servo tick (a trial, or the calibration),
        end the running trial, and hold the queue until an operator resumes it."""
        self.estop.set()
        self.estop_by = by
        self.pause(f"the e-stop was engaged by {by}")
        with self._lock:
            if self._channel is not None:
                self._channel.set()  # first: the arms halt before anything is written
            if self.running is not None:
                self._stop_running(f"e-stop by {by}")

    def _stop_running(self, why: str) -> None:
        """Stop the running trial (the lock held): its arms halt at the next servo tick, and it
        ends ``cancelled`` with ``why``."""
        assert self.running is not None
        if self._channel is not None:
            self._channel.set()
        with self.factory() as s:
            mark_stopping(s, self.running, why)

    def reset_estop(self) -> None:
        """Release the e-stop. Nothing starts: a paused queue waits for :meth:`resume`."""
        self.estop.clear()
        self.estop_by = ""

    def pause(self, why: str) -> None:
        self.paused_why = why
        self.paused.set()

    def resume(self) -> None:
        """Let queued trials start again (refused while the e-stop is engaged)."""
        if self.estop.is_set():
            raise RuntimeError("the e-stop is engaged: reset it before resuming the queue")
        self.paused.clear()
        self.paused_why = ""

    def queued(self) -> int:
        with self.factory() as s:
            return int(s.query(Trial).filter(Trial.status == "queued").count())

    def questions_changed(self) -> None:
        """What waits for a person changed (a question, an answer, a trial begun or ended)."""
        with self.questions:
            self.questions_version += 1
            self.questions.notify_all()

    def wait_questions(self, after: int, timeout_s: float) -> int:
        """Wait until what waits for a person has changed since version ``after``; the version now."""
        with self.questions:
            self.questions.wait_for(lambda: self.questions_version != after, timeout=timeout_s)
            return self.questions_version

    # ---- the thread ------------------------------------------------------------------------------
    def calibration(self) -> Any:
        """The rig's calibration the running trial uses (loaded before its first trial)."""
        if self._calib is None:
            raise RuntimeError("no calibration is loaded yet: it is loaded before the first trial")
        return self._calib

    def _calibration(self, spec: TrialSpec) -> Any:
        """The calibration: loaded when its file is whole, else made in a robot process (which
        the e-stop halts as it would a trial); ``ArmsHalted`` when it was halted."""
        if self._calib is not None:
            return self._calib
        from autonomy.harness.rig_calibration import DEFAULT_CALIBRATION, cached_calibration, rig_identity
        from autonomy.perception.calibration import CalibrationError, StereoCalibration
        from autonomy.ports import ArmsHalted
        from server.robot_process import calibration_main

        config = spec.config()
        path = Path(self.calibration_path) if self.calibration_path is not None else DEFAULT_CALIBRATION
        serial, size = rig_identity(config)
        try:
            calib = StereoCalibration.load(path, serial, size)
            if all(arm in calib.models for arm in ("left", "right")):
                self._calib = calib
                return calib
        except CalibrationError:
            pass
        kept = cached_calibration(config) if not path.exists() else None
        if kept is not None:  # this rig was calibrated before, or ships calibrated: nothing to do
            calib, source = kept
            path.parent.mkdir(parents=True, exist_ok=True)
            calib.save(path)
            self.say(f"the rig's calibration from {source}, saved to {path}")
            self._calib = calib
            return calib
        progress = _SPAWN.Queue()
        channel = Channel(_SPAWN, self.watchdog_s)
        fields = (spec.arms, spec.fragments, spec.seed, spec.profile, tuple(spec.overrides))
        proc = _SPAWN.Process(
            target=calibration_main, args=(str(path), fields, channel, progress, self.db), name="calibration"
        )
        self.activity = "calibrating the rig (once, before the first trial)"
        self.activity_progress, self.activity_eta_s = 0.0, None
        t0 = time.monotonic()
        self.heart.add(channel)
        with self._lock:
            self._channel = channel
            if self.estop.is_set():
                channel.set()
        try:
            proc.start()
            while proc.is_alive() or not progress.empty():
                proc.join(timeout=0.05)
                if self._closing.is_set():
                    channel.set()
                try:
                    message = progress.get_nowait()
                except (queue.Empty, EOFError, OSError):
                    continue
                self.activity = f"calibrating the rig (once, before the first trial): {message}"
                share = re.search(r"\[(\d+)/(\d+)\]", message)
                if share and int(share.group(2)) > 0:  # the poses observed of all, for a bar and the time left
                    f = int(share.group(1)) / int(share.group(2))
                    self.activity_progress = f
                    self.activity_eta_s = (time.monotonic() - t0) * (1 - f) / f if f > 0 else None
                self.say(message)
        finally:
            with self._lock:
                self._channel = None
            self.heart.remove(channel)
            self.activity, self.activity_progress, self.activity_eta_s = "", None, None
        if proc.exitcode == HALTED:
            raise ArmsHalted("the rig's calibration was halted")
        if proc.exitcode != 0:
            raise RuntimeError(f"the calibration's process ended with code {proc.exitcode}")
        self._calib = StereoCalibration.load(path, serial, size)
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
            while (self.estop.is_set() or self.paused.is_set()) and not self._closing.is_set():
                self._closing.wait(0.05)  # held: nothing starts until reset and resumed
            if self._closing.is_set():
                return
            self._run(tid)

    def _run(self, tid: int) -> None:
        from autonomy.ports import ArmsHalted
        from server.robot_process import trial_main

        with self.factory() as s:
            t = s.get(Trial, tid)
            if t is None or t.status != "queued":
                return
            spec = TrialSpec(t.arms, t.fragments, t.seed, t.profile, tuple(t.overrides))
            by_hand = list(t.manual_arms or [])
        ask, answer, modes = _SPAWN.Queue(), _SPAWN.Queue(), _SPAWN.Queue()
        config = spec.config()
        with self._lock:
            self.running = tid  # an e-stop or cancel now reaches this trial, even while it calibrates
        try:
            self._calibration(spec)  # made here once if missing (and used for manual targets)
        except ArmsHalted:
            with self.factory() as s:
                row = s.get(Trial, tid)
                why = (row.error if row is not None else None) or "stopped"
                fail_trial(s, tid, f"{why}, during the rig's calibration", status="cancelled")
            with self._lock:
                self.running = None
            return
        except Exception as e:  # noqa: BLE001 - stored with the trial
            with self.factory() as s:
                fail_trial(s, tid, f"calibration: {type(e).__name__}: {e}")
            with self._lock:
                self.running = None
            return
        sup = ServerSideSupervisor(ask, answer, modes, on_change=self.questions_changed)
        for arm in by_hand:  # queued before the trial's first look, so it starts by hand
            sup.set_mode(arm, ArmMode("manual", None, None, "operator"))
        calib = None if self.calibration_path is None else str(self.calibration_path)
        live = _SPAWN.Queue(maxsize=LIVE_QUEUE) if self.on_live is not None else None
        channel = Channel(_SPAWN, self.watchdog_s)
        proc = _SPAWN.Process(
            target=trial_main,
            args=(self.db, tid, calib, channel, ask, answer, modes, live),
            name=f"trial-{tid}",
            daemon=True,
        )
        done = threading.Event()
        if live is not None:
            threading.Thread(target=self._relay, args=(tid, live, done), name="live-relay", daemon=True).start()
        self.heart.add(channel)
        with self._lock:
            self.supervisor, self._channel = sup, channel
        self.questions_changed()  # a page waiting for questions learns of the trial that may ask them
        with self._lock:
            self.config = config  # the running trial's limits, for checking manual targets
            stopping = self.estop.is_set() or self._closing.is_set()
            with self.factory() as s:
                row = s.get(Trial, tid)
                stopping = stopping or (row is not None and bool(row.error))  # cancelled while calibrating
        try:
            if stopping:
                with self.factory() as s:
                    fail_trial(s, tid, "stopped before it started", status="cancelled")
                return
            proc.start()
            while proc.is_alive():
                proc.join(timeout=0.2)
                if self._closing.is_set():
                    channel.set()
            with self.factory() as s:
                row = s.get(Trial, tid)
                if row is not None and row.status in ("queued", "running"):  # the process died without a word
                    fail_trial(s, tid, f"the trial's process ended with code {proc.exitcode}")
        except Exception as e:  # noqa: BLE001 - the worker goes on
            self.say(f"trial {tid} failed: {type(e).__name__}: {e}\n{traceback.format_exc()}")
        finally:
            done.set()
            sup.close()
            self.heart.remove(channel)
            with self._lock:
                self.running, self.supervisor, self.config, self._channel = None, None, None, None
            self.questions_changed()
