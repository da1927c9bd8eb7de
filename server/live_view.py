"""The running trial as the page draws it: the newest snapshot of belief, as plain JSON.

The page's map shows the worksurface, the receptacle, each arm as the robot believes it (its
shaft, wrist and jaws seen from above and its jaw tip's height), the plan under way and the
detections of the last look, in every supervision mode. This keeps, in the server's process,
the static scene and the newest snapshot of the running trial (``autonomy.harness.live``);
the sim's truth in a snapshot is left out: the page shows what the robot believes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Collection
from typing import Any

import numpy as np

from autonomy.harness.snapshots import LiveMessage, Snapshot, StaticScene, TrialEnded
from autonomy.surface import HeightField


def _r(a: Any, digits: int = 5) -> Any:
    return None if a is None else np.round(np.asarray(a, dtype=float), digits).tolist()


def static_of(snap: StaticScene) -> dict[str, Any]:
    """What does not move, as the page draws it: the worksurface, the receptacle, the arms."""
    r = snap.receptacle
    return {
        "worksurface": list(snap.worksurface),
        "receptacle": {
            "centre": list(r.centre),
            "size": list(r.size),
            "wall_m": r.wall_thickness,
            "wall_height_m": r.wall_height,
        },
        "arms": list(snap.arms),
        **({} if snap.surface is None else {"relief": relief_of(snap.surface)}),
    }


def relief_of(field: HeightField) -> dict[str, Any]:
    """A cavity's relief as JSON: its grid's origin and step [m] and its heights [m, to 0.1 mm]."""
    return {"x0": field.x0, "y0": field.y0, "step": field.step, "z": np.round(field.z, 4).tolist()}


def relief_from(d: dict[str, Any] | None) -> HeightField | None:
    """``relief_of`` read back (None: a flat worksurface, or a recording made before reliefs)."""
    if not d:
        return None
    return HeightField(float(d["x0"]), float(d["y0"]), float(d["step"]), np.array(d["z"], dtype=float))


def view_of(snap: Snapshot | None, paths_of: Collection[str] | None = None) -> dict[str, Any]:
    """A snapshot as the page's map draws it: the time, each arm as believed (segments, jaw tip,
    mode, plan and step under way) and the last look's detections (the live view and a replay).
    ``paths_of``: the arms whose plan and step are given (None: every arm's); a recording leaves
    out those that did not change, and its reader carries them on."""
    out: dict[str, Any] = {"t": None, "arms_now": {}, "detections": []}
    if snap is None:
        return out
    out["t"] = snap.t
    for arm, a in snap.arms.items():
        if a.est is None:
            continue
        now = out["arms_now"][arm] = {
            "segments": _r(a.est),
            "tip": None if a.tip is None else list(a.tip),
            "mode": a.mode,
        }
        if paths_of is None or arm in paths_of:
            now["plan"], now["step"] = _r(a.plan), _r(a.step)
    out["detections"] = [{"centroid": list(d.centroid), "outline": _r(d.outline)} for d in snap.detections or ()]
    return out


class LiveView:
    """The newest view of the running trial, for ``GET /api/trials/{id}/live``."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._trial: int | None = None
        self._static: dict[str, Any] | None = None
        self._snap: Snapshot | None = None
        self._ended: str | None = None
        self._at = 0.0

    def update(self, trial_id: int, snap: LiveMessage) -> None:
        with self._lock:
            if isinstance(snap, StaticScene):
                self._trial, self._snap, self._ended = trial_id, None, None
                self._static = static_of(snap)
            elif trial_id == self._trial and isinstance(snap, TrialEnded):
                self._ended = snap.status
            elif trial_id == self._trial and isinstance(snap, Snapshot):
                self._snap, self._at = snap, time.monotonic()

    def state(self, trial_id: int) -> dict[str, Any] | None:
        """The trial's newest view (None when it is not the one followed)."""
        with self._lock:
            if trial_id != self._trial or self._static is None:
                return None
            snap, static, ended, at = self._snap, self._static, self._ended, self._at
        out: dict[str, Any] = {"trial_id": trial_id, **static, "ended": ended, **view_of(snap)}
        if snap is not None:
            out["age_s"] = time.monotonic() - at
        return out
