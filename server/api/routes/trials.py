"""Trials: start one, list them, follow one (its events, as a page or a stream), cancel it."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any, Literal

from fastapi import APIRouter, Depends, HTTPException, Query, Request
from fastapi.responses import FileResponse, StreamingResponse
from sqlalchemy import select
from starlette.concurrency import run_in_threadpool

from autonomy.harness.trial import TrialSpec
from server.api.auth import OPERATE, READ
from server.api.routes.common import After, TrialId, annotated, events_after, trial_or_404, trial_out, worker_of
from server.api.schemas import (
    EventList,
    EventOut,
    Message,
    SceneReplayBody,
    SceneReplayOut,
    TrialCreated,
    TrialList,
    TrialOut,
    TrialRequest,
)
from server.db import db_folder
from server.models import Trial
from server.replay import Recording, Recordings
from server.store import create_trial

router = APIRouter(tags=["trials"])


@router.post("/api/trials", status_code=201, response_model=TrialCreated)
def start_trial(body: TrialRequest, request: Request, _role: str = Depends(OPERATE)) -> TrialCreated:
    """Queue a trial; it runs when the robot is free (one trial at a time)."""
    worker = worker_of(request)
    if worker.estop.is_set():
        raise HTTPException(409, "the e-stop is engaged: reset it before starting a trial")
    spec = TrialSpec(body.arms, body.fragments, body.seed, body.profile, tuple(body.overrides))
    with request.app.state.factory() as s:
        trial = create_trial(s, spec, spec.config(), body.supervision, body.pace, list(body.manual_arms))
        tid = trial.id
    worker.submit(tid)
    return TrialCreated(id=tid)


@router.get("/api/trials", response_model=TrialList)
def list_trials(
    request: Request,
    status: Literal["queued", "running", "done", "failed", "cancelled"] | None = None,
    limit: int = Query(100, ge=1, le=1000),
    _role: str = Depends(READ),
) -> TrialList:
    q = select(Trial).order_by(Trial.id.desc()).limit(limit)
    if status is not None:
        q = q.where(Trial.status == status)
    with request.app.state.factory() as s:
        return TrialList(trials=annotated(s, list(s.scalars(q))))


@router.get("/api/trials/{trial_id}", response_model=TrialOut, responses={404: {"model": Message}})
async def get_trial(trial_id: TrialId, request: Request, _role: str = Depends(READ)) -> TrialOut:
    """The trial now (at most 0.1 s old: many pages poll it; ``server.api.read_cache``)."""
    reads = request.app.state.reads
    fresh, out = reads.peek_trial(trial_id)
    if not fresh:
        out = await run_in_threadpool(reads.trial, trial_id)
    if out is None:
        raise HTTPException(404, f"no trial {trial_id}")
    return out  # type: ignore[no-any-return]


@router.get(
    "/api/trials/{trial_id}/recording.mcap",
    response_class=FileResponse,
    responses={
        200: {"content": {"application/octet-stream": {}}, "description": "the trial's MCAP"},
        404: {"model": Message},
    },
)
def trial_recording(trial_id: TrialId, request: Request, _role: str = Depends(READ)) -> FileResponse:
    """The trial's recording (MCAP, Foxglove's schemas; readable while the trial still runs, up
    to its last flush)."""
    path = _recording_path(request, trial_id)
    return FileResponse(path, media_type="application/octet-stream", filename=f"trial-{trial_id}.mcap")


def _recording_path(request: Request, trial_id: int) -> Path:
    t = trial_or_404(request, trial_id)
    folder = db_folder(request.app.state.factory)
    path = folder / t.recording if folder is not None and t.recording else None
    if path is None or not path.exists():
        raise HTTPException(404, f"trial {trial_id} has no recording")
    return path


@router.get("/api/trials/{trial_id}/replay", responses={404: {"model": Message}})
def trial_replay(
    trial_id: TrialId,
    request: Request,
    t: float = Query(0.0, ge=0.0, le=1e6, description="trial time [s]"),
    _role: str = Depends(READ),
) -> dict[str, Any]:
    """The trial as the robot believed it at trial time ``t`` [s], from its recording, in the
    shape of ``GET /api/trials/{id}/live`` (and ``duration_s``, its last recorded time)."""
    return {"trial_id": trial_id, **_recording(request, trial_id).at(t)}


def _recording(request: Request, trial_id: int) -> Recording:
    path = _recording_path(request, trial_id)
    recordings = getattr(request.app.state, "recordings", None)
    if recordings is None:
        recordings = request.app.state.recordings = Recordings()
    return recordings.get(path)  # type: ignore[no-any-return]


@router.post(
    "/api/trials/{trial_id}/replay/scene",
    response_model=SceneReplayOut,
    responses={403: {"model": Message}, 404: {"model": Message}, 409: {"model": Message}},
)
def trial_replay_scene(
    trial_id: TrialId, body: SceneReplayBody, request: Request, role: str = Depends(READ)
) -> SceneReplayOut:
    """Draw the trial at trial time ``t`` [s] in the 3D scene, from its recording: the arms as
    believed and (faint) as they were, the plans, the detections, the true fragments and the
    last look's images. Every viewer of the 3D scene sees it. 409 while a trial runs: the
    running trial keeps the 3D scene (the page's map replays all the same); 404 on a server
    without the 3D scene, or for a trial without a recording."""
    scene, door = request.app.state.scene, request.app.state.door
    if scene is None:
        raise HTTPException(404, "this server runs without the 3D scene (serve --no-console): the page's map replays")
    if not door.allowed(role):
        raise HTTPException(403, f"the {role} role may not watch the 3D scene on this server")
    rec = _recording(request, trial_id)
    static, snap = rec.static_scene(), rec.snapshot_at(body.t)
    if static is None or snap is None:
        raise HTTPException(404, f"trial {trial_id}'s recording holds no scene yet")
    if not scene.replay(trial_id, static, snap, rec.duration_s):
        running = worker_of(request).running
        raise HTTPException(409, f"trial {running} is running: the 3D scene follows it (the page's map replays)")
    return SceneReplayOut(trial_id=trial_id, t=snap.t, duration_s=rec.duration_s)


@router.post(
    "/api/trials/{trial_id}/cancel",
    response_model=TrialOut,
    responses={404: {"model": Message}, 409: {"model": Message}},
)
def cancel_trial(trial_id: TrialId, request: Request, _role: str = Depends(OPERATE)) -> TrialOut:
    t = trial_or_404(request, trial_id)
    if not worker_of(request).cancel(trial_id):
        raise HTTPException(409, f"trial {trial_id} is {t.status}: only a queued or running trial can be cancelled")
    return trial_out(trial_or_404(request, trial_id))


@router.get("/api/trials/{trial_id}/events", response_model=EventList, responses={404: {"model": Message}})
async def trial_events(
    trial_id: TrialId,
    request: Request,
    after: After = 0,
    limit: int = Query(1000, ge=1, le=10000),
    _role: str = Depends(READ),
) -> EventList:
    """Events after ``after``, in order (pollers that keep up are answered from the newest
    events kept in memory, read at most 0.1 s ago)."""
    reads = request.app.state.reads
    known, out = reads.peek_trial(trial_id)
    events = reads.peek_events(trial_id, after, limit) if known and out is not None else None
    if events is None:

        def read() -> list[EventOut]:
            if reads.trial(trial_id) is None:
                raise HTTPException(404, f"no trial {trial_id}")
            return reads.events(trial_id, after, limit, lambda a, n: events_after(request, trial_id, a, n))  # type: ignore[no-any-return]

        events = await run_in_threadpool(read)
    return EventList(trial_id=trial_id, events=events, last_seq=events[-1].seq if events else after)


@router.get(
    "/api/trials/{trial_id}/stream",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "Server-Sent Events"},
        404: {"model": Message},
    },
)
async def trial_stream(
    trial_id: TrialId, request: Request, after: After = 0, _role: str = Depends(READ)
) -> StreamingResponse:
    """Server-Sent Events: each stored event as it is committed, until the trial ends."""
    trial_or_404(request, trial_id)

    async def gen() -> AsyncIterator[str]:
        last = after
        while True:
            events = events_after(request, trial_id, last, 1000)
            for e in events:
                last = e.seq
                yield f"id: {e.seq}\nevent: {e.kind}\ndata: {e.model_dump_json()}\n\n"
            t = trial_or_404(request, trial_id)
            if not events and t.status in ("done", "failed", "cancelled"):
                yield f"event: end\ndata: {json.dumps({'status': t.status})}\n\n"
                return
            if await request.is_disconnected():
                return
            await asyncio.sleep(0.1)

    return StreamingResponse(gen(), media_type="text/event-stream")
