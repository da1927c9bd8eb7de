"""A person supervising a trial over HTTP, with the trial in its own process.

The trial's process asks (:class:`TrialSideSupervisor` is its ``Supervisor``) and goes on:
the arm a question is about waits for the answer, the rest of the robot does not. The
server's process lists what is pending and answers (:class:`ServerSideSupervisor`). They
talk through three queues of plain data: questions up, answers down, arm modes down. A trial
that is stopped (cancel, e-stop) withdraws what it still asks, so nothing runs unapproved.
"""

from __future__ import annotations

import itertools
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from autonomy.execution.corridor import Corridors
from autonomy.kinematics import ArmSide, tip_positions
from autonomy.ports import (
    Answered,
    ArmMode,
    DetectionDecision,
    DetectionReview,
    FaultDecision,
    FaultReview,
    PlanDecision,
    PlanReview,
)

POLL_S = 0.05


@dataclass(frozen=True)
class Pending:
    """One question waiting for a person: ``detections``, ``plan`` or ``fault`` (an arm halted
    for a fault, or backed off after its plans kept failing, content ``kind`` ``fault`` or
    ``stuck``: may it go on?), with what it is about."""

    id: int
    kind: str
    arm: str
    t: float
    content: dict[str, Any]


def _mode_message(arm: str, mode: ArmMode) -> dict[str, Any]:
    target = None if mode.target is None else np.asarray(mode.target).tolist()
    return {
        "arm": arm,
        "mode": mode.mode,
        "target": target,
        "closed": mode.closed,
        "by": mode.by,
        "speed": mode.speed_mps,
    }


SUPERVISION = ("auto", "confirm-detections", "confirm-plans", "supervised")
"""``auto`` asks nothing; ``confirm-detections`` asks about every set of detections;
``confirm-plans`` about detections and every new plan (a replan inside an approved plan's
corridor passes); ``supervised`` about detections and every plan, replans included."""


class _RemoteQuestion:
    """A question sent to the server, answered when a person answers it (never blocks)."""

    def __init__(self, owner: TrialSideSupervisor, pid: int, read: Callable[[dict[str, Any]], Any]) -> None:
        self._owner, self._pid, self._read = owner, pid, read
        self._decision: Any = None

    def decision(self) -> Any:
        if self._decision is None:
            msg = self._owner._answer(self._pid)
            if msg is not None:
                self._decision = self._read(msg)
        return self._decision

    def withdraw(self) -> None:
        if self._decision is None:
            self._owner.ask.put({"withdraw": self._pid})
            self._owner._answers.pop(self._pid, None)


class TrialSideSupervisor:
    """The trial's Supervisor: puts to the server what the supervision mode says a person
    decides, and takes the answers as they come.

    ``T_world_rcm``: each arm's mount, to see a plan's jaw tips (for the approved corridors)."""

    def __init__(
        self,
        supervision: str,
        stop: Any,
        ask: Any,
        answer: Any,
        modes: Any,
        T_world_rcm: dict[str, Any] | None = None,
    ) -> None:
        if supervision not in SUPERVISION:
            raise ValueError(f"supervision is one of {', '.join(SUPERVISION)}, not {supervision!r}")
        self.supervision = supervision
        self.stop, self.ask, self.answer, self.modes = stop, ask, answer, modes
        self.T_world_rcm = T_world_rcm or {}
        self.corridors = Corridors()
        self._ids = itertools.count(1)
        self._answers: dict[int, dict[str, Any]] = {}
        self._modes: dict[str, ArmMode] = {"left": ArmMode(), "right": ArmMode()}
        self._queued: dict[str, list[ArmMode]] = {"left": [], "right": []}
        self._passed: dict[str, tuple[ArmMode, ...]] = {"left": (), "right": ()}

    def _put(self, kind: str, arm: ArmSide, t: float, content: dict[str, Any]) -> int:
        pid = next(self._ids)
        self.ask.put({"id": pid, "kind": kind, "arm": arm, "t": float(t), "content": content})
        return pid

    def _answer(self, pid: int) -> dict[str, Any] | None:
        """The server's answer to question ``pid``, if it has come."""
        while True:
            try:
                msg = self.answer.get_nowait()
            except queue.Empty:
                break
            self._answers[int(msg["id"])] = msg
        return self._answers.pop(pid, None)

    def ask_detections(self, review: DetectionReview) -> Any:
        if self.supervision == "auto":
            return Answered(DetectionDecision("approve", "auto"))
        pid = self._put("detections", review.arm, review.t, {"positions": [list(p) for p in review.positions]})

        def read(msg: dict[str, Any]) -> DetectionDecision:
            drop = tuple(int(i) for i in msg.get("drop", ()))
            add = tuple((float(x), float(y)) for x, y in msg.get("add", ()))
            return DetectionDecision(msg["action"], msg["by"], drop, add, msg.get("note", ""))

        return _RemoteQuestion(self, pid, read)

    def ask_plan(self, review: PlanReview) -> Any:
        if self.supervision in ("auto", "confirm-detections"):
            return Answered(PlanDecision("approve", "auto"))
        tips = None
        if review.arm in self.T_world_rcm:
            tips = tip_positions(review.path, review.arm, np.asarray(self.T_world_rcm[review.arm]))
            if self.supervision == "confirm-plans" and self.corridors.covers(review.arm, tips):
                return Answered(PlanDecision("approve", "corridor", "inside an approved plan's corridor"))
        content = {
            "path": np.asarray(review.path).tolist(),
            "tips": None if tips is None else tips.tolist(),
            "start": np.asarray(review.T_start)[:3, 3].tolist(),
            "target": np.asarray(review.T_target)[:3, 3].tolist(),
        }
        pid = self._put("plan", review.arm, review.t, content)

        def read(msg: dict[str, Any]) -> PlanDecision:
            if tips is not None:
                if msg["action"] == "approve":
                    self.corridors.approve(review.arm, tips)
                else:
                    self.corridors.clear(review.arm)
            return PlanDecision(msg["action"], msg["by"], msg.get("note", ""))

        return _RemoteQuestion(self, pid, read)

    def ask_fault(self, review: FaultReview) -> Any:
        """A fault is asked whatever the supervision mode: a halted arm goes on only on a person's
        word. An arm backed off after failed plans is asked when a person supervises the trial;
        unsupervised (``auto``), it goes on with the next fragment."""
        if review.kind == "stuck" and self.supervision == "auto":
            return Answered(FaultDecision("approve", "auto", "no person supervises: the arm goes on"))
        pid = self._put("fault", review.arm, review.t, {"why": review.why, "kind": review.kind})

        def read(msg: dict[str, Any]) -> FaultDecision:
            return FaultDecision(msg["action"], msg["by"], msg.get("note", ""))

        return _RemoteQuestion(self, pid, read)

    def arm_mode(self, arm: ArmSide) -> ArmMode:
        """The server's newest word on the arm; the words before it since the last call are
        kept for :meth:`passed_modes`, so that no change of mode goes unrecorded."""
        while True:
            try:
                m = self.modes.get_nowait()
            except queue.Empty:
                break
            target = None if m["target"] is None else np.asarray(m["target"], dtype=float)
            self._queued[m["arm"]].append(ArmMode(m["mode"], target, m["closed"], m["by"], m["speed"]))
        words = self._queued[arm]
        if words:
            self._passed[arm] = tuple(words)[:-1]
            self._modes[arm] = words[-1]
            words.clear()
        return self._modes[arm]

    def passed_modes(self, arm: ArmSide) -> tuple[ArmMode, ...]:
        passed, self._passed[arm] = self._passed[arm], ()
        return passed


