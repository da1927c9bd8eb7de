"""Failure labels and notes: the sim's truth or a person's word on what went wrong in a trial."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request
from sqlalchemy import select

from server.api.auth import OPERATE, READ
from server.api.routes.common import TrialId, trial_or_404
from server.api.schemas import FailureList, FailureOut, LabelIn, NoteIn, NoteList, NoteOut
from server.models import FailureRow, NoteRow

router = APIRouter(tags=["labels"])


@router.get("/api/trials/{trial_id}/failures", response_model=FailureList)
def failures(trial_id: TrialId, request: Request, _role: str = Depends(READ)) -> FailureList:
    """Every failure mode of the trial: labelled by the sim's truth or by a person."""
    trial_or_404(request, trial_id)
    q = select(FailureRow).where(FailureRow.trial_id == trial_id).order_by(FailureRow.id)
    with request.app.state.factory() as s:
        rows = [FailureOut.model_validate(f, from_attributes=True) for f in s.scalars(q)]
    return FailureList(trial_id=trial_id, failures=rows)


@router.post("/api/trials/{trial_id}/labels", status_code=201, response_model=FailureOut)
def add_label(trial_id: TrialId, body: LabelIn, request: Request, role: str = Depends(OPERATE)) -> FailureOut:
    trial_or_404(request, trial_id)
    row = FailureRow(trial_id=trial_id, source="person", by=role, **body.model_dump())
    with request.app.state.factory() as s:
        s.add(row)
        s.commit()
        return FailureOut.model_validate(row, from_attributes=True)


@router.get("/api/trials/{trial_id}/notes", response_model=NoteList)
def notes(trial_id: TrialId, request: Request, _role: str = Depends(READ)) -> NoteList:
    trial_or_404(request, trial_id)
    q = select(NoteRow).where(NoteRow.trial_id == trial_id).order_by(NoteRow.id)
    with request.app.state.factory() as s:
        return NoteList(
            trial_id=trial_id, notes=[NoteOut.model_validate(n, from_attributes=True) for n in s.scalars(q)]
        )


@router.post("/api/trials/{trial_id}/notes", status_code=201, response_model=NoteOut)
def add_note(trial_id: TrialId, body: NoteIn, request: Request, role: str = Depends(OPERATE)) -> NoteOut:
    trial_or_404(request, trial_id)
    row = NoteRow(trial_id=trial_id, by=role, text=body.text)
    with request.app.state.factory() as s:
        s.add(row)
        s.commit()
        return NoteOut.model_validate(row, from_attributes=True)
