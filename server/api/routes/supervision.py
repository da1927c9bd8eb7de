"""Supervision: what a running trial asks a person, their answers, and the e-stop."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import Response

from autonomy.ports import DetectionDecision, FaultDecision, PlanDecision
from server.api.auth import OPERATE, READ
from server.api.routes.common import TrialId, trial_or_404, worker_of
from server.api.schemas import (
    Decision,
    DecisionOut,
    EstopState,
    Message,
    PendingList,
    PendingOut,
    RunningPending,
    SupervisionChange,
)

router = APIRouter()


def _supervisor(request: Request, trial_id: int) -> Any:
    t = trial_or_404(request, trial_id)
    worker = worker_of(request)
    if t.status != "running" or worker.running != trial_id or worker.supervisor is None:
        raise HTTPException(409, f"trial {trial_id} is {t.status}, not running: nothing waits for a decision")
    return worker.supervisor


@router.get("/api/trials/{trial_id}/pending", response_model=PendingList, tags=["supervision"])
def pending(
    trial_id: TrialId,
    request: Request,
    after: Annotated[
        int | None, Query(ge=0, description="wait until what is pending differs from this version")
    ] = None,
    wait_s: Annotated[float, Query(ge=0, le=5, description="how long to wait for that change at most [s]")] = 2.0,
    _role: str = Depends(READ),
) -> PendingList:
    """What the running trial waits on a person for. With ``after`` (the ``version`` of an earlier
    answer) the call waits until that changes, up to ``wait_s``: a page learns of a question as
    it comes, without polling."""
    t = trial_or_404(request, trial_id)
    worker = worker_of(request)
    sup = worker.supervisor
    if t.status != "running" or worker.running != trial_id or sup is None:
        return PendingList(trial_id=t.id, pending=[], version=0)
    version = sup.wait_change(after, wait_s) if after is not None else sup.version
    items = [PendingOut.model_validate(vars(p) | {"waited_s": p.waited_s()}) for p in sup.pending()]
    return PendingList(trial_id=trial_id, pending=items, version=version)


@router.get("/api/pending", response_model=RunningPending, tags=["supervision"])
def running_pending(
    request: Request,
    after: Annotated[int | None, Query(ge=0, description="wait until what waits differs from this version")] = None,
    wait_s: Annotated[float, Query(ge=0, le=5, description="how long to wait for that change at most [s]")] = 2.0,
    _role: str = Depends(READ),
) -> RunningPending:
    """What waits for a person in whichever trial is running (none: ``trial_id`` null). With
    ``after`` the call waits for the next change, a trial's start and end included: a page
    learns of a new trial's first question as it is asked."""
    worker = worker_of(request)
    version = worker.wait_questions(after, wait_s) if after is not None else worker.questions_version
    sup, tid = worker.supervisor, worker.running
    if sup is None or tid is None:
        return RunningPending(trial_id=None, pending=[], version=version)
    items = [PendingOut.model_validate(vars(p) | {"waited_s": p.waited_s()}) for p in sup.pending()]
    return RunningPending(trial_id=tid, pending=items, version=version)


