"""A researcher's data in one line: ``server.data.load(db)`` gives the stored trials as pandas
DataFrames, in the columns of every CSV (``docs/columns.md``), with each trial's config
flattened into ``config.<section>.<field>`` columns of the trials table.

    from server.data import load
    d = load("out/debride.sqlite")
    d.trials.groupby(["profile", "arms"]).per_fragment_s.mean()
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from server.db import DEFAULT_DB, is_url, make_engine, sessions, upgrade
from server.export import TrialFilter, export

TABLES = ("trials", "fragments", "failures", "collisions", "events")


@dataclass(frozen=True)
class TrialData:
    """The stored trials' tables, joined by ``trial_id`` (and ``fragment_id``)."""

    trials: pd.DataFrame
    fragments: pd.DataFrame
    failures: pd.DataFrame
    collisions: pd.DataFrame
    events: pd.DataFrame

    def to_parquet(self, folder: Path | str) -> list[Path]:
        """Each table as ``<table>.parquet`` in ``folder`` (made if missing); the paths written."""
        out = Path(folder)
        out.mkdir(parents=True, exist_ok=True)
        paths = []
        for name in TABLES:
            frame = getattr(self, name).copy()
            for col in frame.columns:  # lists and dicts (a payload, a tuple setting) as JSON text
                values = frame[col]
                if values.dtype == object and values.map(lambda v: isinstance(v, (list, dict, tuple))).any():
                    frame[col] = values.map(lambda v: v if isinstance(v, str) or v is None else json.dumps(v))
            path = out / f"{name}.parquet"
            frame.to_parquet(path, index=False)
            paths.append(path)
        return paths


def load(db: Path | str = DEFAULT_DB, which: TrialFilter | None = None) -> TrialData:
    """Every stored trial (or those ``which`` selects) of the store ``db`` (a SQLite file, or a
    ``postgresql://`` URL) as DataFrames."""
    if not is_url(db) and not Path(db).exists():
        raise FileNotFoundError(f"no database at {db}: run a trial first (debride trial), or pass its path")
    which = which or TrialFilter()
    engine = make_engine(db)
    upgrade(engine)
    with sessions(engine)() as s:
        frames = {name: pd.read_csv(io.StringIO(export(s, name, which))) for name in TABLES}
        configs = {t.id: t.config for t in s.scalars(which.trials())}
    engine.dispose()
    trials = frames["trials"]
    if len(trials):
        flat = pd.json_normalize([configs[int(i)] for i in trials["trial_id"]], sep=".").add_prefix("config.")
        trials = pd.concat([trials.reset_index(drop=True), flat], axis=1)
    for name in ("trials", "failures", "events"):
        f = frames[name] if name != "trials" else trials
        if "created_at" in f and len(f):
            f["created_at"] = pd.to_datetime(f["created_at"], utc=True, format="ISO8601")
    events = frames["events"]
    events["payload"] = events["payload"].map(json.loads) if len(events) else events["payload"]
    return TrialData(trials, frames["fragments"], frames["failures"], frames["collisions"], events)


__all__ = ["TrialData", "load"]
