"""The first instructions of every robot process (a trial, the rig's calibration): die with the
server, hold the robot's lock, and only then load the heavy modules.

Only the standard library is imported here, so that a process whose server died while it
started learns it within milliseconds: Linux kills it with its parent (``PR_SET_PDEATHSIG``,
set first), and the multiprocessing parent's sentinel (a pipe whose other end closes when the
server dies, even by SIGKILL) is checked before the imports and watched after them. On a real
Raven II the arms' own watchdog, which this process must keep feeding, halts them then.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

PR_SET_PDEATHSIG = 1
ORPHANED = 3  # the exit code of a robot process whose server died


def die_with_parent() -> Callable[[], bool]:
    """Make this process end when its server does; returns a check that the server is alive."""
    import multiprocessing as mp
    from multiprocessing.connection import wait

    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    parent = mp.parent_process()
    if parent is None:
        return lambda: True
    sentinel = parent.sentinel

    def alive() -> bool:
        return not wait([sentinel], timeout=0)

    if not alive():  # the server died before the line above: end now, having done nothing
        os._exit(ORPHANED)

    def watch() -> None:
        wait([sentinel])
        os._exit(ORPHANED)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    return alive


def trial_lock_path(db: str) -> Path:
    """The lock a robot process holds while it runs, beside the database."""
    return Path(f"{db}.robot-process.lock")


def hold_robot_lock(db: str) -> Any:
    """Hold the robot-process lock for the life of this process (the server waits for it, or
    reaps its holder, before it starts another robot process); writes this process's id in it."""
    import fcntl

    path = trial_lock_path(db)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    fcntl.flock(fd, fcntl.LOCK_EX)
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    os.fsync(fd)
    return fd  # kept open: the lock goes with the process


def trial_main(
    db: str, tid: int, calibration: str | None, channel: Any, ask: Any, answer: Any, modes: Any, live: Any
) -> None:
    """A queued trial's process: guarded first, then ``server.worker.trial_process``."""
    alive = die_with_parent()
    _fd = hold_robot_lock(db)
    from server.worker import trial_process

    trial_process(db, tid, calibration, channel, ask, answer, modes, live, parent_alive=alive)


def calibration_main(path: str | None, spec: tuple[Any, ...], channel: Any, progress: Any, db: str) -> None:
    """The rig's calibration in a robot process of its own (the e-stop halts it as any trial)."""
    alive = die_with_parent()
    _fd = hold_robot_lock(db)
    from server.worker import calibration_process

    calibration_process(path, spec, channel, progress, parent_alive=alive)
