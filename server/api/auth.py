"""Bearer tokens and the two roles: ``operator`` (start trials, decide, move arms, e-stop; may
read too) and ``researcher`` (read and export).

Tokens come from ``DEBRIDE_OPERATOR_TOKEN`` and ``DEBRIDE_RESEARCHER_TOKEN`` or, when unset,
are generated at first start and kept in a file only its owner may read (printed once, then).
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path

from fastapi import APIRouter, Depends, HTTPException, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.api.schemas import WhoAmI

ROLES = ("operator", "researcher")
ENV = {"operator": "DEBRIDE_OPERATOR_TOKEN", "researcher": "DEBRIDE_RESEARCHER_TOKEN"}


@dataclass(frozen=True)
class Tokens:
    operator: str
    researcher: str

    def role_of(self, token: str) -> str | None:
        for role in ROLES:
            if secrets.compare_digest(token.encode(), getattr(self, role).encode()):
                return role
        return None


def load_or_create_tokens(path: Path | str, say: Callable[[str], None] = print) -> Tokens:
    """The tokens from the environment, else from ``path``, else new ones saved there (mode 0600)."""
    p = Path(path)
    stored: dict[str, str] = {}
    if p.exists():
        mode = stat.S_IMODE(p.stat().st_mode)
        if mode & 0o077:
            raise PermissionError(f"{p} is readable by others (mode {mode:o}): chmod 600 it")
        stored = json.loads(p.read_text())
    made = {}
    for role in ROLES:
        if os.environ.get(ENV[role]):
            stored[role] = os.environ[ENV[role]]
        elif role not in stored:
            stored[role] = made[role] = secrets.token_urlsafe(24)
    if made:  # written whole or not at all (a temporary file, fsynced, renamed), owner-only
        from autonomy.perception.calibration import write_atomic

        old = os.umask(0o077)
        try:
            write_atomic(p, json.dumps({r: stored[r] for r in ROLES if not os.environ.get(ENV[r])}).encode())
        finally:
            os.umask(old)
        os.chmod(p, 0o600)
        for role, token in made.items():
            say(f"{role} token (shown once; kept in {p}): {token}")
    if stored["operator"] == stored["researcher"]:
        raise ValueError("the operator and researcher tokens must differ")
    return Tokens(stored["operator"], stored["researcher"])


_bearer = HTTPBearer(auto_error=False)


def require(*roles: str) -> Callable[..., Awaitable[str]]:
    """A dependency that lets through only requests whose bearer token has one of ``roles``."""

    # async: a token's check is a comparison, and a sync dependency would cost every request a
    # hop through the thread pool
    async def check(request: Request, cred: HTTPAuthorizationCredentials | None = Depends(_bearer)) -> str:
        if cred is None or cred.scheme.lower() != "bearer":
            raise HTTPException(401, "a bearer token is needed", headers={"WWW-Authenticate": "Bearer"})
        role = request.app.state.tokens.role_of(cred.credentials)
        if role is None:
            raise HTTPException(401, "unknown token", headers={"WWW-Authenticate": "Bearer"})
        if role not in roles:
            raise HTTPException(403, f"the {role} role may not do this (needs {' or '.join(roles)})")
        return role

    return check


READ = require("operator", "researcher")
OPERATE = require("operator")


router = APIRouter(tags=["meta"])


@router.get("/api/whoami", response_model=WhoAmI)
def whoami(role: str = Depends(READ)) -> WhoAmI:
    """The role of the token sent (the page shows it, and offers only what the role may do)."""
    return WhoAmI(role=role)  # type: ignore[arg-type]
