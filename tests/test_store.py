"""The trial database: durable connections, migrations that match the models, events committed
as they happen, and tidy exports of what a real trial stored."""

import csv
import io
import sqlite3
from datetime import datetime, timedelta
from pathlib import Path

import pytest
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import func, select, text

from autonomy.events import ListSink, Looked
from autonomy.harness.trial import TrialSpec, run_trial
from server.cli import main
from server.db import BUSY_TIMEOUT_MS, current_revision, make_engine, sessions, upgrade
from server.export import TrialFilter, export
from server.models import Base, EventRow, Trial
from server.store import DbSink, create_trial, run_and_store

ROOT = Path(__file__).resolve().parents[1]


def test_every_connection_is_durable_and_checks_foreign_keys(tmp_path):
    engine = make_engine(tmp_path / "a.sqlite")
    for _ in range(2):  # each new connection, not only the first
        with engine.connect() as c:
            assert c.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert c.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
            assert c.execute(text("PRAGMA foreign_keys")).scalar() == 1
            assert c.execute(text("PRAGMA busy_timeout")).scalar() == BUSY_TIMEOUT_MS
        engine.dispose()


def _schema(path):
    con = sqlite3.connect(path)
    tables = [r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table' ORDER BY name")]
    out = {}
    for t in tables:
        cols = sorted(tuple(r[1:]) for r in con.execute(f"PRAGMA table_info('{t}')"))
        idx = sorted(tuple(r[1:]) for r in con.execute(f"PRAGMA index_list('{t}')"))
        fks = sorted(tuple(r[2:]) for r in con.execute(f"PRAGMA foreign_key_list('{t}')"))
        out[t] = (cols, idx, fks)
    con.close()
    return out


def test_a_fresh_database_and_an_upgraded_one_end_identical_and_match_the_models(tmp_path):
    fresh = make_engine(tmp_path / "fresh.sqlite")
    upgrade(fresh)
    old = make_engine(tmp_path / "old.sqlite")
    upgrade(old, "0001")
    assert current_revision(old) == "0001"
    with sessions(old)() as s:  # data written under the old schema
        s.execute(
            text(
                "INSERT INTO trials (created_at, status, arms, fragments, seed, profile, supervision, overrides,"
                " config, code_version, progress) VALUES ('2026-01-01', 'done', 2, 6, 7, 'fast', 'auto', '[]', '{}', 'x', 1.0)"
            )
        )
        s.execute(text("INSERT INTO failures (trial_id, arm, mode, fragment, detail, source, created_at)"
                       " VALUES (1, 'left', 'grasp_failure', -1, '', 'truth', '2026-01-01')"))  # fmt: skip
        s.commit()
    upgrade(old)
    latest = max(p.name[:4] for p in (ROOT / "migrations" / "versions").glob("0*.py"))  # the last migration
    assert current_revision(old) == current_revision(fresh) == latest
    assert _schema(tmp_path / "old.sqlite") == _schema(tmp_path / "fresh.sqlite")
    with sessions(old)() as s:
        assert s.scalar(select(Trial.seed)) == 7  # nothing lost on the way
        assert s.scalar(select(Trial.supervision)) == "auto" and s.scalar(select(Trial.pace)) is None
        assert s.scalar(select(Trial.manual_arms)) == []
        assert s.scalar(select(Trial.origin)) == "api"  # trials stored before origins came from the API
        assert s.execute(text("SELECT by FROM failures")).scalar() == ""
    with fresh.connect() as c:
        assert compare_metadata(MigrationContext.configure(c), Base.metadata) == []


def test_each_event_is_committed_before_emit_returns(tmp_path):
    path = tmp_path / "e.sqlite"
    engine = make_engine(path)
    upgrade(engine)
    factory = sessions(engine)
    spec = TrialSpec(arms=1, fragments=1, seed=2, profile="fast")
    with factory() as s:
        tid = create_trial(s, spec, spec.config()).id
    sink = DbSink(factory, tid)
    for k in range(1, 6):
        sink.emit(Looked(0.1 * k, 0.05, 0.01, 1, ("left",)))
        other = sqlite3.connect(path)  # another connection, as a crashed writer would leave it
        assert other.execute("SELECT COUNT(*) FROM events WHERE trial_id = ?", (tid,)).fetchone()[0] == k
        other.close()
    again = DbSink(factory, tid)  # a sink reopened on the trial goes on numbering
    again.emit(Looked(1.0, 0.05, 0.01, 1, ()))
    with factory() as s:
        assert s.scalars(select(EventRow.seq).where(EventRow.trial_id == tid).order_by(EventRow.seq)).all() == [
            1, 2, 3, 4, 5, 6,
        ]  # fmt: skip


@pytest.mark.slow
def test_a_stored_trial_exports_what_it_measured(calibrated_rig, tmp_path):
    engine = make_engine(tmp_path / "t.sqlite")
    upgrade(engine)
    factory = sessions(engine)
    spec = TrialSpec(arms=1, fragments=2, seed=4, profile="fast", overrides=("execution.compute_charge=fixed",))
    tid, result = run_and_store(factory, spec, calibrated_rig)
    m = result.metrics()
    with factory() as s:
        trial = s.get(Trial, tid)
        assert trial.status == "done" and trial.started_at <= trial.finished_at
        assert len(trial.scene) == 2 and trial.code_version
        assert s.scalar(select(func.count()).select_from(EventRow).where(EventRow.trial_id == tid)) == len(
            result.events
        )
        rows = list(csv.DictReader(io.StringIO(export(s, "trials"))))
        assert len(rows) == 1
        row = rows[0]
        assert int(row["trial_id"]) == tid and row["profile"] == "fast" and int(row["arms"]) == 1
        assert int(row["fragments_removed"]) == m["fragments_removed"]
        assert float(row["sim_seconds"]) == pytest.approx(m["sim_seconds"])
        assert float(row["replans_per_fragment"]) == pytest.approx(m["replans_per_fragment"])
        assert float(row["share_movement"]) == pytest.approx(m["breakdown"]["movement"])
        frags = list(csv.DictReader(io.StringIO(export(s, "fragments"))))
        assert len(frags) == len(result.attempts)
        events = list(csv.DictReader(io.StringIO(export(s, "events"))))
        assert [e["kind"] for e in events] == [type(e).__name__ for e in result.events]
        # Filters leave out what they should.
        assert export(s, "trials", TrialFilter(profile="paper")).count("\n") == 1  # the header alone
        assert export(s, "trials", TrialFilter(arms=2)).count("\n") == 1
        later = datetime.now() + timedelta(days=1)
        assert export(s, "events", TrialFilter(since=later)).count("\n") == 1
        assert export(s, "events", TrialFilter(ids=(tid,))).count("\n") == len(result.events) + 1
    # The same trial, run without the database, measures the same (fixed compute charges).
    plain = run_trial(spec, calibrated_rig, sink=ListSink())
    assert plain.metrics()["sim_seconds"] == m["sim_seconds"]


def test_a_trial_that_crashes_is_stored_as_failed_with_its_error(calibrated_rig, tmp_path, monkeypatch):
    import autonomy.harness.trial

    engine = make_engine(tmp_path / "f.sqlite")
    upgrade(engine)
    factory = sessions(engine)

    def broken(*_a, **_k):
        raise RuntimeError("the servo is stuck")

    monkeypatch.setattr(autonomy.harness.trial, "run_trial", broken)
    with pytest.raises(RuntimeError):
        run_and_store(factory, TrialSpec(arms=1, fragments=1, seed=1, profile="fast"), calibrated_rig)
    with factory() as s:
        (trial,) = s.scalars(select(Trial)).all()
        assert trial.status == "failed" and "servo is stuck" in trial.error and trial.finished_at is not None


def test_export_refuses_bad_input_with_a_message(tmp_path, capsys):
    missing = tmp_path / "none.sqlite"
    assert main(["export", "trials", "--db", str(missing)]) == 2
    assert "no database" in capsys.readouterr().err
    db = tmp_path / "x.sqlite"
    upgrade(make_engine(db))
    assert main(["export", "trials", "--db", str(db), "--since", "yesterday"]) == 2
    assert "ISO 8601" in capsys.readouterr().err
    assert main(["export", "trials", "--db", str(db), "--trials", "1,two"]) == 2
    assert "trial ids" in capsys.readouterr().err
    with pytest.raises(ValueError, match="later than since"):
        TrialFilter(since=datetime(2026, 2, 1), until=datetime(2026, 1, 1))
    assert main(["export", "trials", "--db", str(db)]) == 0
    assert capsys.readouterr().out.startswith("trial_id,created_at,status")


def test_debride_trial_with_db_stores_the_trial_for_export(calibration_file, tmp_path, capsys):
    calib = calibration_file
    db = tmp_path / "cli.sqlite"
    args = ["--arms", "1", "--fragments", "0", "--seed", "1", "--profile", "fast", "--calibration", str(calib)]
    assert main(["trial", *args, "--db", str(db)]) == 0
    assert "stored as trial 1" in capsys.readouterr().err
    assert main(["export", "trials", "--db", str(db), "--out", str(tmp_path / "t.csv")]) == 0
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert [(r["trial_id"], r["status"], r["profile"]) for r in rows] == [("1", "done", "fast")]


def test_cli_trials_and_experiments_go_to_the_consoles_store_by_default(
    calibration_file, tmp_path, monkeypatch, capsys
):
    """``debride trial`` and ``experiment`` store in the console's database unless told
    otherwise: every trial of every origin in one list and one export, each experiment trial's
    events stored whole; ``--no-db`` keeps nothing."""
    from sqlalchemy import func, select

    from server.db import DEFAULT_DB, open_db
    from server.models import AttemptRow, EventRow, SceneFragment, Trial

    monkeypatch.chdir(tmp_path)
    base = ["--fragments", "1", "--profile", "fast", "--calibration", str(calibration_file)]
    assert main(["trial", "--arms", "1", "--seed", "2", *base, "--no-db"]) == 0
    assert not DEFAULT_DB.exists()
    assert main(["trial", "--arms", "1", "--seed", "2", *base]) == 0
    assert f"stored as trial 1 in {DEFAULT_DB}" in capsys.readouterr().err
    assert main(["experiment", "--arms", "1,2", "--trials", "1", "--seed", "3", *base, "--out", "exp"]) == 0
    assert f"stored as trials 2-3 in {DEFAULT_DB}" in capsys.readouterr().out
    _, factory = open_db(DEFAULT_DB)
    with factory() as s:
        trials = s.scalars(select(Trial).order_by(Trial.id)).all()
        assert [(t.origin, t.arms, t.seed, t.status) for t in trials] == [
            ("cli", 1, 2, "done"),
            ("experiment", 1, 3, "done"),
            ("experiment", 2, 3, "done"),
        ]
        for t in trials:  # each trial's events whole, in order: one AttemptEnded per attempt stored
            kinds = s.scalars(select(EventRow.kind).where(EventRow.trial_id == t.id).order_by(EventRow.seq)).all()
            seqs = s.scalars(select(EventRow.seq).where(EventRow.trial_id == t.id).order_by(EventRow.seq)).all()
            attempts = s.scalar(select(func.count()).select_from(AttemptRow).where(AttemptRow.trial_id == t.id))
            assert seqs == list(range(1, len(seqs) + 1)) and "Looked" in kinds
            assert kinds.count("AttemptEnded") == attempts >= 1
        assert s.scalar(select(func.count()).select_from(EventRow)) > 0
    exp = list(csv.DictReader(open("exp/trials.csv")))
    assert len(exp) == 2
    assert main(["export", "trials", "--db", str(DEFAULT_DB), "--out", "all.csv"]) == 0
    rows = list(csv.DictReader(open("all.csv")))
    assert [(r["trial_id"], r["origin"]) for r in rows] == [("1", "cli"), ("2", "experiment"), ("3", "experiment")]
    # One vocabulary: an experiment's CSVs name their columns as the export does, with the same
    # values for the same trial (its stored id), and fragment_id is the true fragment's id.
    for table in ("trials", "fragments", "failures", "collisions"):
        assert main(["export", table, "--db", str(DEFAULT_DB), "--out", f"{table}.csv"]) == 0
        exported = {r["trial_id"]: r for r in csv.DictReader(open(f"{table}.csv"))}
        mine = list(csv.DictReader(open(f"exp/{table}.csv")))
        head = next(csv.reader(open(f"exp/{table}.csv")))
        assert set(head) <= set(next(csv.reader(open(f"{table}.csv")))), table
        for r in mine if table == "trials" else []:
            shared = ("seed", "profile", "arms", "per_fragment_s", "replans_per_fragment", "share_planning")
            assert all(r[k] == exported[r["trial_id"]][k] for k in shared), (r, exported[r["trial_id"]])
    with factory() as s:
        scene = {(f.trial_id, f.fragment) for f in s.scalars(select(SceneFragment))}
        attempts = s.scalars(select(AttemptRow)).all()
        assert attempts and all((a.trial_id, a.fragment_id) in scene for a in attempts)
    for a in csv.DictReader(open("exp/fragments.csv")):
        assert (int(a["trial_id"]), int(a["fragment_id"])) in scene
