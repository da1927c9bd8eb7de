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
from autonomy.harness.live import jpeg
from autonomy.kinematics import ArmSide, capsules, tip_positions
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
    since: float = 0.0  # when the server received it (monotonic s)
    created: float = 0.0  # when the trial asked it (Unix time [s]: the page's draw is timed against it)

    def waited_s(self) -> float:
        """How long it has waited for a person [s of wall time]."""
        return time.monotonic() - self.since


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


SUPERVISION = ("auto", "per-fragment", "confirm-detections", "confirm-plans", "supervised")
"""``auto`` asks nothing; ``per-fragment`` asks once per fragment: its first plan, shown with the
fragment's detection on the camera image (approved, the fragment is confirmed and the rest of
its attempts pass, as do moves to an arm's safe pose); ``confirm-detections`` asks about every
set of detections; ``confirm-plans`` about detections and every new plan (a replan inside an
approved plan's corridor passes); ``supervised`` about detections and every plan, replans
included."""

SAME_FRAGMENT_M = 0.008  # a plan toward this near an approved fragment is about that fragment [m]
IMAGE_WIDTH = 480  # camera images sent with a question [px], JPEG


def lowest_jaw_z(T_world_rcm: Any, q: Any, arm: ArmSide) -> float:
    """The height of the lowest point of the jaws (closed: they reach lowest) at joints q [m]."""
    caps = capsules(T_world_rcm, np.asarray(q, dtype=float), arm, 0.0)
    return float(min(min(c.a[2], c.b[2]) - c.radius for c in caps if ".jaw" in c.name))