class ServerSideSupervisor:
    """The server's view of a running trial's questions, and its word on the arms' modes."""

    def __init__(self, ask: Any, answer: Any, modes: Any) -> None:
        self.ask, self.answer, self.modes = ask, answer, modes
        self._lock = threading.Lock()
        self._pending: dict[int, Pending] = {}
        self._modes: dict[str, ArmMode] = {"left": ArmMode(), "right": ArmMode()}
        self.last_word: dict[str, float] = {"left": 0.0, "right": 0.0}  # monotonic s of each arm's driver's last word
        self._closed = threading.Event()
        self._reader = threading.Thread(target=self._read, name="supervision-reader", daemon=True)
        self._reader.start()

    def _read(self) -> None:
        while not self._closed.is_set():
            try:
                msg = self.ask.get(timeout=POLL_S)
            except (queue.Empty, EOFError, OSError):
                continue
            with self._lock:
                if "withdraw" in msg:
                    self._pending.pop(msg["withdraw"], None)
                else:
                    self._pending[msg["id"]] = Pending(msg["id"], msg["kind"], msg["arm"], msg["t"], msg["content"])

    def close(self) -> None:
        self._closed.set()
        with self._lock:
            self._pending.clear()

    def pending(self) -> list[Pending]:
        with self._lock:
            return sorted(self._pending.values(), key=lambda p: p.id)

    def kind_of(self, pending_id: int) -> str:
        with self._lock:
            return self._pending[pending_id].kind

    def decide(self, pending_id: int, decision: DetectionDecision | PlanDecision | FaultDecision) -> Pending:
        """Answer a pending question (KeyError when there is no such question waiting)."""
        with self._lock:
            item = self._pending.pop(pending_id)
        msg: dict[str, Any] = {"id": pending_id, "action": decision.action, "by": decision.by, "note": decision.note}
        if isinstance(decision, DetectionDecision):
            msg["drop"], msg["add"] = list(decision.drop), [list(p) for p in decision.add]
        self.answer.put(msg)
        return item

    def arm_mode(self, arm: str) -> ArmMode:
        with self._lock:
            return self._modes[arm]

    def set_mode(self, arm: str, mode: ArmMode) -> None:
        with self._lock:
            self._modes[arm] = mode
            self.last_word[arm] = time.monotonic()
        self.modes.put(_mode_message(arm, mode))

    def keep_alive(self, arm: str) -> None:
        """The person driving a manual arm is still there (the deadman's word, without a new target)."""
        with self._lock:
            self.last_word[arm] = time.monotonic()

    def quiet_for(self, arm: str) -> float:
        """Seconds since the last word about ``arm`` [s]."""
        with self._lock:
            return time.monotonic() - self.last_word[arm]
