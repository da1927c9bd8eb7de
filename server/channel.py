"""The e-stop's channel into a robot process, and the server's heartbeat: shared memory that the
robot process polls at every servo tick, not at its look-plan-step cycle.

Only the standard library here: a robot process reads this before its heavy imports. The
server writes the stop flag (cancel, e-stop) and beats every ``BEAT_S``; the robot process
(:class:`RobotSide`, polled by the arms' servo) halts the arms at the tick that sees the flag,
and holds them where they are while the heartbeat is older than the watchdog's limit (the
Raven II trips after 50 missed 1 ms cycles, the dVRK after 30 ms), until the server beats again
or stops the trial. Times are ``time.monotonic`` seconds, one clock for every process of a machine.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

BEAT_S = 0.02  # the server beats this often [s]
WATCHDOG_S = 0.1  # a robot process holds its arms when the last beat is older than this [s]
_STOP, _BEAT, _LIMIT = 0, 1, 2
_HOLD = {"left": 3, "right": 4}  # an arm to halt at the next tick (a manual arm whose driver went quiet)


class Channel:
    """The shared words: stop (0 or 1), the last heartbeat [monotonic s], the watchdog's limit [s]
    (0: no watchdog). Made by the server with its multiprocessing context, handed to the child."""

    def __init__(self, ctx: Any, watchdog_s: float = WATCHDOG_S) -> None:
        if not watchdog_s >= 0:
            raise ValueError(f"a watchdog limit is >= 0 s (0: none), not {watchdog_s!r}")
        self.mem = ctx.RawArray("d", 5)
        self.mem[_BEAT], self.mem[_LIMIT] = time.monotonic(), float(watchdog_s)

    # the server's side
    def set(self) -> None:
        """Stop: the robot process halts its arms at its next servo tick."""
        self.mem[_STOP] = 1.0

    def is_set(self) -> bool:
        return self.mem[_STOP] != 0.0

    def beat(self) -> None:
        self.mem[_BEAT] = time.monotonic()

    def hold(self, arm: str) -> None:
        """Halt one arm at the robot process's next servo tick (not latched)."""
        self.mem[_HOLD[arm]] = 1.0


class Heart:
    """The server's heartbeat: a thread that beats every channel it is given, every ``BEAT_S``,
    and calls ``on_beat`` (the manual arms' deadman) as often."""

    def __init__(self, on_beat: Callable[[], None] | None = None) -> None:
        self.on_beat = on_beat
        self._channels: list[Channel] = []
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self.paused = threading.Event()  # tests: a server that stops beating without dying
        threading.Thread(target=self._run, name="heartbeat", daemon=True).start()

    def add(self, channel: Channel) -> None:
        channel.beat()
        with self._lock:
            self._channels.append(channel)

    def remove(self, channel: Channel) -> None:
        with self._lock:
            if channel in self._channels:
                self._channels.remove(channel)

    def close(self) -> None:
        self._closed.set()

    def _run(self) -> None:
        while not self._closed.wait(BEAT_S):
            if self.paused.is_set():
                continue
            with self._lock:
                for ch in self._channels:
                    ch.beat()
            if self.on_beat is not None:
                try:
                    self.on_beat()
                except Exception as e:  # noqa: BLE001 - the heartbeat never stops
                    print(f"heartbeat: {type(e).__name__}: {e}")


class RobotSide:
    """The channel as a robot process polls it: ``is_set()`` at every servo tick. A stale heartbeat
    halts the arms (``bind`` hands it them) and holds there, polling, until the server beats again
    (True then only if it also stopped the trial) or ``parent_alive()`` says it is gone (True)."""

    def __init__(
        self,
        channel: Channel,
        parent_alive: Callable[[], bool] = lambda: True,
        on_trip: Callable[[float], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.mem, self.parent_alive, self.on_trip, self.clock = channel.mem, parent_alive, on_trip, clock
        self.group: Any = None
        self.trips = 0
        self.held_s = 0.0

    def bind(self, group: Any) -> None:
        """The arms to halt when the heartbeat stops (an ``ArmGroup`` with ``halt_arm``)."""
        self.group = group

    def set(self) -> None:
        self.mem[_STOP] = 1.0

    def is_set(self) -> bool:
        if self.mem[_STOP] != 0.0:
            return True
        for arm, k in _HOLD.items():
            if self.mem[k] != 0.0:
                self.mem[k] = 0.0
                if self.group is not None and arm in self.group.arms:
                    self.group.halt_arm(arm)
        limit = self.mem[_LIMIT]
        if limit > 0 and self.clock() - self.mem[_BEAT] > limit:
            self._hold(limit)
        return self.mem[_STOP] != 0.0

    def _hold(self, limit: float) -> None:
        self.trips += 1
        t0 = self.clock()
        if self.group is not None:
            for arm in self.group.arms:
                self.group.halt_arm(arm)
        if self.on_trip is not None:
            self.on_trip(t0 - self.mem[_BEAT])
        while self.mem[_STOP] == 0.0 and self.clock() - self.mem[_BEAT] > limit:
            if not self.parent_alive():
                self.mem[_STOP] = 1.0
                break
            time.sleep(0.002)
        self.held_s += self.clock() - t0
