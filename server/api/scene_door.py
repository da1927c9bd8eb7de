"""The 3D scene behind the API's door: viser listens on this machine only and answers only the
server's own relay; a browser reaches it at ``/scene/`` with a ticket, from the console's origin.

The page asks ``GET /api/console`` (bearer token) for a ticket: an HMAC of the role and an
expiry, signed with a secret made at start-up, so that the token itself never goes into a URL.
``/scene/?ticket=...`` serves viser's client page; its websocket (the same URL, which the viser
client derives from the page's) is accepted only with a valid ticket of a role allowed to watch
and an ``Origin`` that is the console's own, then relayed to viser with a secret header that no
page can set. Viser refuses every request without that header.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import secrets
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import Response

DOOR_HEADER = "X-Debride-Door"
TICKET_S = 8 * 3600  # a ticket opens the scene for this long [s]
VIEWERS = ("operator", "researcher", "anyone")  # who may watch the scene: the setting's values
SCENE_CSP = (  # viser's client page unpacks its code inline and runs WebAssembly
    "default-src 'self'; script-src 'self' 'unsafe-inline' 'wasm-unsafe-eval' blob:; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; connect-src 'self' data: blob:; "
    "worker-src 'self' blob:; font-src 'self' data:; object-src 'none'; base-uri 'none'; frame-ancestors 'self'"
)


class Door:
    """The secret viser answers to, and the tickets of the roles allowed to watch."""

    def __init__(self, viewers: str = "operator") -> None:
        if viewers not in VIEWERS:
            raise ValueError(f"who may watch the scene is one of {', '.join(VIEWERS)}, not {viewers!r}")
        self.secret = secrets.token_urlsafe(32)
        self._key = secrets.token_bytes(32)
        self.viewers = viewers

    def allowed(self, role: str | None) -> bool:
        """Whether ``role`` (None: no token) may watch the scene."""
        if self.viewers == "anyone":
            return True
        return role == "operator" or (self.viewers == "researcher" and role == "researcher")

    def ticket(self, role: str, now: float | None = None) -> str:
        expiry = int((time.time() if now is None else now) + TICKET_S)
        body = f"{role}.{expiry}"
        return f"{body}.{self._sign(body)}"

    def role_of(self, ticket: str | None, now: float | None = None) -> str | None:
        """The role a ticket was given to, if it is ours and not expired."""
        if not ticket or ticket.count(".") != 2:
            return None
        role, expiry, mac = ticket.split(".")
        if not hmac.compare_digest(mac, self._sign(f"{role}.{expiry}")) or not expiry.isdigit():
            return None
        return role if int(expiry) >= (time.time() if now is None else now) else None

    def _sign(self, body: str) -> str:
        return hmac.new(self._key, body.encode(), hashlib.sha256).hexdigest()[:32]


@contextlib.contextmanager
def viser_behind(door: Door) -> Iterator[None]:
    """While a viser server starts: make it refuse every request without the door's secret.

    Viser hands its HTTP hook to ``websockets.asyncio.server.serve``; wrapped here, that hook
    first checks the header (a browser's WebSocket cannot set headers, so no page gets in)."""
    import http

    import websockets.asyncio.server as wss
    from websockets.datastructures import Headers
    from websockets.http11 import Response as WsResponse

    original = wss.serve

    def serve(*args: Any, **kw: Any) -> Any:
        inner = kw.get("process_request")

        def guarded(connection: Any, request: Any) -> Any:
            if request.headers.get(DOOR_HEADER) != door.secret:
                return WsResponse(http.HTTPStatus.FORBIDDEN, "Forbidden", Headers(), b"the scene is behind the API\n")
            return inner(connection, request) if inner is not None else None

        kw["process_request"] = guarded
        return original(*args, **kw)

    wss.serve = serve  # type: ignore[assignment]
    try:
        yield
    finally:
        wss.serve = original  # type: ignore[assignment]


def _client_root() -> Path:
    import viser

    return Path(viser.__file__).resolve().parent / "client" / "build"


def _own_origin(headers: Any, scheme: str) -> str:
    return f"{'https' if scheme in ('https', 'wss') else 'http'}://{headers.get('host', '')}"


router = APIRouter(tags=["console"])


def _scene(request_or_ws: Any) -> Any:
    scene = request_or_ws.app.state.scene
    if scene is None:
        raise HTTPException(404, "this server has no 3D console (started with --no-console)")
    return scene


@router.get("/scene/", include_in_schema=False)
def scene_page(request: Request, ticket: str | None = None) -> Response:
    """Viser's client page, for a browser with a ticket of a role allowed to watch."""
    _scene(request)
    door: Door = request.app.state.door
    if not door.allowed(door.role_of(ticket)):
        raise HTTPException(401, "the 3D scene needs a ticket: open it from the console page")
    body = (_client_root() / "index.html").read_bytes()
    headers = {"content-security-policy": SCENE_CSP, "x-frame-options": "SAMEORIGIN", "cache-control": "no-store"}
    response = Response(body, media_type="text/html; charset=utf-8", headers=headers)
    # Viser's client opens its websocket at the page's path without the query: the ticket goes
    # with it as a cookie only this path sees, that no script can read, sent to this origin only.
    response.set_cookie(TICKET_COOKIE, ticket or "", path="/scene", httponly=True, samesite="strict")
    return response


TICKET_COOKIE = "debride-scene-ticket"


@router.websocket("/scene")
@router.websocket("/scene/")
async def scene_socket(ws: WebSocket, ticket: str | None = None) -> None:
    """The scene's websocket: the ticket (in the URL, or the cookie the scene's page set) and
    the Origin checked, then relayed to viser."""
    import websockets.asyncio.client as wsc

    ticket = ticket or ws.cookies.get(TICKET_COOKIE)
    door: Door = ws.app.state.door
    scene = ws.app.state.scene
    origin = ws.headers.get("origin")
    if scene is None or not door.allowed(door.role_of(ticket)):
        await ws.close(code=1008, reason="the 3D scene needs a ticket")
        return
    if origin is not None and origin != _own_origin(ws.headers, ws.url.scheme):
        await ws.close(code=1008, reason="not from the console's origin")
        return
    if origin is None and door.viewers != "anyone":  # a browser always sends one
        await ws.close(code=1008, reason="no Origin")
        return
    offered = [p.strip() for p in ws.headers.get("sec-websocket-protocol", "").split(",") if p.strip()]
    sub = next((p for p in offered if p.startswith("viser-v")), None)
    try:
        upstream = await wsc.connect(
            f"ws://127.0.0.1:{scene.port}/",
            additional_headers={DOOR_HEADER: door.secret},
            subprotocols=[sub] if sub else None,  # type: ignore[list-item]
            max_size=50 * 1024 * 1024,
            compression=None,
            open_timeout=10,
        )
    except (TimeoutError, OSError) as e:
        await ws.close(code=1011, reason=f"the scene is not answering: {type(e).__name__}")
        return
    await ws.accept(subprotocol=sub)

    async def down() -> None:  # browser -> viser
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    async def up() -> None:  # viser -> browser
        async for data in upstream:
            if isinstance(data, bytes):
                await ws.send_bytes(data)
            else:
                await ws.send_text(data)

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for t in tasks:
            t.cancel()
        await upstream.close()
        with contextlib.suppress(Exception):
            await ws.close()
