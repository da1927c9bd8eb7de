"""The same store on SQLite and on a real PostgreSQL server: the migrations make the models'
schema (from nothing, and from the first one with data kept), every event is committed as it is
emitted, a stored trial exports what it measured, its recording is kept beside the store, the
data loads in one line and a sweep resumes from either."""

from __future__ import annotations

import csv
import io

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import func, select, text

from autonomy.events import Looked
from autonomy.harness.trial import TrialSpec
from server.db import current_revision, db_folder, make_engine, open_db, sessions, upgrade
from server.export import export
from server.models import Base, EventRow, Trial
from server.store import DbSink, create_trial, run_and_store


def test_the_migrations_make_the_models_schema_and_keep_what_was_stored(store):
    engine = make_engine(store)
    upgrade(engine, "0001")
    with sessions(engine)() as s:  # data written under the first schema
        s.execute(
            text(
                "INSERT INTO trials (created_at, status, arms, fragments, seed, profile, supervision, overrides,"
                " config, code_version, progress) VALUES ('2026-01-01', 'done', 2, 6, 7, 'fast', 'auto', '[]', '{}',"
                " 'x', 1.0)"
            )
        )
        s.commit()
    upgrade(engine)
    with engine.connect() as c:
        assert compare_metadata(MigrationContext.configure(c), Base.metadata) == []
    assert current_revision(engine) == current_revision(open_db(store)[0])
    with sessions(engine)() as s:
        trial = s.scalars(select(Trial)).one()
        assert (trial.seed, trial.origin, trial.manual_arms, trial.experiment) == (7, "api", [], None)
    engine.dispose()


def test_each_event_is_committed_as_it_is_emitted(store):
    engine, factory = open_db(store)
    spec = TrialSpec(arms=1, fragments=1, seed=2, profile="fast")
    with factory() as s:
        tid = create_trial(s, spec, spec.config()).id
    sink = DbSink(factory, tid)
    other = make_engine(store)  # another connection, as a reader (or a crashed writer) sees it
    for k in range(1, 4):
        sink.emit(Looked(0.1 * k, 0.05, 0.01, 1, ("left",)))
        with other.connect() as c:
            assert c.execute(select(func.count()).select_from(EventRow).where(EventRow.trial_id == tid)).scalar() == k
    other.dispose()
    engine.dispose()


@pytest.mark.slow
def test_a_trial_stored_on_either_exports_what_it_measured_and_keeps_its_recording(store, calibrated_rig):
    from server.data import load

    engine, factory = open_db(store)
    spec = TrialSpec(arms=1, fragments=2, seed=4, profile="fast", overrides=("execution.compute_charge=fixed",))
    tid, result = run_and_store(factory, spec, calibrated_rig, origin="cli")
    m = result.metrics()
    with factory() as s:
        trial = s.get(Trial, tid)
        assert trial.status == "done" and trial.origin == "cli"
        rows = list(csv.DictReader(io.StringIO(export(s, "trials"))))
        events = list(csv.DictReader(io.StringIO(export(s, "events"))))
    assert [int(r["trial_id"]) for r in rows] == [tid]
    assert float(rows[0]["per_fragment_s"]) == pytest.approx(m["per_fragment_s"])
    assert [e["kind"] for e in events] == [type(e).__name__ for e in result.events]
    assert (db_folder(factory) / trial.recording).stat().st_size > 10_000  # type: ignore[operator]
    data = load(store)
    assert list(data.trials["trial_id"]) == [tid] and data.trials["config.profile"].iloc[0] == "fast"
    assert len(data.events) == len(result.events)
    engine.dispose()


@pytest.mark.slow
def test_a_sweep_on_either_resumes_from_what_the_store_holds(store, calibration_file, tmp_path, capsys):
    from server.cli import main

    base = [
        "sweep", "--grid", "execution.max_step_m=0.025,0.1", "--arms", "1", "--fragments", "1", "--db", store,
        "--out", str(tmp_path / "out"), "--calibration", str(calibration_file),
    ]  # fmt: skip
    assert main([*base, "--trials", "1"]) == 0
    assert main([*base, "--trials", "1", "--resume"]) == 0
    assert "2 already stored, 0 to run" in capsys.readouterr().err
