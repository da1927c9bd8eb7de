"""The FastAPI application: trials as a service over the trial database and the robot's worker.

Every endpoint needs a bearer token (``server.api.auth``); bad input is a 4xx with a message
(422 for invalid bodies and parameters, 404 for unknown ids, 409 for a state that forbids the
action), never a 500.
"""

from __future__ import annotations

import asyncio
import csv
import io
import json
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse, StreamingResponse
from fastapi.staticfiles import StaticFiles
from sqlalchemy import select

from autonomy.harness.report import table1
from autonomy.harness.trial import TrialSpec
from autonomy.ports import DetectionDecision, PlanDecision
from server import teleop
from server.api.auth import OPERATE, READ, Tokens, load_or_create_tokens
from server.api.schemas import (
    ArmModeBody,
    ArmTargetBody,
    ConsoleInfo,
    Decision,
    DecisionOut,
    EstopState,
    EventList,
    EventOut,
    FailureList,
    FailureOut,
    JawsBody,
    LabelIn,
    Message,
    NoteIn,
    NoteList,
    NoteOut,
    PendingList,
    PendingOut,
    TrialCreated,
    TrialList,
    TrialOut,
    TrialRequest,
    WhoAmI,
)
from server.db import open_db
from server.export import TABLES, TrialFilter, export
from server.models import EventRow, FailureRow, NoteRow, Trial
from server.store import create_trial
from server.teleop import Refused
from server.worker import TrialWorker


@dataclass(frozen=True)
class Settings:
    """Where the server keeps its database, tokens and calibration."""

    db: Path = Path("out") / "debride.sqlite"
    tokens: Path = Path("out") / "tokens.json"
    calibration: Path | None = None
    viser_host: str = "127.0.0.1"
    viser_port: int | None = None  # the 3D console's port; None: no console


