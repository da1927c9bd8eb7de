"""An experiment's trials on Ray: the same metrics as in this process for the same seeds; a
worker killed mid-trial has its trial run again and kept once; Ctrl-C keeps what finished."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("ray")
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
JOBS_SPECS = [
    (2, 2, 3, "fast", ("execution.compute_charge=fixed",)),
    (1, 2, 8, "fast", ("execution.compute_charge=fixed",)),
]


def _same(m: dict) -> dict:
    return {k: v for k, v in m.items() if k != "wall_seconds"}


def test_the_same_seeds_give_the_same_metrics_on_ray_as_in_this_process(calibration_file, tmp_path):
    from server.cli.ray_engine import run_on_ray
    from server.cli.trials import _run_one

    jobs = [(spec, str(calibration_file), str(tmp_path / f"r{k}.mcap")) for k, spec in enumerate(JOBS_SPECS)]
    back: dict[int, tuple[object, str | None]] = {}
    run_on_ray(jobs, lambda k, r, rec: back.__setitem__(k, (r, rec)), cpus=2)
    assert sorted(back) == [0, 1]
    for k, (spec, calib, _) in enumerate(jobs):
        here = _run_one((spec, calib, None))
        result, recording = back[k]
        assert _same(result.metrics()) == _same(here.metrics())  # type: ignore[attr-defined]
        assert recording is not None and Path(recording).stat().st_size > 10_000  # the recording came back


def test_a_worker_killed_mid_trial_has_its_trial_run_again_and_stored_once(calibration_file, tmp_path):
    from server.cli.ray_engine import run_on_ray
    from server.cli.trials import _run_one
    from server.db import open_db
    from server.store import store_result

    _, factory = open_db(tmp_path / "d.sqlite")
    marker = tmp_path / "killed-once"
    jobs = [(JOBS_SPECS[0], str(calibration_file), str(tmp_path / "recordings" / "pending-0.mcap"))]
    stored = []

    def arrived(k: int, r: object, rec: str | None) -> None:
        stored.append(store_result(factory, r, origin="experiment", recording=Path(rec) if rec else None))  # type: ignore[arg-type]

    killed_once = str(marker)

    def task(spec_args: tuple, calibration: str, record: bool) -> tuple[object, bytes | None]:
        """The trial, its worker process killed (SIGKILL) one second of trial time in the first
        time it runs (defined here: Ray sends it by value, and this module is not on the workers)."""
        import os
        import signal

        import autonomy.harness.trial as trial
        from server.cli.ray_engine import trial_task

        if not os.path.exists(killed_once):
            Path(killed_once).write_text(str(os.getpid()))
            real = trial.run_trial

            def dying(*a, **k):  # noqa: ANN002, ANN003, ANN202
                def tap(world, t):  # noqa: ANN001, ANN202
                    if t > 1.0:
                        os.kill(os.getpid(), signal.SIGKILL)

                return real(*a, **{**k, "tap": tap})

            trial.run_trial = dying
        else:
            Path(killed_once + ".again").write_text(str(os.getpid()))
        return trial_task(spec_args, calibration, record)

    run_on_ray(jobs, arrived, cpus=1, task=task)
    again = Path(str(marker) + ".again")
    assert marker.exists() and again.exists()  # the first run was killed (its process), run again...
    assert marker.read_text() != again.read_text()  # ...in another worker process
    assert len(stored) == 1  # ...and kept once
    with sqlite3.connect(tmp_path / "d.sqlite") as db:
        assert db.execute("SELECT COUNT(*) FROM trials").fetchone() == (1,)
        (recording,) = db.execute("SELECT recording FROM trials").fetchone()
    assert (tmp_path / recording).stat().st_size > 10_000
    here = _run_one((JOBS_SPECS[0], str(calibration_file), None))
    from server.data import load

    trials = load(tmp_path / "d.sqlite").trials
    assert float(trials["per_fragment_s"].iloc[0]) == pytest.approx(here.metrics()["per_fragment_s"])  # type: ignore[attr-defined]


def test_ctrl_c_stops_an_experiment_on_ray_and_keeps_the_trials_that_finished(calibration_file, tmp_path):
    db, out = tmp_path / "d.sqlite", tmp_path / "out"
    cmd = [
        sys.executable, "-m", "server.cli", "experiment", "--arms", "1", "--trials", "6", "--fragments", "2",
        "--profile", "fast", "--engine", "ray", "--jobs", "1", "--db", str(db), "--out", str(out),
        "--calibration", str(calibration_file),
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        t0 = time.time()
        while time.time() - t0 < 240:  # until two trials are stored
            if db.exists():
                with sqlite3.connect(db) as c:
                    try:
                        if c.execute("SELECT COUNT(*) FROM trials").fetchone()[0] >= 2:
                            break
                    except sqlite3.OperationalError:
                        pass
            time.sleep(0.2)
        child.send_signal(signal.SIGINT)
        _, err = child.communicate(timeout=120)
    finally:
        if child.poll() is None:
            child.kill()
    assert child.returncode == 130, err
    with sqlite3.connect(db) as c:
        stored = c.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
    assert 2 <= stored < 6, err
    rows = (out / "trials.csv").read_text().strip().splitlines()
    assert len(rows) - 1 == stored  # what is written holds the trials kept, and only those
    assert "interrupted" in err