@router.get(
    "/api/trials/{trial_id}/pending/{pending_id}/{side}.jpg",
    tags=["supervision"],
    response_class=Response,
    responses={200: {"content": {"image/jpeg": {}}, "description": "the camera image the question is about"}},
)
def pending_image(
    trial_id: TrialId, pending_id: int, side: str, request: Request, _role: str = Depends(READ)
) -> Response:
    """The left or right camera image a pending question's detections were seen in."""
    if side not in ("left", "right"):
        raise HTTPException(404, f"no camera {side!r}: left or right")
    sup = _supervisor(request, trial_id)
    try:
        jpeg = sup.image(pending_id, side)
    except KeyError:
        raise HTTPException(404, f"no image for pending item {pending_id} in trial {trial_id}") from None
    return Response(jpeg, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=600"})


@router.post("/api/trials/{trial_id}/supervision", response_model=Message, tags=["supervision"])
def change_supervision(
    trial_id: TrialId, body: SupervisionChange, request: Request, role: str = Depends(OPERATE)
) -> Message:
    """Change the running trial's supervision mode or corridor width; the trial records it as an event."""
    if body.supervision is None and body.corridor_m is None:
        raise HTTPException(422, "give supervision, corridor_m or both")
    sup = _supervisor(request, trial_id)
    sup.set_supervision(f"{role} (api)", body.supervision, body.corridor_m)  # the trial's row keeps how it began
    what = ", ".join(
        x
        for x in (
            body.supervision and f"supervision {body.supervision}",
            body.corridor_m and f"corridor {body.corridor_m * 1e3:g} mm",
        )
        if x
    )
    return Message(detail=f"{what}: from the next question")


@router.post("/api/trials/{trial_id}/decisions", response_model=DecisionOut, tags=["supervision"])
def decide(trial_id: TrialId, body: Decision, request: Request, role: str = Depends(OPERATE)) -> DecisionOut:
    sup = _supervisor(request, trial_id)
    try:
        kind = sup.kind_of(body.pending_id)
    except KeyError:
        raise HTTPException(404, f"nothing pending with id {body.pending_id} in trial {trial_id}") from None
    by = f"{role} (api)"
    decision: Any
    if kind in ("plan", "fault"):
        if body.action == "edit" or body.drop or body.add or body.diseased or body.healthy:
            raise HTTPException(422, f"a {kind} is approved or rejected, not edited")
        decision = (PlanDecision if kind == "plan" else FaultDecision)(body.action, by, body.note)
    else:
        if body.action != "edit" and (body.drop or body.add or body.diseased or body.healthy):
            raise HTTPException(422, "drop, add, diseased and healthy go with action 'edit'")
        item = next((p for p in sup.pending() if p.id == body.pending_id), None)
        if item is None:
            raise HTTPException(409, f"pending item {body.pending_id} was answered or withdrawn meanwhile")
        n = len(item.content["positions"])
        for name in ("drop", "diseased", "healthy"):
            bad = [i for i in getattr(body, name) if not 0 <= i < n]
            if bad:
                raise HTTPException(422, f"{name}: no detections {bad} among {n}")
        both = sorted(set(body.diseased) & set(body.healthy))
        if both:
            raise HTTPException(422, f"detections {both} are named both diseased and healthy")
        decision = DetectionDecision(
            body.action, by, tuple(body.drop), tuple(body.add), body.note, tuple(body.diseased), tuple(body.healthy)
        )
    try:
        sup.decide(body.pending_id, decision)
    except KeyError:
        raise HTTPException(409, f"pending item {body.pending_id} was answered or withdrawn meanwhile") from None
    return DecisionOut(pending_id=body.pending_id, kind=kind, action=body.action)


def _estop_state(request: Request) -> EstopState:
    w = worker_of(request)
    return EstopState(
        engaged=w.estop.is_set(),
        by=w.estop_by,
        running_trial=w.running,
        queue_paused=w.paused.is_set(),
        paused_why=w.paused_why,
        queued=w.queued(),
    )


@router.post("/api/estop", response_model=EstopState, tags=["e-stop"])
def estop(request: Request, role: str = Depends(OPERATE)) -> EstopState:
    """Stop the running trial now and start no other until the e-stop is reset (latched)."""
    worker_of(request).engage_estop(role)
    return _estop_state(request)


@router.post("/api/estop/reset", response_model=EstopState, tags=["e-stop"])
def estop_reset(request: Request, _role: str = Depends(OPERATE)) -> EstopState:
    """Release the e-stop. Nothing starts by itself: queued trials wait for ``/api/queue/resume``."""
    worker_of(request).reset_estop()
    return _estop_state(request)


@router.post(
    "/api/queue/resume",
    response_model=EstopState,
    tags=["e-stop"],
    responses={409: {"model": Message, "description": "the e-stop is engaged"}},
)
def queue_resume(request: Request, _role: str = Depends(OPERATE)) -> EstopState:
    """Let queued trials start again, in order (after an e-stop's reset, or a restart)."""
    try:
        worker_of(request).resume()
    except RuntimeError as e:
        raise HTTPException(409, str(e)) from None
    return _estop_state(request)


@router.get("/api/estop", response_model=EstopState, tags=["e-stop"])
def estop_get(request: Request, _role: str = Depends(READ)) -> EstopState:
    return _estop_state(request)