def create_app(settings: Settings | None = None, tokens: Tokens | None = None) -> FastAPI:
    cfg = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine, factory = open_db(cfg.db)  # migrations applied at start-up
        app.state.factory = factory
        app.state.tokens = tokens or load_or_create_tokens(cfg.tokens)
        app.state.worker = TrialWorker(factory, cfg.db, cfg.calibration)
        app.state.scene = None
        if cfg.viser_port is not None:
            from server.scene import ConsoleScene

            app.state.scene = ConsoleScene(cfg.viser_host, cfg.viser_port, app.state.tokens, app.state.worker)
            app.state.worker.on_live = app.state.scene.update
        app.state.worker.start()
        try:
            yield
        finally:
            app.state.worker.shutdown()
            if app.state.scene is not None:
                app.state.scene.close()
            engine.dispose()

    app = FastAPI(
        title="debride",
        summary="Supervised autonomous debridement: trials, supervision, e-stop and exports",
        version="0.1.0",
        lifespan=lifespan,
        responses={401: {"model": Message}, 403: {"model": Message}},
    )

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in exc.errors()
        ]
        return JSONResponse(status_code=422, content={"detail": errors})

    def _trial(request: Request, trial_id: int) -> Trial:
        with request.app.state.factory() as s:
            t = s.get(Trial, trial_id)
        if t is None:
            raise HTTPException(404, f"no trial {trial_id}")
        return t

    def _out(t: Trial) -> TrialOut:
        return TrialOut.model_validate(t, from_attributes=True)

    # ---- trials ------------------------------------------------------------------------------------
    @app.post("/api/trials", status_code=201, response_model=TrialCreated, tags=["trials"])
    def start_trial(body: TrialRequest, request: Request, _role: str = Depends(OPERATE)) -> TrialCreated:
        """Queue a trial; it runs when the robot is free (one trial at a time)."""
        worker: TrialWorker = request.app.state.worker
        if worker.estop.is_set():
            raise HTTPException(409, "the e-stop is engaged: reset it before starting a trial")
        spec = TrialSpec(body.arms, body.fragments, body.seed, body.profile, tuple(body.overrides))
        with request.app.state.factory() as s:
            trial = create_trial(s, spec, spec.config(), body.supervision, body.pace, list(body.manual_arms))
            tid = trial.id
        worker.submit(tid)
        return TrialCreated(id=tid)

    @app.get("/api/trials", response_model=TrialList, tags=["trials"])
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
            return TrialList(trials=[_out(t) for t in s.scalars(q)])

    @app.get("/api/trials/{trial_id}", response_model=TrialOut, responses={404: {"model": Message}}, tags=["trials"])
    def get_trial(trial_id: int, request: Request, _role: str = Depends(READ)) -> TrialOut:
        return _out(_trial(request, trial_id))

    @app.post(
        "/api/trials/{trial_id}/cancel",
        response_model=TrialOut,
        responses={404: {"model": Message}, 409: {"model": Message}},
        tags=["trials"],
    )
    def cancel_trial(trial_id: int, request: Request, _role: str = Depends(OPERATE)) -> TrialOut:
        t = _trial(request, trial_id)
        if not request.app.state.worker.cancel(trial_id):
            raise HTTPException(409, f"trial {trial_id} is {t.status}: only a queued or running trial can be cancelled")
        return _out(_trial(request, trial_id))

    @app.get(
        "/api/trials/{trial_id}/events", response_model=EventList, responses={404: {"model": Message}}, tags=["trials"]
    )
    def trial_events(
        trial_id: int,
        request: Request,
        after: int = Query(0, ge=0, description="only events after this sequence number"),
        limit: int = Query(1000, ge=1, le=10000),
        _role: str = Depends(READ),
    ) -> EventList:
        _trial(request, trial_id)
        events = _events_after(request, trial_id, after, limit)
        return EventList(trial_id=trial_id, events=events, last_seq=events[-1].seq if events else after)

    @app.get("/api/trials/{trial_id}/stream", responses={404: {"model": Message}}, tags=["trials"])
    async def trial_stream(
        trial_id: int, request: Request, after: int = Query(0, ge=0), _role: str = Depends(READ)
    ) -> StreamingResponse:
        """Server-Sent Events: each stored event as it is committed, until the trial ends."""
        _trial(request, trial_id)

        async def gen() -> AsyncIterator[str]:
            last = after
            while True:
                events = _events_after(request, trial_id, last, 1000)
                for e in events:
                    last = e.seq
                    yield f"id: {e.seq}\nevent: {e.kind}\ndata: {e.model_dump_json()}\n\n"
                t = _trial(request, trial_id)
                if not events and t.status in ("done", "failed", "cancelled"):
                    yield f"event: end\ndata: {json.dumps({'status': t.status})}\n\n"
                    return
                if await request.is_disconnected():
                    return
                await asyncio.sleep(0.1)

        return StreamingResponse(gen(), media_type="text/event-stream")

    # ---- labels and notes (people's word, for trials with no sim truth) ----------------------------
    @app.get("/api/trials/{trial_id}/failures", response_model=FailureList, tags=["labels"])
    def failures(trial_id: int, request: Request, _role: str = Depends(READ)) -> FailureList:
        """Every failure mode of the trial: labelled by the sim's truth or by a person."""
        _trial(request, trial_id)
        q = select(FailureRow).where(FailureRow.trial_id == trial_id).order_by(FailureRow.id)
        with request.app.state.factory() as s:
            rows = [FailureOut.model_validate(f, from_attributes=True) for f in s.scalars(q)]
        return FailureList(trial_id=trial_id, failures=rows)

    @app.post("/api/trials/{trial_id}/labels", status_code=201, response_model=FailureOut, tags=["labels"])
    def add_label(trial_id: int, body: LabelIn, request: Request, role: str = Depends(OPERATE)) -> FailureOut:
        _trial(request, trial_id)
        row = FailureRow(trial_id=trial_id, source="person", by=role, **body.model_dump())
        with request.app.state.factory() as s:
            s.add(row)
            s.commit()
            return FailureOut.model_validate(row, from_attributes=True)

    @app.get("/api/trials/{trial_id}/notes", response_model=NoteList, tags=["labels"])
    def notes(trial_id: int, request: Request, _role: str = Depends(READ)) -> NoteList:
        _trial(request, trial_id)
        q = select(NoteRow).where(NoteRow.trial_id == trial_id).order_by(NoteRow.id)
        with request.app.state.factory() as s:
            return NoteList(
                trial_id=trial_id, notes=[NoteOut.model_validate(n, from_attributes=True) for n in s.scalars(q)]
            )

    @app.post("/api/trials/{trial_id}/notes", status_code=201, response_model=NoteOut, tags=["labels"])
    def add_note(trial_id: int, body: NoteIn, request: Request, role: str = Depends(OPERATE)) -> NoteOut:
        _trial(request, trial_id)
        row = NoteRow(trial_id=trial_id, by=role, text=body.text)
        with request.app.state.factory() as s:
            s.add(row)
            s.commit()
            return NoteOut.model_validate(row, from_attributes=True)

    # ---- supervision -------------------------------------------------------------------------------
    def _supervisor(request: Request, trial_id: int) -> Any:
        t = _trial(request, trial_id)
        worker: TrialWorker = request.app.state.worker
        if t.status != "running" or worker.running != trial_id or worker.supervisor is None:
            raise HTTPException(409, f"trial {trial_id} is {t.status}, not running: nothing waits for a decision")
        return worker.supervisor

    @app.get("/api/trials/{trial_id}/pending", response_model=PendingList, tags=["supervision"])
    def pending(trial_id: int, request: Request, _role: str = Depends(READ)) -> PendingList:
        t = _trial(request, trial_id)
        worker: TrialWorker = request.app.state.worker
        if t.status != "running" or worker.running != trial_id or worker.supervisor is None:
            return PendingList(trial_id=t.id, pending=[])
        items = [PendingOut.model_validate(vars(p)) for p in worker.supervisor.pending()]
        return PendingList(trial_id=trial_id, pending=items)

    @app.post("/api/trials/{trial_id}/decisions", response_model=DecisionOut, tags=["supervision"])
    def decide(trial_id: int, body: Decision, request: Request, role: str = Depends(OPERATE)) -> DecisionOut:
        sup = _supervisor(request, trial_id)
        try:
            kind = sup.kind_of(body.pending_id)
        except KeyError:
            raise HTTPException(404, f"nothing pending with id {body.pending_id} in trial {trial_id}") from None
        by = f"{role} (api)"
        decision: Any
        if kind == "plan":
            if body.action == "edit" or body.drop or body.add:
                raise HTTPException(422, "a plan is approved or rejected, not edited")
            decision = PlanDecision(body.action, by, body.note)
        else:
            if body.action != "edit" and (body.drop or body.add):
                raise HTTPException(422, "drop and add go with action 'edit'")
            n = len(next(p for p in sup.pending() if p.id == body.pending_id).content["positions"])
            bad = [i for i in body.drop if not 0 <= i < n]
            if bad:
                raise HTTPException(422, f"drop: no detections {bad} among {n}")
            decision = DetectionDecision(body.action, by, tuple(body.drop), tuple(body.add), body.note)
        try:
            sup.decide(body.pending_id, decision)
        except KeyError:
            raise HTTPException(409, f"pending item {body.pending_id} was answered or withdrawn meanwhile") from None
        return DecisionOut(pending_id=body.pending_id, kind=kind, action=body.action)

    def _teleop(fn: Any, *args: Any, **kw: Any) -> Message:
        try:
            return Message(detail=fn(*args, **kw))
        except Refused as e:
            raise HTTPException(e.status, e.detail) from None

    @app.post("/api/arms/{arm}/mode", response_model=Message, tags=["supervision"])
    def arm_mode(arm: str, body: ArmModeBody, request: Request, role: str = Depends(OPERATE)) -> Message:
        """Hand an arm to a person (``manual``) or back to autonomy (``auto``)."""
        return _teleop(teleop.set_mode, request.app.state.worker, arm, body.mode, role)

    @app.post("/api/arms/{arm}/target", response_model=Message, tags=["supervision"])
    def arm_target(arm: str, body: ArmTargetBody, request: Request, role: str = Depends(OPERATE)) -> Message:
        """Send a manual arm's jaws somewhere (checked against workspace, reach, joint limits and speed)."""
        worker = request.app.state.worker
        return _teleop(teleop.drive, worker, arm, body.position, role, body.jaw_angle, body.closed, body.speed_mps)

    @app.post("/api/arms/{arm}/jaws", response_model=Message, tags=["supervision"])
    def arm_jaws(arm: str, body: JawsBody, request: Request, role: str = Depends(OPERATE)) -> Message:
        """Close or open a manual arm's jaws."""
        return _teleop(teleop.set_jaws, request.app.state.worker, arm, body.closed, role)

    @app.get("/api/whoami", response_model=WhoAmI, tags=["meta"])
    def whoami(role: str = Depends(READ)) -> WhoAmI:
        """The role of the token sent (the page shows it, and offers only what the role may do)."""
        return WhoAmI(role=role)  # type: ignore[arg-type]

    # ---- e-stop ------------------------------------------------------------------------------------
    def _estop_state(request: Request) -> EstopState:
        w: TrialWorker = request.app.state.worker
        return EstopState(engaged=w.estop.is_set(), by=w.estop_by, running_trial=w.running)

    @app.post("/api/estop", response_model=EstopState, tags=["e-stop"])
    def estop(request: Request, role: str = Depends(OPERATE)) -> EstopState:
        """Stop the running trial now and start no other until the e-stop is reset (latched)."""
        request.app.state.worker.engage_estop(role)
        return _estop_state(request)

    @app.post("/api/estop/reset", response_model=EstopState, tags=["e-stop"])
    def estop_reset(request: Request, _role: str = Depends(OPERATE)) -> EstopState:
        request.app.state.worker.reset_estop()
        return _estop_state(request)

    @app.get("/api/estop", response_model=EstopState, tags=["e-stop"])
    def estop_get(request: Request, _role: str = Depends(READ)) -> EstopState:
        return _estop_state(request)

    # ---- exports and reports -------------------------------------------------------------------------
    def _filter(
        trials: str | None = Query(None, description="comma-separated trial ids"),
        profile: str | None = None,
        arms: int | None = Query(None, ge=1, le=2, description="1 or 2"),
        since: datetime | None = Query(None, description="created at or after (UTC, ISO 8601)"),
        until: datetime | None = Query(None, description="created before (UTC, ISO 8601)"),
    ) -> TrialFilter:
        try:
            ids = tuple(int(x) for x in trials.split(",")) if trials else ()
            return TrialFilter(ids, profile, arms, _naive(since), _naive(until))
        except ValueError as e:
            raise HTTPException(422, f"trials: expected comma-separated ids ({e})") from None

    @app.get("/api/export/{table}.csv", response_class=PlainTextResponse, tags=["export"])
    def export_csv(
        table: str, request: Request, which: TrialFilter = Depends(_filter), _role: str = Depends(READ)
    ) -> PlainTextResponse:
        if table not in TABLES:
            raise HTTPException(404, f"no export {table!r}: choose one of {', '.join(TABLES)}")
        with request.app.state.factory() as s:
            text = export(s, table, which)
        return PlainTextResponse(text, media_type="text/csv")

    @app.get("/api/reports/table1", tags=["export"])
    def report_table1(
        request: Request,
        format: Literal["json", "csv"] = "json",
        which: TrialFilter = Depends(_filter),
        _role: str = Depends(READ),
    ) -> Any:
        """Table I (the paper's rows) for the done trials that match."""
        with request.app.state.factory() as s:
            done = [t.metrics for t in s.scalars(which.trials()) if t.status == "done" and t.metrics]
        groups = table1(done)
        if format == "json":
            return groups
        rows = [{"group": k, **{c: _flat(v) for c, v in g.items()}} for k, g in groups.items()]
        cols = ["group", *sorted({c for r in rows for c in r if c != "group"})]
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
        return PlainTextResponse(buf.getvalue(), media_type="text/csv")

    @app.get("/api/health", response_model=Message, tags=["meta"])
    def health() -> Message:
        """Liveness, without a token (for container health checks)."""
        return Message(detail="ok")

    @app.get("/api/console", response_model=ConsoleInfo, tags=["meta"])
    def console(request: Request, _role: str = Depends(READ)) -> ConsoleInfo:
        """Where the 3D console is (its port on this host), and how fast it is drawing."""
        scene = request.app.state.scene
        workspace = [list(r) for r in teleop.WORKSPACE_M]
        port, frames, rate = (None, 0, 0.0) if scene is None else (scene.port, scene.applied, scene.rate_hz())
        return ConsoleInfo(
            port=port, frames=frames, rate_hz=rate, workspace=workspace, activity=request.app.state.worker.activity
        )

    web = Path(__file__).resolve().parents[2] / "web"
    if web.is_dir():  # the page: static files, no build step
        app.mount("/", StaticFiles(directory=web, html=True), name="web")

    return app


def _events_after(request: Request, trial_id: int, after: int, limit: int) -> list[EventOut]:
    q = select(EventRow).where(EventRow.trial_id == trial_id, EventRow.seq > after).order_by(EventRow.seq).limit(limit)
    with request.app.state.factory() as s:
        return [EventOut.model_validate(e, from_attributes=True) for e in s.scalars(q)]


def _naive(d: datetime | None) -> datetime | None:
    if d is None or d.tzinfo is None:
        return d
    from datetime import UTC

    return d.astimezone(UTC).replace(tzinfo=None)


def _flat(v: Any) -> Any:
    return json.dumps(v) if isinstance(v, (dict, list)) else v
