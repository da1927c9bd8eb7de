"""A person supervising a trial over HTTP: what waits for a decision, and the arms' modes.

The trial's thread asks (:class:`HttpSupervisor` is the trial's ``Supervisor``) and blocks until
a decision is posted; the API thread lists what is pending and posts decisions. A trial that is
stopped (cancel, e-stop) rejects whatever is pending, so that nothing runs unapproved.
"""

from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonomy.kinematics import ArmSide
from autonomy.ports import ArmMode, DetectionDecision, DetectionReview, PlanDecision, PlanReview


@dataclass
class Pending:
    """One question waiting for a person: ``detections`` or ``plan``, with what it is about."""

    id: int
    kind: str
    arm: ArmSide
    t: float
    content: dict[str, Any]
    done: threading.Event = field(default_factory=threading.Event)
    decision: Any = None


class Stopped(Exception):
    """The trial was stopped while it waited for a person."""


class HttpSupervisor:
    """Supervisor whose answers come from HTTP decisions; ``auto`` approves without asking."""

    def __init__(self, supervised: bool, stop: threading.Event) -> None:
        self.supervised = supervised
        self.stop = stop
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._pending: dict[int, Pending] = {}
        self._modes: dict[str, ArmMode] = {"left": ArmMode(), "right": ArmMode()}

    # ---- the trial's side ----------------------------------------------------------------------
    def _ask(self, kind: str, arm: ArmSide, t: float, content: dict[str, Any], refuse: Any) -> Any:
        item = Pending(next(self._ids), kind, arm, t, content)
        with self._lock:
            self._pending[item.id] = item
        while not item.done.wait(0.05):
            if self.stop.is_set():
                with self._lock:
                    self._pending.pop(item.id, None)
                return refuse
        return item.decision

    def review_detections(self, review: DetectionReview) -> DetectionDecision:
        if not self.supervised:
            return DetectionDecision("approve", "auto")
        content = {"positions": [list(p) for p in review.positions]}
        return self._ask("detections", review.arm, review.t, content, DetectionDecision("reject", "stop"))  # type: ignore[no-any-return]

    def review_plan(self, review: PlanReview) -> PlanDecision:
        if not self.supervised:
            return PlanDecision("approve", "auto")
        content = {
            "path": np.asarray(review.path).tolist(),
            "start": np.asarray(review.T_start)[:3, 3].tolist(),
            "target": np.asarray(review.T_target)[:3, 3].tolist(),
        }
        return self._ask("plan", review.arm, review.t, content, PlanDecision("reject", "stop", "trial stopped"))  # type: ignore[no-any-return]

    def arm_mode(self, arm: ArmSide) -> ArmMode:
        with self._lock:
            return self._modes[arm]

    # ---- the API's side ------------------------------------------------------------------------
    def pending(self) -> list[Pending]:
        with self._lock:
            return sorted(self._pending.values(), key=lambda p: p.id)

    def decide(self, pending_id: int, decision: Any) -> Pending:
        """Answer a pending question (KeyError when there is no such question waiting)."""
        with self._lock:
            item = self._pending.pop(pending_id)
        item.decision = decision
        item.done.set()
        return item

    def kind_of(self, pending_id: int) -> str:
        with self._lock:
            return self._pending[pending_id].kind

    def set_mode(self, arm: str, mode: ArmMode) -> None:
        with self._lock:
            self._modes[arm] = mode
