"""Tidy CSV exports of stored trials, for researchers (one row per trial, attempt, failure, event).

Every table starts with ``trial_id``; times are trial seconds (``t``, ``t_start``, ``t_end``) or
UTC ISO 8601 (``created_at``); lengths in metres, durations in seconds. ``trials``: one row per
trial, its request and, once done, the metrics of ``debride trial --json`` flattened (shares
of time as fractions, failure modes as counts). ``fragments``: one row per attempt at a
fragment, where its time went. ``failures``: one row per failure mode observed (``source``:
``truth`` or ``person``). ``events``: one row per event, its fields as a JSON object.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from sqlalchemy import Select, select
from sqlalchemy.orm import Session

from autonomy.harness.labelling import FAILURE_MODES
from autonomy.harness.report import (
    COLLISION_COLUMNS,
    FAILURE_COLUMNS,
    FRAGMENT_COLUMNS,
    SHARES,
    TISSUE_COLUMNS,
    TRIAL_COLUMNS,
    trial_id,
)
from autonomy.harness.trial import FAULT_LABELS
from server.models import AttemptRow, ContactRow, EventRow, FailureRow, Trial

TABLES = ("trials", "fragments", "failures", "collisions", "events")
TRIAL_HEAD = ("trial_id", "created_at", "status", "origin", "experiment", "supervision", "code_version", "error")
METRIC_COLUMNS = tuple(c for c in TRIAL_COLUMNS if c not in TRIAL_HEAD)
EVENT_COLUMNS = ("trial_id", "seq", "t", "kind", "arm", "payload", "created_at")


@dataclass(frozen=True)
class TrialFilter:
    """Which trials: ids, profile, number of arms, created in [since, until) (UTC)."""

    ids: tuple[int, ...] = ()
    profile: str | None = None
    arms: int | None = None
    since: datetime | None = None
    until: datetime | None = None

    def __post_init__(self) -> None:
        if self.arms is not None and self.arms not in (1, 2):
            raise ValueError(f"arms must be 1 or 2, got {self.arms}")
        if self.since is not None and self.until is not None and self.until <= self.since:
            raise ValueError("until must be later than since")

    def trials(self) -> Select[Trial]:
        q = select(Trial).order_by(Trial.id)
        if self.ids:
            q = q.where(Trial.id.in_(self.ids))
        if self.profile is not None:
            q = q.where(Trial.profile == self.profile)
        if self.arms is not None:
            q = q.where(Trial.arms == self.arms)
        if self.since is not None:
            q = q.where(Trial.created_at >= self.since)
        if self.until is not None:
            q = q.where(Trial.created_at < self.until)
        return q


def _csv(columns: Sequence[str], rows: Iterable[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _cell(r.get(k)) for k in columns})
    return buf.getvalue()


def _cell(v: Any) -> Any:
    if isinstance(v, datetime):
        return v.isoformat()
    if isinstance(v, (dict, list)):
        return json.dumps(v, separators=(",", ":"))
    if v is None:
        return ""
    return v


def trial_rows(session: Session, which: TrialFilter) -> list[dict[str, Any]]:
    out = []
    for t in session.scalars(which.trials()):
        row: dict[str, Any] = {
            "trial_id": t.id,
            "created_at": t.created_at,
            "status": t.status,
            "origin": t.origin,
            "experiment": t.experiment or "",
            "supervision": t.supervision,
            "code_version": t.code_version,
            "error": t.error,
            "seed": t.seed,
            "profile": t.profile,
            "arms": t.arms,
            "overrides": ";".join(t.overrides),
            "fragments_total": t.fragments,
        }
        row["trial_label"] = trial_id({"profile": t.profile, "arms": t.arms, "seed": t.seed, "overrides": t.overrides})
        m = t.metrics or {}
        for k in METRIC_COLUMNS:
            if k in m and k not in row:
                row[k] = m[k]
        for k in SHARES:
            row[f"share_{k}"] = m.get("breakdown", {}).get(k)
        for k in FAILURE_MODES:
            row[k] = m.get("failures", {}).get(k)
        for k in TISSUE_COLUMNS:
            row[k] = m.get("tissue", {}).get(k)
        for k in FAULT_LABELS:
            row[k] = m.get("fault_labels", {}).get(k)
        out.append(row)
    return out


def export(session: Session, table: str, which: TrialFilter | None = None) -> str:
    """One table of the stored trials as CSV text (see the module docstring for the columns)."""
    if table not in TABLES:
        raise ValueError(f"unknown table {table!r}: choose one of {', '.join(TABLES)}")
    which = which or TrialFilter()
    if table == "trials":
        return _csv(TRIAL_HEAD + METRIC_COLUMNS, trial_rows(session, which))
    ids = select(Trial.id).where(Trial.id.in_(which.trials().with_only_columns(Trial.id)))
    if table == "fragments":
        qa = select(AttemptRow).where(AttemptRow.trial_id.in_(ids)).order_by(AttemptRow.trial_id, AttemptRow.t_start)
        return _csv(FRAGMENT_COLUMNS, ({c: getattr(a, c) for c in FRAGMENT_COLUMNS} for a in session.scalars(qa)))
    if table == "failures":
        qf = select(FailureRow).where(FailureRow.trial_id.in_(ids)).order_by(FailureRow.trial_id, FailureRow.t)
        rows = (
            {**{c: getattr(f, c, None) for c in FAILURE_COLUMNS}, "fragment_id": f.fragment}
            for f in session.scalars(qf)
        )
        return _csv(FAILURE_COLUMNS, rows)
    if table == "collisions":
        qc = select(ContactRow).where(ContactRow.trial_id.in_(ids)).order_by(ContactRow.trial_id, ContactRow.t_start)
        return _csv(COLLISION_COLUMNS, ({c: getattr(k, c) for c in COLLISION_COLUMNS} for k in session.scalars(qc)))
    q = select(EventRow).where(EventRow.trial_id.in_(ids)).order_by(EventRow.trial_id, EventRow.seq)
    return _csv(EVENT_COLUMNS, ({c: getattr(e, c) for c in EVENT_COLUMNS} for e in session.scalars(q)))
