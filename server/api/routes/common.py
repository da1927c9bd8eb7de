"""What the routers share: the trial an id names (404 when none), a trial as its API shape."""

from __future__ import annotations

from typing import Annotated

from fastapi import HTTPException, Path, Query, Request
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.api.schemas import EventOut, TrialOut
from server.models import EventRow, FailureRow, NoteRow, Trial
from server.worker import TrialWorker

MAX_ID = 2**63 - 1  # SQLite's integers: a larger id is a 422, never an overflow
TrialId = Annotated[int, Path(ge=1, le=MAX_ID, description="a trial's id")]
After = Annotated[int, Query(ge=0, le=MAX_ID, description="only events after this sequence number")]


def trial_or_404(request: Request, trial_id: int) -> Trial:
    with request.app.state.factory() as s:
        t = s.get(Trial, trial_id)
    if t is None:
        raise HTTPException(404, f"no trial {trial_id}")
    return t


def trial_out(t: Trial) -> TrialOut:
    return TrialOut.model_validate(t, from_attributes=True)


def annotated(s: Session, trials: list[Trial]) -> list[TrialOut]:
    """Trials with what people wrote on them: the newest note, the count, the labels (two queries
    for the whole list)."""
    outs = {t.id: trial_out(t) for t in trials}
    if not outs:
        return []
    for n in s.scalars(select(NoteRow).where(NoteRow.trial_id.in_(outs)).order_by(NoteRow.id)):
        out = outs[n.trial_id]
        out.note, out.notes = n.text, out.notes + 1
    person = select(FailureRow).where(FailureRow.trial_id.in_(outs), FailureRow.source == "person")
    for f in s.scalars(person.order_by(FailureRow.id)):
        outs[f.trial_id].labels.append(f.mode)
    return list(outs.values())


def worker_of(request: Request) -> TrialWorker:
    return request.app.state.worker  # type: ignore[no-any-return]


def events_after(request: Request, trial_id: int, after: int, limit: int) -> list[EventOut]:
    q = select(EventRow).where(EventRow.trial_id == trial_id, EventRow.seq > after).order_by(EventRow.seq).limit(limit)
    with request.app.state.factory() as s:
        return [EventOut.model_validate(e, from_attributes=True) for e in s.scalars(q)]