def travel_m(tips: Any) -> float:
    """The length of a tip path (N, 3) [m]."""
    p = np.asarray(tips, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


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
        camera: Any = None,
        margin_m: float = 0.001,
    ) -> None:
        if supervision not in SUPERVISION:
            raise ValueError(f"supervision is one of {', '.join(SUPERVISION)}, not {supervision!r}")
        self.supervision = supervision
        self.stop, self.ask, self.answer, self.modes = stop, ask, answer, modes
        self.T_world_rcm = T_world_rcm or {}
        self.camera = camera  # the calibrated left camera (a CameraModel): outlines drawn on its image
        self.margin_m = margin_m  # the planner's safety margin, drawn under a plan's side view [m]
        self.corridors = Corridors()
        self.sink: Any = None  # the trial's events (``bind``): a change of supervision is one
        self.clock: Any = None
        self._shown: DetectionReview | None = None  # the last detections the arms chose from
        self._approved: list[tuple[float, float]] = []  # per-fragment: the fragments a person approved
        self._ids = itertools.count(1)
        self._answers: dict[int, dict[str, Any]] = {}
        self._modes: dict[str, ArmMode] = {"left": ArmMode(), "right": ArmMode()}
        self._queued: dict[str, list[ArmMode]] = {"left": [], "right": []}
        self._passed: dict[str, tuple[ArmMode, ...]] = {"left": (), "right": ()}

    def _put(self, kind: str, arm: ArmSide, t: float, content: dict[str, Any]) -> int:
        pid = next(self._ids)
        self.ask.put({"id": pid, "kind": kind, "arm": arm, "t": float(t), "content": content, "created": time.time()})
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

    def bind(self, sink: Any, clock: Any) -> None:
        """The trial's event sink and clock, for the changes of supervision made during it."""
        self.sink, self.clock = sink, clock

    def _drain(self) -> None:
        """Take the server's words: arms' modes (kept for ``arm_mode``), and changes of the
        supervision mode or the corridor's width (applied at once, each an event)."""
        from autonomy.events import SupervisionChanged

        while True:
            try:
                m = self.modes.get_nowait()
            except queue.Empty:
                return
            if "arm" in m:
                target = None if m["target"] is None else np.asarray(m["target"], dtype=float)
                self._queued[m["arm"]].append(ArmMode(m["mode"], target, m["closed"], m["by"], m["speed"]))
                continue
            if m.get("supervision") in SUPERVISION:
                self.supervision = m["supervision"]
            if m.get("corridor_m"):
                self.corridors.radius_m = float(m["corridor_m"])
            if self.sink is not None:
                t = float(self.clock.now()) if self.clock is not None else 0.0
                self.sink.emit(SupervisionChanged(t, self.supervision, self.corridors.radius_m, m.get("by", "")))

    def _picture(self, review: DetectionReview | None, only: int | None = None) -> dict[str, Any]:
        """The camera images a question is about, and each detection's outline drawn on the left
        one [px of the JPEG] (``only``: that detection alone): bytes kept by the server."""
        if review is None or review.images is None:
            return {}
        left, right = review.images
        k = IMAGE_WIDTH / left.shape[1]
        outlines = []
        for i, (o, p) in enumerate(zip(review.outlines, review.positions, strict=False)):
            if only is not None and i != only:
                continue
            pts = np.column_stack([np.asarray(o, dtype=float), np.full(len(o), p[2])]) if len(o) else np.zeros((0, 3))
            px = self.camera.project(pts) * k if self.camera is not None and len(pts) else np.zeros((0, 2))
            outlines.append({"index": i, "px": np.round(np.asarray(px), 1).tolist()})
        size = [IMAGE_WIDTH, int(round(left.shape[0] * k))]
        return {
            "image_size": size,
            "outlines_px": outlines,
            "_images": {"left": jpeg(left, IMAGE_WIDTH, 80), "right": jpeg(right, IMAGE_WIDTH, 80)},
        }

    def _fragment_number(self, toward: tuple[float, float] | None) -> int | None:
        """The number the fragment ``toward`` had among the detections last shown, if any."""
        if toward is None or self._shown is None:
            return None
        gaps = [float(np.hypot(p[0] - toward[0], p[1] - toward[1])) for p in self._shown.positions]
        k = int(np.argmin(gaps)) if gaps else -1
        return k if k >= 0 and gaps[k] <= SAME_FRAGMENT_M else None

    def ask_detections(self, review: DetectionReview) -> Any:
        self._drain()
        self._shown = review
        if self.supervision == "auto":
            return Answered(DetectionDecision("approve", "auto"))
        if self.supervision == "per-fragment":  # each fragment is confirmed with its first plan
            return Answered(DetectionDecision("approve", "per-fragment", note="confirmed with each fragment's plan"))
        content: dict[str, Any] = {
            "positions": [list(p) for p in review.positions],
            "outlines": [np.round(np.asarray(o), 5).tolist() for o in review.outlines],
            # each detection's tissue as its colour says: the probability it is diseased
            "p_diseased": [round(float(p), 4) for p in review.p_diseased],
            "fetch_p": review.fetch_p,  # from this probability of disease an arm fetches; below, it leaves it
        }
        pid = self._put("detections", review.arm, review.t, content | self._picture(review))

        def read(msg: dict[str, Any]) -> DetectionDecision:
            drop = tuple(int(i) for i in msg.get("drop", ()))
            add = tuple((float(x), float(y)) for x, y in msg.get("add", ()))
            named = {k: tuple(int(i) for i in msg.get(k, ())) for k in ("diseased", "healthy")}
            return DetectionDecision(msg["action"], msg["by"], drop, add, msg.get("note", ""), **named)

        return _RemoteQuestion(self, pid, read)

    def ask_plan(self, review: PlanReview) -> Any:
        self._drain()
        if self.supervision in ("auto", "confirm-detections"):
            return Answered(PlanDecision("approve", "auto"))
        per_fragment = self.supervision == "per-fragment"
        if per_fragment and review.toward is None:
            return Answered(PlanDecision("approve", "per-fragment", "a move to the arm's safe pose"))
        if per_fragment and any(
            np.hypot(x - review.toward[0], y - review.toward[1]) <= SAME_FRAGMENT_M for x, y in self._approved
        ):  # type: ignore[index]
            return Answered(PlanDecision("approve", "per-fragment", "the fragment was approved"))
        tips = low = None
        if review.arm in self.T_world_rcm:
            T_rcm = np.asarray(self.T_world_rcm[review.arm])
            tips = tip_positions(review.path, review.arm, T_rcm)
            low = [lowest_jaw_z(T_rcm, q, review.arm) for q in np.atleast_2d(review.path)]
            if self.supervision == "confirm-plans" and self.corridors.covers(review.arm, tips):
                return Answered(PlanDecision("approve", "corridor", "inside an approved plan's corridor"))
        number = self._fragment_number(review.toward)
        content = {
            "path": np.asarray(review.path).tolist(),
            "tips": None if tips is None else tips.tolist(),
            "start": np.asarray(review.T_start)[:3, 3].tolist(),
            "target": np.asarray(review.T_target)[:3, 3].tolist(),
            "stage": review.stage,
            "toward": None if review.toward is None else list(review.toward),
            "fragment": number,
            "travel_m": None if tips is None else travel_m(tips),
            "low_z": low,
            "margin_m": self.margin_m,
            "corridor_m": self.corridors.radius_m,
        }
        if per_fragment:  # the fragment's detection on the camera image, to confirm with the plan
            content |= self._picture(self._shown, number if number is not None else -1)
        pid = self._put("plan", review.arm, review.t, content)

        def read(msg: dict[str, Any]) -> PlanDecision:
            if tips is not None:
                if msg["action"] == "approve":
                    self.corridors.approve(review.arm, tips)
                else:
                    self.corridors.clear(review.arm)
            if per_fragment and msg["action"] == "approve" and review.toward is not None:
                self._approved.append(review.toward)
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
        self._drain()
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

    def __init__(self, ask: Any, answer: Any, modes: Any, on_change: Callable[[], None] | None = None) -> None:
        self.ask, self.answer, self.modes = ask, answer, modes
        self.on_change = on_change or (lambda: None)  # told (outside the lock) when what is pending changes
        self._lock = threading.Lock()
        self._pending: dict[int, Pending] = {}
        self._images: dict[int, dict[str, bytes]] = {}  # the camera images of a pending question, JPEG
        self.version = 0  # counts the changes of what is pending (a page waits for the next)
        self._changed = threading.Condition(self._lock)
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
                self.version += 1
                self._changed.notify_all()
                if "withdraw" in msg:
                    self._pending.pop(msg["withdraw"], None)
                    self._images.pop(msg["withdraw"], None)
                else:
                    content = dict(msg["content"])
                    images = content.pop("_images", None)
                    if images:
                        self._images[msg["id"]] = images
                    content["images"] = bool(images)
                    created = float(msg.get("created", time.time()))
                    item = Pending(msg["id"], msg["kind"], msg["arm"], msg["t"], content, time.monotonic(), created)
                    self._pending[msg["id"]] = item
            self.on_change()

    def close(self) -> None:
        self._closed.set()
        with self._lock:
            self._pending.clear()
            self._images.clear()
            self.version += 1
            self._changed.notify_all()

    def wait_change(self, after: int, timeout_s: float) -> int:
        """Wait until what is pending has changed since version ``after`` (or the timeout, or the
        trial's end); returns the version now. A page learns of a question as it comes."""
        with self._changed:
            self._changed.wait_for(lambda: self.version != after or self._closed.is_set(), timeout=timeout_s)
            return self.version

    def image(self, pending_id: int, side: str) -> bytes:
        """The JPEG of camera ``side`` a pending question is about (KeyError: no such question or image)."""
        with self._lock:
            return self._images[pending_id][side]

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
            self._images.pop(pending_id, None)
            self.version += 1
            self._changed.notify_all()
        self.on_change()
        msg: dict[str, Any] = {"id": pending_id, "action": decision.action, "by": decision.by, "note": decision.note}
        if isinstance(decision, DetectionDecision):
            msg["drop"], msg["add"] = list(decision.drop), [list(p) for p in decision.add]
            msg["diseased"], msg["healthy"] = list(decision.diseased), list(decision.healthy)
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

    def set_supervision(self, by: str, supervision: str | None = None, corridor_m: float | None = None) -> None:
        """Change the running trial's supervision mode or its corridor's width [m] (the trial
        records each change as an event)."""
        if supervision is not None and supervision not in SUPERVISION:
            raise ValueError(f"supervision is one of {', '.join(SUPERVISION)}, not {supervision!r}")
        if corridor_m is not None and not 0.0 < corridor_m <= 0.05:
            raise ValueError(f"a corridor is wider than 0 and at most 0.05 m, not {corridor_m}")
        self.modes.put({"supervision": supervision, "corridor_m": corridor_m, "by": by})

    def keep_alive(self, arm: str) -> None:
        """The person driving a manual arm is still there (the deadman's word, without a new target)."""
        with self._lock:
            self.last_word[arm] = time.monotonic()

    def quiet_for(self, arm: str) -> float:
        """Seconds since the last word about ``arm`` [s]."""
        with self._lock:
            return time.monotonic() - self.last_word[arm]
