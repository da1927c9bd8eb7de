"""Trials into the database: the trial row, its true scene, its events as they happen, its end.

:class:`DbSink` is the ``EventSink`` a trial reports to: every event is committed before
``emit`` returns, so that whatever the API has shown of a trial survives a crash.
"""

from __future__ import annotations

import functools
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session, sessionmaker

from autonomy.config import Config
from autonomy.events import Event
from autonomy.harness.trial import TrialResult, TrialSpec
from autonomy.sim.scene_gen import generate_scene
from server.db import db_folder
from server.jsonable import plain
from server.models import AttemptRow, ContactRow, EventRow, FailureRow, SceneFragment, Trial, utcnow


@functools.cache
def code_version() -> str:
    """The git commit of the code, when it runs from a checkout (else the package version);
    asked once per process: the code that runs does not change under it."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short=12", "HEAD"],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=5,
        )
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"debride {version('debride')}"
    except PackageNotFoundError:
        return "unknown"


def create_trial(
    session: Session,
    spec: TrialSpec,
    config: Config,
    supervision: str = "auto",
    pace: float | None = None,
    manual_arms: list[str] | None = None,
    origin: str = "api",
    status: str = "queued",
) -> Trial:
    """A queued trial row with its request, configuration, code version and true scene;
    ``origin``: ``api`` (the console or a script), ``cli`` or ``experiment``."""
    trial = Trial(
        origin=origin,
        pace=pace,
        manual_arms=list(manual_arms or []),
        arms=spec.arms,
        fragments=spec.fragments,
        seed=spec.seed,
        profile=spec.profile,
        supervision=supervision,
        overrides=list(spec.overrides),
        config=plain(config),
        code_version=code_version(),
        status=status,
    )
    scene = generate_scene(config.sim.scene, spec.seed)
    trial.scene = [
        SceneFragment(fragment=f.id, x=f.x, y=f.y, yaw=f.yaw, height=f.height, outline=plain(np.asarray(f.outline)))
        for f in scene.fragments
    ]
    session.add(trial)
    session.commit()
    return trial


def event_row(trial_id: int, seq: int, event: Event) -> EventRow:
    """An event as its ``events`` row: its kind, arm (if it has one) and every field as JSON."""
    payload = plain(event)
    arm = payload.get("arm")
    return EventRow(
        trial_id=trial_id,
        seq=seq,
        t=float(event.t),
        kind=type(event).__name__,
        arm=arm if isinstance(arm, str) else None,
        payload=payload,
    )


class DbSink:
    """EventSink: each event becomes an ``events`` row, committed before ``emit`` returns."""

    def __init__(self, factory: sessionmaker[Session], trial_id: int, on_event: Callable[[Event], None] | None = None):
        self.factory = factory
        self.trial_id = trial_id
        self.on_event = on_event
        with factory() as s:
            self.seq = int(s.scalar(select(func.max(EventRow.seq)).where(EventRow.trial_id == trial_id)) or 0)

    def emit(self, event: Event) -> None:
        """Commit the event; ``TrialGone`` once the trial is no longer running (a late process)."""
        self.seq += 1
        row = event_row(self.trial_id, self.seq, event)
        with self.factory() as s:
            status = s.scalar(select(Trial.status).where(Trial.id == self.trial_id))
            if status in ("done", "failed", "cancelled"):
                raise TrialGone(f"trial {self.trial_id} is {status}: its events are not stored")
            s.add(row)
            s.commit()
        if self.on_event is not None:
            self.on_event(event)


def finish_trial(session: Session, trial_id: int, result: TrialResult) -> None:
    """The trial's end: metrics, failures (truth-labelled), attempts and contacts; status done
    (``cancelled`` when it was stopped)."""
    trial = session.get(Trial, trial_id)
    if trial is None:
        raise KeyError(f"no trial {trial_id}")
    if trial.status != "running":  # failed by a server after a crash: a late process rewrites nothing
        raise TrialGone(f"trial {trial_id} is {trial.status}: its end is not stored")
    metrics = plain(result.metrics())
    trial.metrics = metrics
    if result.summary.reason == "stopped":  # whoever stopped it wrote why (see mark_stopping)
        trial.status, trial.error = "cancelled", trial.error or "stopped"
    else:  # it ended on its own, even if a stop came too late to matter
        trial.status, trial.error = "done", None
    trial.finished_at = utcnow()
    trial.progress = result.fragments_removed / max(result.spec.fragments, 1)
    for f in result.failures:
        session.add(
            FailureRow(
                trial_id=trial_id,
                t=float(f.t),
                arm=f.arm,
                mode=f.mode,
                fragment=int(f.fragment),
                detail=f.detail,
                source="truth",
            )
        )
    for row in result.attempt_rows():
        session.add(AttemptRow(trial_id=trial_id, **plain(row)))
    for c in result.contacts:
        session.add(ContactRow(trial_id=trial_id, **plain(c)))
    session.commit()


def mark_stopping(session: Session, trial_id: int, why: str) -> None:
    """Record why a trial about to run, or running, is stopped, before it is; it ends ``cancelled``."""
    trial = session.get(Trial, trial_id)
    if trial is not None and trial.status in ("queued", "running"):
        trial.error = why
        session.commit()


class TrialGone(RuntimeError):
    """The trial has ended already (failed after a crash, cancelled): nothing more is written to it."""


def fail_trial(session: Session, trial_id: int, error: str, status: str = "failed") -> None:
    """End a queued or running trial with ``status`` and ``error`` (an ended one is left as it is)."""
    trial = session.get(Trial, trial_id)
    if trial is None:
        raise KeyError(f"no trial {trial_id}")
    if trial.status not in ("queued", "running"):
        return
    trial.status = status
    trial.error = error
    trial.finished_at = utcnow()
    session.commit()


def run_and_store(
    factory: sessionmaker[Session],
    spec: TrialSpec,
    calib: Any,
    config: Config | None = None,
    supervision: str = "auto",
    trial_id: int | None = None,
    on_event: Callable[[Event], None] | None = None,
    origin: str = "api",
    **run_kw: Any,
) -> tuple[int, TrialResult]:
    """Run a trial with every event committed as it happens, then store its end (or its error).

    ``trial_id``: a queued trial row to run; by default a new row is made. Returns the id and
    the result; an exception is stored as the trial's error (status ``failed``) and re-raised.
    """
    from autonomy.harness.trial import run_trial

    cfg = config or spec.config()
    folder = db_folder(factory)
    with factory() as s:
        trial = (
            s.get(Trial, trial_id) if trial_id is not None else create_trial(s, spec, cfg, supervision, origin=origin)
        )
        if trial is None:
            raise KeyError(f"no trial {trial_id}")
        if trial.status != "queued":
            raise TrialGone(f"trial {trial_id} is {trial.status}, not queued: it does not run")
        trial.status, trial.started_at = "running", utcnow()
        if cfg.recording.enabled and folder is not None:
            trial.recording = recording_name(trial.id)
        s.commit()
        tid, name = trial.id, trial.recording
    from server.recording import TrialRecorder

    recorder = None
    try:
        recorder = TrialRecorder(folder / name, cfg.recording.image_hz) if folder is not None and name else None
        result = run_trial(spec, calib, sink=DbSink(factory, tid, on_event), config=cfg, recorder=recorder, **run_kw)
    except BaseException as e:
        with factory() as s:
            fail_trial(s, tid, f"{type(e).__name__}: {e}")
        raise
    finally:
        if recorder is not None:
            recorder.close()  # never raises
    with factory() as s:
        finish_trial(s, tid, result)
    return tid, result


def recording_name(trial_id: int) -> str:
    """Where a trial's recording lives, relative to its database's folder."""
    return f"recordings/trial-{trial_id}.mcap"


def store_result(
    factory: sessionmaker[Session],
    result: TrialResult,
    origin: str = "experiment",
    recording: Path | None = None,
    experiment: str | None = None,
) -> int:
    """Store a trial that ran elsewhere (an experiment's worker process): its row, then every
    event it recorded and its end in one commit (a failure between leaves the row ``failed``,
    never half its events); its ``recording``, if any, moves beside the database; ``experiment``
    names the sweep it belongs to. Returns its id."""
    spec = result.spec
    folder = db_folder(factory)
    with factory() as s:  # never queued, so that no server would ever run it on the robot
        trial = create_trial(s, spec, result.config, origin=origin, status="running")
        trial.started_at, trial.experiment = utcnow(), experiment
        s.commit()
        tid = trial.id
    try:
        with factory() as s:
            s.add_all(event_row(tid, seq, event) for seq, event in enumerate(result.events, start=1))
            s.flush()
            finish_trial(s, tid, result)
    except BaseException as e:
        with factory() as s:
            fail_trial(s, tid, f"not stored: {type(e).__name__}: {e}")
        raise
    if recording is not None and recording.exists() and folder is not None:  # only once the trial is stored
        target = folder / recording_name(tid)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(recording), target)
        with factory() as s:
            row = s.get(Trial, tid)
            if row is not None:
                row.recording = recording_name(tid)
                s.commit()
    return tid
