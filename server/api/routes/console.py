"""The console's meta endpoints: liveness, and where the 3D scene is and how fast it draws."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Request

from server import teleop
from server.api.auth import READ
from server.api.routes.common import TrialId, trial_or_404, worker_of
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
    w = worker_of(request)
    return ConsoleInfo(
        scene_url=url,
        frames=frames,
        rate_hz=rate,
        workspace=workspace,
        activity=w.activity,
        activity_progress=w.activity_progress,
        activity_eta_s=w.activity_eta_s,
        replaying=None if scene is None else scene.replaying,
        replay_t=None if scene is None or scene.replaying is None else scene.replay_t,
    )


@router.get("/api/trials/{trial_id}/live", tags=["supervision"])
def live(trial_id: TrialId, request: Request, _role: str = Depends(READ)) -> dict[str, Any]:
    """The running trial as the robot believes it now, for the page's map: the worksurface
    (x0, x1, y0, y1) and the receptacle [m], each arm's believed segments (shaft, wrist, two
    jaws; world [m]), jaw tip, mode, plan and step under way (tip paths), and the detections of
    the last look. 404 when the trial is not the one running (or it has shown nothing yet)."""
    trial_or_404(request, trial_id)
    view = request.app.state.live.state(trial_id)
    if view is None:
        raise HTTPException(404, f"trial {trial_id} is not followed live (not running, or not started yet)")
    return view  # type: ignore[no-any-return]
