"""The door before the app: a body is never read for a request without a known token, nor past
a size limit; every response carries the page's security headers; the Host must be ours.

A pure ASGI middleware, so that it acts before FastAPI parses anything: an anonymous 100 MB
body is refused from its headers, without one byte of it read.
"""

from __future__ import annotations

import json
from collections.abc import Awaitable, Callable, Iterable
from typing import Any

MAX_BODY = 1 << 20  # bytes a request body may have (1 MiB)
MAX_URL = 8 << 10  # bytes a request's path and query may have (8 KiB); the HTTP server reads up to MAX_HEAD
MAX_HEAD = 1 << 20  # bytes of request line and headers the HTTP server reads before it gives up (with a 400)
BODY_METHODS = {b"POST", b"PUT", b"PATCH", b"DELETE"}
CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; "
    "connect-src 'self'; frame-src 'self'; object-src 'none'; base-uri 'none'; "
    "form-action 'self'; frame-ancestors 'none'"
)
HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
    (b"content-security-policy", CSP.encode()),
    (b"cross-origin-opener-policy", b"same-origin"),
]

Scope = dict[str, Any]
Receive = Callable[[], Awaitable[dict[str, Any]]]
Send = Callable[[dict[str, Any]], Awaitable[None]]


class _TooLarge(Exception):
    pass


READ_METHODS = ("GET", "HEAD", "OPTIONS")


class Guard:
    """``role_of(token)``: the role of a bearer token, or None. ``hosts``: the Host names this
    server answers to (None: any)."""

    def __init__(
        self,
        app: Any,
        role_of: Callable[[str], str | None],
        hosts: Iterable[str] | None = None,
        max_body: int = MAX_BODY,
        on_write: Callable[[str], None] | None = None,
    ) -> None:
        self.app, self.role_of, self.max_body = app, role_of, max_body
        self.on_write = on_write  # told as a request that may write (not GET, HEAD or OPTIONS) answers
        self.hosts = None if hosts is None else {h.lower() for h in hosts}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.lower(): v for k, v in scope.get("headers", [])}
        if self.hosts is not None and _host(headers.get(b"host", b"")) not in self.hosts:
            await _refuse(scope, send, 400, "this server does not answer to that Host")
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        url = len(scope.get("raw_path") or scope["path"].encode()) + len(scope.get("query_string", b""))
        if url > MAX_URL:
            await _refuse(scope, send, 414, f"a URL is at most {MAX_URL} bytes, not {url}")
            return
        length = headers.get(b"content-length")
        has_body = scope["method"].encode() in BODY_METHODS or (length not in (None, b"0"))
        if has_body and scope["path"].startswith("/api/"):
            if not self._known(headers.get(b"authorization", b"")):
                await _refuse(scope, send, 401, "a bearer token is needed", [(b"www-authenticate", b"Bearer")])
                return
        if length is not None:
            try:
                n = int(length)
            except ValueError:
                await _refuse(scope, send, 400, "Content-Length is not a number")
                return
            if n > self.max_body:
                await _refuse(scope, send, 413, f"a request body is at most {self.max_body} bytes, not {n}")
                return
        seen = 0
        started = refused = False

        async def counted() -> dict[str, Any]:
            nonlocal seen, refused
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_body:  # no length was given: refused once past the limit, as it comes
                    if not started and not refused:
                        refused = True
                        await _refuse(scope, send, 413, f"a request body is at most {self.max_body} bytes")
                    raise _TooLarge
            return message

        async def with_headers(message: dict[str, Any]) -> None:
            nonlocal started
            if refused:  # the app's own answer to a body it could not read: already answered
                return
            if message["type"] == "http.response.start":
                started = True
                if self.on_write is not None and scope["method"] not in READ_METHODS:
                    self.on_write(scope["path"])  # before the answer leaves: the writer's next read sees its change
                present = {k.lower() for k, _ in message.get("headers", [])}
                message["headers"] = list(message.get("headers", [])) + [h for h in HEADERS if h[0] not in present]
            await send(message)

        try:
            await self.app(scope, counted, with_headers)
        except _TooLarge:
            if not started and not refused:
                await _refuse(scope, send, 413, f"a request body is at most {self.max_body} bytes")

    def _known(self, authorization: bytes) -> bool:
        scheme, _, token = authorization.decode("latin-1").partition(" ")
        return scheme.lower() == "bearer" and bool(token) and self.role_of(token.strip()) is not None


def _host(value: bytes) -> str:
    host = value.decode("latin-1").strip().lower()
    if host.startswith("["):  # [::1]:8000
        return host[: host.find("]") + 1]
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


async def _refuse(
    scope: Scope, send: Send, status: int, detail: str, extra: list[tuple[bytes, bytes]] | None = None
) -> None:
    if scope["type"] == "websocket":
        await send({"type": "websocket.close", "code": 1008, "reason": detail[:120]})
        return
    body = json.dumps({"detail": detail}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]
    headers += HEADERS + (extra or []) + [(b"connection", b"close")]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
