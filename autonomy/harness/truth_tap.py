"""The arms' truth as a watcher outside the trial sees it: every change of any true joint, with
the wall time it happened (``time.monotonic``, one clock for every process of a machine) and both
true jaw tips, appended to a file. For the e-stop benchmark, which compares it with the moment
its HTTP request was answered; the brain never sees it.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from autonomy.kinematics import ARMS

RECORD = 8  # float64s per record: wall time, sim time, left tip xyz, right tip xyz [s, s, m]


class TruthTap:
    """Called after every servo tick with the world; records a row when a true joint changed."""

    def __init__(self, path: Path | str) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        self._last: np.ndarray | None = None

    def __call__(self, world: Any, t: float) -> None:
        truth = world.truth
        q = np.concatenate([truth.joints(a) for a in ARMS] + [[truth.grasp(a) for a in ARMS]])
        if self._last is not None and np.array_equal(q, self._last):
            return
        self._last = q
        tips = [truth.T_world_gripper(a)[:3, 3] for a in ARMS]
        os.write(self._fd, np.array([time.monotonic(), t, *tips[0], *tips[1]], dtype=np.float64).tobytes())


def read_tap(path: Path | str) -> np.ndarray:
    """The records of a tap file (N, 8): wall time, sim time, left tip xyz, right tip xyz."""
    raw = Path(path).read_bytes() if Path(path).exists() else b""
    n = len(raw) // (8 * RECORD)
    return np.frombuffer(raw[: n * 8 * RECORD], dtype=np.float64).reshape(n, RECORD)
