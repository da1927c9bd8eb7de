"""One robot, one driver: a robot process dies with its server, the robot's lock refuses a
second server, and the queue, paused by the e-stop, does not start again on its reset."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from server.db import open_db
from server.worker import RobotBusy, TrialWorker

PARENT = """
import multiprocessing as mp, sys, time
from server.robot_process import trial_main
from server.channel import Channel
if __name__ == "__main__":
    ctx = mp.get_context("spawn")
    q = [ctx.Queue() for _ in range(4)]
    p = ctx.Process(target=trial_main, args=(sys.argv[1], 1, sys.argv[2], Channel(ctx, 0), *q))
    p.start()
    print(p.pid, flush=True)
    time.sleep(60)
"""


def _gone(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return True
    return state in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("delay_s", [0.0, 0.4])  # while it starts, and during its heavy imports
def test_a_robot_process_whose_server_is_killed_while_it_starts_ends(tmp_path, calibration_file, delay_s):
    from autonomy.harness.trial import TrialSpec
    from server.models import Trial
    from server.store import create_trial

    db = tmp_path / "d.sqlite"
    engine, factory = open_db(db)
    spec = TrialSpec(1, 2, 3, "fast")
    with factory() as s:  # a trial the process would run, were its server alive
        tid = create_trial(s, spec, spec.config()).id
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, str(db), str(calibration_file)], stdout=subprocess.PIPE, text=True
    )
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    time.sleep(delay_s)
    parent.send_signal(signal.SIGKILL)
    parent.wait()
    t0 = time.monotonic()
    while not _gone(child) and time.monotonic() - t0 < 10:
        time.sleep(0.005)
    assert _gone(child), "the robot process outlived its server"
    with factory() as s:
        assert s.get(Trial, tid).status == "queued"  # it ended before it ran anything
    engine.dispose()


def test_the_robot_lock_refuses_a_second_server_on_the_same_database(tmp_path):
    engine, factory = open_db(tmp_path / "d.sqlite")
    first = TrialWorker(factory, tmp_path / "d.sqlite", None, say=lambda m: None)
    first.start()
    try:
        second = TrialWorker(factory, tmp_path / "d.sqlite", None, say=lambda m: None)
        with pytest.raises(RobotBusy, match=f"pid {os.getpid()}"):
            second.start()
    finally:
        first.shutdown()
    third = TrialWorker(factory, tmp_path / "d.sqlite", None, say=lambda m: None)
    third.start()  # the first has gone: the robot is free
    third.shutdown()
    engine.dispose()


def test_a_robot_process_left_by_a_server_before_is_ended_before_the_next_starts(tmp_path):
    import fcntl

    from server.robot_process import trial_lock_path

    engine, factory = open_db(tmp_path / "d.sqlite")
    holder = subprocess.Popen(  # a stand-in for an orphan: holds the robot-process lock
        [
            sys.executable,
            "-c",
            "import sys, time; from server.robot_process import hold_robot_lock; hold_robot_lock(sys.argv[1]);"
            " print('held', flush=True); time.sleep(60)",
            str(tmp_path / "d.sqlite"),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
    said: list[str] = []
    worker = TrialWorker(factory, tmp_path / "d.sqlite", None, say=said.append)
    worker.start()
    worker.shutdown()
    assert holder.wait(timeout=5) == -signal.SIGKILL and any(str(holder.pid) in m for m in said)
    fd = os.open(trial_lock_path(str(tmp_path / "d.sqlite")), os.O_RDWR)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free again
    os.close(fd)
    engine.dispose()


class Recorder(TrialWorker):
    """The worker's queue without the robot: records which trials it would run."""

    ran: list[int]

    def _run(self, tid: int) -> None:
        self.ran.append(tid)


def test_an_estop_reset_leaves_the_queue_paused_until_an_operator_resumes_it(tmp_path):
    engine, factory = open_db(tmp_path / "d.sqlite")
    worker = Recorder(factory, tmp_path / "d.sqlite", None, say=lambda m: None)
    worker.ran = []
    worker.start()
    try:
        worker.engage_estop("operator")
        worker.submit(7)
        worker.reset_estop()
        time.sleep(0.3)
        assert worker.ran == [] and worker.paused.is_set() and not worker.estop.is_set()
        worker.engage_estop("operator")
        with pytest.raises(RuntimeError, match="e-stop is engaged"):
            worker.resume()
        worker.reset_estop()
        worker.resume()
        t0 = time.monotonic()
        while not worker.ran and time.monotonic() - t0 < 5:
            time.sleep(0.01)
        assert worker.ran == [7]
    finally:
        worker.shutdown()
        engine.dispose()
    assert not any(t.name == "trial-worker" and t.is_alive() for t in threading.enumerate())
