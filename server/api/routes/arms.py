"""Arms by hand: hand an arm to a person or back, send its jaws somewhere, close or open them.
Every check is in ``server.teleop``, shared with the 3D console's gizmos."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from fastapi import APIRouter, Depends, HTTPException, Request

from server import teleop
from server.api.auth import OPERATE
from server.api.routes.common import worker_of
from server.api.schemas import ArmModeBody, ArmTargetBody, JawsBody, Message
from server.teleop import Refused

router = APIRouter(tags=["supervision"])


def _teleop(fn: Callable[..., str], *args: Any) -> Message:
    try:
        return Message(detail=fn(*args))
    except Refused as e:
        raise HTTPException(e.status, e.detail) from None


@router.post("/api/arms/{arm}/mode", response_model=Message)
def arm_mode(arm: str, body: ArmModeBody, request: Request, role: str = Depends(OPERATE)) -> Message:
    """Hand an arm to a person (``manual``) or back to autonomy (``auto``)."""
    return _teleop(teleop.set_mode, worker_of(request), arm, body.mode, role)


@router.post("/api/arms/{arm}/target", response_model=Message)
def arm_target(arm: str, body: ArmTargetBody, request: Request, role: str = Depends(OPERATE)) -> Message:
    """Send a manual arm's jaws somewhere (checked against workspace, reach, joint limits and
    speed). It goes while its driver speaks at least every 0.5 s (``/alive``), else it holds."""
    worker = worker_of(request)
    return _teleop(teleop.drive, worker, arm, body.position, role, body.jaw_angle, body.closed, body.speed_mps)


@router.post("/api/arms/{arm}/alive", response_model=Message)
def arm_alive(arm: str, request: Request, role: str = Depends(OPERATE)) -> Message:
    """The deadman: a manual arm goes on to its target only while its driver speaks (a target,
    jaws, or this) at least every 0.5 s; otherwise it holds where it is."""
    return _teleop(teleop.keep_alive, worker_of(request), arm)


@router.post("/api/arms/{arm}/jaws", response_model=Message)
def arm_jaws(arm: str, body: JawsBody, request: Request, role: str = Depends(OPERATE)) -> Message:
    """Close or open a manual arm's jaws."""
    return _teleop(teleop.set_jaws, worker_of(request), arm, body.closed, role)
