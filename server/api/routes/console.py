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
def console(request: Request, role: str = Depends(READ)) -> ConsoleInfo:
    """Where the 3D scene is (a URL on this server, with a ticket for this role when it may
    watch), and how fast it is drawing."""
    scene, door = request.app.state.scene, request.app.state.door
    workspace = [list(r) for r in teleop.WORKSPACE_M]
    frames, rate = (0, 0.0) if scene is None else (scene.applied, scene.rate_hz())
    url = f"/scene/?ticket={door.ticket(role)}" if scene is not None and door.allowed(role) else None
    return ConsoleInfo(
        scene_url=url, frames=frames, rate_hz=rate, workspace=workspace, activity=worker_of(request).activity
    )
