"""The FastAPI application: trials as a service over the trial database and the robot's worker.

Every endpoint needs a bearer token (``server.api.auth``); bad input is a 4xx with a message
(422 for invalid bodies and parameters, 404 for unknown ids, 409 for a state that forbids the
action), never a 500. The endpoints live in one router per area (``server.api.routes``).
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from server.api import auth, scene_door
from server.api.auth import Tokens, load_or_create_tokens
from server.api.guard import MAX_BODY, Guard
from server.api.read_cache import ReadCache
from server.api.routes import arms, console, exports, labels, supervision, trials
from server.api.routes.common import annotated
from server.api.scene_door import Door
from server.api.schemas import Message
from server.channel import WATCHDOG_S
from server.db import open_db
from server.live_view import LiveView
from server.worker import DEADMAN_S, TrialWorker

ROUTERS = (trials.router, labels.router, supervision.router, arms.router, exports.router, console.router, auth.router)


@dataclass(frozen=True)
class Settings:
    """Where the server keeps its database, tokens and calibration."""

    db: Path = Path("out") / "debride.sqlite"
    tokens: Path = Path("out") / "tokens.json"
    calibration: Path | None = None
    viser_port: int | None = None  # viser's own port on 127.0.0.1 (0: any free one); None: no 3D console
    scene_viewers: str = "operator"  # who may watch the 3D scene: operator, researcher or anyone
    hosts: tuple[str, ...] | None = ("127.0.0.1", "localhost", "[::1]")  # Host names answered; None: any
    max_body: int = MAX_BODY  # bytes a request body may have
    watchdog_s: float = WATCHDOG_S  # a robot process holds its arms without a heartbeat for this long
    deadman_s: float = DEADMAN_S  # a manual arm holds when the person driving it is quiet this long


def create_app(settings: Settings | None = None, tokens: Tokens | None = None) -> FastAPI:
    """The app: the database (migrated), the tokens, the robot's worker and, with a viser port,
    the 3D console, all made at start-up and closed at shut-down."""
    cfg = settings or Settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        engine, factory = open_db(cfg.db)  # migrations applied at start-up
        app.state.factory = factory
        app.state.reads = ReadCache(factory, annotated)  # what many pages poll, read once per 0.1 s
        app.state.worker = TrialWorker(
            factory, cfg.db, cfg.calibration, watchdog_s=cfg.watchdog_s, deadman_s=cfg.deadman_s
        )
        app.state.worker.start()  # takes the robot first: a second server stops here, having printed nothing
        app.state.tokens = tokens or load_or_create_tokens(cfg.tokens)
        app.state.scene = None
        app.state.door = Door(cfg.scene_viewers)
        app.state.live = LiveView()  # the page's map: always, with or without the 3D scene
        views = [app.state.live.update]
        if cfg.viser_port is not None:
            from server.scene import ConsoleScene

            app.state.scene = ConsoleScene(
                "127.0.0.1", cfg.viser_port, app.state.tokens, app.state.worker, app.state.door
            )
            views.append(app.state.scene.update)
        app.state.worker.on_live = lambda tid, snap: [view(tid, snap) for view in views]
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
    app.add_exception_handler(RequestValidationError, _invalid)  # type: ignore[arg-type]
    app.add_middleware(
        Guard,  # type: ignore[arg-type]
        role_of=lambda token: app.state.tokens.role_of(token),
        hosts=cfg.hosts,
        max_body=cfg.max_body,
        on_write=lambda path: _wrote(app, path),
    )
    for router in ROUTERS:
        app.include_router(router)
    app.include_router(scene_door.router)
    app.openapi = lambda: _openapi(app)  # type: ignore[method-assign]
    web = Path(__file__).resolve().parents[2] / "web"
    if web.is_dir():  # the page: static files, no build step
        app.mount("/", StaticFiles(directory=web, html=True), name="web")
    return app


def _wrote(app: FastAPI, path: str) -> None:
    """A request that may have written answers: the read cache forgets what it kept, but for a
    manual arm's heartbeat (``/alive``, every 150 ms while a person drives), which writes nothing."""
    reads = getattr(app.state, "reads", None)
    if reads is not None and not path.endswith("/alive"):
        reads.clear()


async def _invalid(_request: Request, exc: RequestValidationError) -> JSONResponse:
    """Invalid bodies and parameters: 422 with where and what, in plain JSON."""
    errors = [{"loc": list(e.get("loc", ())), "msg": e.get("msg", ""), "type": e.get("type", "")} for e in exc.errors()]
    return JSONResponse(status_code=422, content={"detail": errors})


def _openapi(app: FastAPI) -> dict[str, object]:
    """The OpenAPI document with every status an operation can answer: 400, 413 and 414 from the
    door (a malformed request, a body or a URL over the limit), 404 and 409 where an id or a state can
    refuse, and 422 as either the validator's list or our one-line message."""
    if app.openapi_schema is not None:
        return app.openapi_schema
    from fastapi.openapi.utils import get_openapi

    doc = get_openapi(title=app.title, version=app.version, summary=app.summary, routes=app.routes)
    message = {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/Message"}}}}
    either = {"anyOf": [{"$ref": "#/components/schemas/Message"}, {"$ref": "#/components/schemas/HTTPValidationError"}]}
    for path, ops in doc.get("paths", {}).items():
        for method, op in ops.items():
            responses = op.setdefault("responses", {})
            extra = {
                "400": "a malformed request",
                "413": "a body over the size limit",
                "414": "a URL over the length limit",
            }
            if "{" in path or method == "post":
                extra |= {"404": "no such trial, arm or export", "409": "the robot's state forbids it now"}
            for code, why in extra.items():
                responses.setdefault(code, {"description": why, **message})
            responses["400"]["content"]["text/plain"] = {}  # the HTTP server's own answer to a malformed request
            if "422" in responses or "{" in path or method == "post" or op.get("parameters"):
                responses["422"] = {
                    "description": "invalid input",
                    "content": {"application/json": {"schema": either}},
                }
    doc.setdefault("components", {}).setdefault("schemas", {}).setdefault(
        "HTTPValidationError", {"type": "object", "properties": {"detail": {"type": "array"}}}
    )
    app.openapi_schema = doc
    return doc
