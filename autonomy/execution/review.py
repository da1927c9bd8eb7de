"""The supervisor in the loop: detections and plans put to a person, and arms driven by hand.

A question holds only the arm it is about. Asked, it is answered at once (a script, auto
supervision, an approved corridor) or later: meanwhile the arm stands still with the question
kept in its slot, sim time goes on, and the other arm keeps working or following a person's
targets. Each cycle looks at the held questions; an answer is taken as if given when asked
(the detections a person approved, less those no longer seen; the plan, kept to run from where
the arm still stands). No wait here ever blocks, so a stop is seen at the next cycle.

Manual arms: every change of an arm's mode is an event; an arm taken by hand gives its
fragment and the token back and drops its question; its moves are the person's own targets,
never put to them again as questions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.events import DetectionsReviewed, EventSink, ModeChanged, PlanReviewed
from autonomy.execution.arm_task import Jaws, Move
from autonomy.execution.look import Look
from autonomy.execution.slots import ArmSlot
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import ArmSide
from autonomy.perception.fragments import FragmentDetection
from autonomy.ports import (
    ArmMode,
    DetectionDecision,
    DetectionReview,
    PlanDecision,
    PlanReview,
    Question,
    Supervisor,
)

Fragments = tuple[FragmentDetection, ...]


@dataclass(frozen=True)
class Held:
    """A question an arm waits on: about the ``fragments`` it was shown, or about a plan (the
    ``path`` for the ``stage``'s move to ``target``), asked at ``t`` [s]."""

    kind: str  # "detections" or "plan"
    question: Question[DetectionDecision] | Question[PlanDecision]
    t: float
    fragments: Fragments = ()
    stage: str = ""
    target: Array | None = None
    path: Array | None = None
    plan: int = 0  # the plan for both arms this path is one half of (0: none)


def added_fragment(x: float, y: float, size: float = 0.01, height: float = 0.005) -> FragmentDetection:
    """A fragment a person marked by position: a square of ``size`` at (x, y), jaws along x [m]."""
    h = size / 2
    outline = np.array([[x - h, y - h], [x + h, y - h], [x + h, y + h], [x - h, y + h]])
    c = np.array([x, y, height])
    return FragmentDetection(c, np.array([x, y, height / 2]), 0.0, outline, (size, size), np.zeros(2), np.zeros(2))


def _positions(fragments: Fragments) -> tuple[tuple[float, float, float], ...]:
    return tuple((float(d.centroid[0]), float(d.centroid[1]), float(d.centroid[2])) for d in fragments)


class Review:
    """Puts questions to the supervisor for the arms, and takes their answers when they come."""

    def __init__(self, supervisor: Supervisor, sink: EventSink, cfg: ExecutionConfig) -> None:
        self.supervisor, self.sink, self.cfg = supervisor, sink, cfg

    # ---- detections -------------------------------------------------------------------------
    def detections(
        self, slot: ArmSlot, fragments: Fragments, t: float, images: tuple[Array, Array] | None = None
    ) -> Fragments | None:
        """The detections the arm may choose from, as the supervisor decides; None (and the arm
        held) while the question waits. ``images``: the stereo pair they were seen in."""
        outlines = tuple(np.asarray(d.outline) for d in fragments)
        tissue = tuple(float(d.p_diseased) for d in fragments)
        review = DetectionReview(slot.name, _positions(fragments), t, outlines, images, tissue, self.cfg.tissue_min_p)
        question = self.supervisor.ask_detections(review)
        decision = question.decision()
        if decision is None:
            slot.question = Held("detections", question, t, fragments)
            return None
        return self._decided(slot.name, fragments, decision, t, None)

    def _decided(
        self, arm: ArmSide, fragments: Fragments, decision: DetectionDecision, t: float, now: Look | None
    ) -> Fragments:
        """The detections after a decision; with ``now`` (a later look), those approved but no
        longer seen are left out (the other arm may have taken one meanwhile), and the tissue a
        person named goes with each one as it is seen now."""
        out: Fragments = fragments
        added: Fragments = ()
        sure: dict[int, float] = {}  # by index among those shown: the tissue a person named
        if decision.action == "reject":
            out = ()
        elif decision.action == "edit":
            named = (*decision.drop, *decision.diseased, *decision.healthy)
            bad = sorted({i for i in named if not 0 <= i < len(fragments)})
            if bad:
                raise ValueError(f"detection edit names unknown indices {bad} of {len(fragments)} detections")
            sure = {i: 1.0 for i in decision.diseased} | {i: 0.0 for i in decision.healthy}  # a person's word
            kept = [i for i in range(len(fragments)) if i not in set(decision.drop)]
            out = tuple(replace(fragments[i], p_diseased=sure[i]) if i in sure else fragments[i] for i in kept)
            sure = {k: sure[i] for k, i in enumerate(kept) if i in sure}  # by index among those kept
            added = tuple(added_fragment(x, y) for x, y in decision.add)
        current = out
        if now is not None:  # each approved detection as it is seen now, if it still is
            pairs = [(k, d, m) for k, d in enumerate(out) if (m := self._seen_now(d, now)) is not None]
            out = tuple(d for _, d, _ in pairs)
            current = tuple(replace(m, p_diseased=sure[k]) if k in sure else m for k, _, m in pairs)
        # The record says what the person approved; the arms go where the fragments are now.
        self.sink.emit(DetectionsReviewed(t, arm, _positions(out + added), decision.action, decision.by))
        return current + added

    def _seen_now(self, d: FragmentDetection, now: Look) -> FragmentDetection | None:
        """The detection of ``now`` nearest ``d`` within ``same_fragment_m``, or None."""
        gaps = [float(np.hypot(*(d.centroid[:2] - s.centroid[:2]))) for s in now.surface]
        k = int(np.argmin(gaps)) if gaps else -1
        return now.surface[k] if k >= 0 and gaps[k] <= self.cfg.same_fragment_m else None

    # ---- plans ------------------------------------------------------------------------------
    def plan(
        self, slot: ArmSlot, path: Array, move: Move, T_start: Array, now: float, plan: int = 0
    ) -> PlanDecision | None:
        """The supervisor's decision on a plan for the arm's ``move``; None (and the arm held)
        while the question waits. A manual arm's move is the person's own target: not asked."""
        if slot.mode == "manual":
            decision = PlanDecision("approve", f"{slot.mode_by} (by hand)", "the person's own target")
        else:
            attempt = slot.machine.attempt if slot.machine is not None else None
            toward = None if attempt is None else (attempt.x, attempt.y)
            review = PlanReview(slot.name, path, T_start, move.target, now, move.stage, toward)
            question = self.supervisor.ask_plan(review)
            got = question.decision()
            if got is None:
                slot.question = Held("plan", question, now, (), move.stage, move.target, path, plan)
                return None
            decision = got
        self.sink.emit(PlanReviewed(now, slot.name, decision.action, decision.by))
        return decision

    # ---- answers that come later ------------------------------------------------------------
    def answered(self, slot: ArmSlot, look: Look, t: float) -> tuple[Held, Fragments | PlanDecision] | None:
        """The held question's answer, if it has come (the arm is no longer held): the
        detections to choose from, or the plan decision (the event is emitted here)."""
        held = slot.question
        if not isinstance(held, Held):
            return None
        decision = held.question.decision()
        if decision is None:
            return None
        slot.question = None
        if isinstance(decision, DetectionDecision):
            return held, self._decided(slot.name, held.fragments, decision, t, look)
        self.sink.emit(PlanReviewed(t, slot.name, decision.action, decision.by))
        return held, decision

    @staticmethod
    def asking_detections(slots: dict[ArmSide, ArmSlot], arm: ArmSide) -> bool:
        """Whether an arm other than ``arm`` waits for a person's word on the detections (one
        question about them at a time: its answer serves both arms)."""
        return any(
            isinstance(s.question, Held) and s.question.kind == "detections" for a, s in slots.items() if a != arm
        )

    def withdraw(self, slot: ArmSlot) -> None:
        """The arm's question no longer stands."""
        if isinstance(slot.question, Held):
            slot.question.question.withdraw()
        slot.question = None

    # ---- arms by hand -----------------------------------------------------------------------
    def modes(self, slots: dict[ArmSide, ArmSlot], t: float, jaws: Callable[[ArmSide, Jaws], None]) -> dict:
        """Each arm's mode now; returns the manual arms' (newest) modes. Every change is an
        event, those passed between two looks included; an arm taken by hand drops its question
        and what autonomy planned, and ends its attempt (``jaws`` opens them if need be)."""
        manual: dict[ArmSide, ArmMode] = {}
        for arm, slot in slots.items():
            mode = self.supervisor.arm_mode(arm)
            for m in (*self.supervisor.passed_modes(arm), mode):
                if m.mode != slot.mode:
                    self._changed(slot, m, t, jaws)
            if mode.mode == "manual":
                slot.mode_by = mode.by
                manual[arm] = mode
        return manual

    def _changed(self, slot: ArmSlot, mode: ArmMode, t: float, jaws: Callable[[ArmSide, Jaws], None]) -> None:
        slot.mode, slot.mode_by = mode.mode, mode.by
        self.sink.emit(ModeChanged(t, slot.name, mode.mode, mode.by))
        if mode.mode != "manual":
            return
        self.withdraw(slot)
        slot.forget_plans()  # what autonomy planned or had approved is not the person's
        if slot.machine is not None:
            opened = slot.machine.hand_over(t)
            if opened is not None:
                jaws(slot.name, opened)

    def manual_intent(self, slot: ArmSlot, mode: ArmMode, jaws: Callable[[ArmSide, Jaws], None]) -> Move | None:
        """A still manual arm: its jaws as the person set them, and a move to their target
        unless it is there already (as far as the robot can tell)."""
        if mode.closed is not None and mode.closed == slot.jaws_open:
            jaws(slot.name, Jaws("manual", mode.closed))
        if mode.target is None:
            return None
        tol = float(np.deg2rad(self.cfg.tol_deg))
        dp, dr = pose_error(slot.est.estimate(slot.driver.joints()), mode.target)
        if dp > self.cfg.grasp_tol_m or dr > tol:
            return Move("manual", mode.target, self.cfg.grasp_tol_m, tol, None, speed_mps=mode.speed_mps)
        return None
