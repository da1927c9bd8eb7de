"""The console's meta endpoints: liveness, and where the 3D scene is and how fast it draws."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request

from server import teleop
from server.api.auth import READ
from server.api.routes.common import worker_of
from server.api.schemas import ConsoleInfo, Message

router = APIRouter(tags=["meta"])


@router.get("/api/health", response_model=Message)
def health() -> Message:
    """Liveness, without a token (for container health checks)."""
    return Message(detail="ok")


@router.get("/api/console", response_model=ConsoleInfo)
def console(request: Request, _role: str = Depends(READ)) -> ConsoleInfo:
    """Where the 3D console is (its port on this host), and how fast it is drawing."""
    scene = request.app.state.scene
    workspace = [list(r) for r in teleop.WORKSPACE_M]
    port, frames, rate = (None, 0, 0.0) if scene is None else (scene.port, scene.applied, scene.rate_hz())
    return ConsoleInfo(
        port=port, frames=frames, rate_hz=rate, workspace=workspace, activity=worker_of(request).activity
    )
