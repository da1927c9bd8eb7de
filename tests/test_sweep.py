"""``debride sweep``: every cell of the grid run and stored as one experiment, its table the
stored trials' figures (mean and Student's 95% interval), and ``--resume`` running only what
is missing."""

from __future__ import annotations

import json
import sqlite3

import pytest
from scipy import stats

from server.cli import main
from server.cli.sweep import cells_of, interval, parse_grid

pytestmark = pytest.mark.slow
NAME = "sweep execution.max_step_m=0.025,0.1 | arms=1 fragments=1 seed=0 execution.compute_charge=fixed"  # the grid, and what every cell shares


def test_a_sweep_stores_every_cell_once_and_resume_runs_only_what_is_missing(calibration_file, tmp_path, capsys):
    db, out = tmp_path / "d.sqlite", tmp_path / "out"
    base = [
        "sweep", "--grid", "execution.max_step_m=0.025,0.1", "--arms", "1", "--fragments", "1", "--profile", "fast",
        "--db", str(db), "--out", str(out), "--calibration", str(calibration_file), "--set",
        "execution.compute_charge=fixed",
    ]  # fmt: skip
    assert main([*base, "--trials", "1"]) == 0
    assert "0 already stored, 2 to run" in capsys.readouterr().err
    assert main([*base, "--trials", "2", "--resume"]) == 0
    assert "2 already stored, 2 to run" in capsys.readouterr().err
    assert main([*base, "--trials", "2", "--resume"]) == 0  # nothing left
    assert "4 already stored, 0 to run" in capsys.readouterr().err
    assert main([*base, "--trials", "2"]) == 2  # the same sweep again, without --resume: refused, said
    assert "add --resume" in capsys.readouterr().err
    with sqlite3.connect(db) as c:
        rows = c.execute("SELECT seed, overrides, experiment, metrics FROM trials ORDER BY id").fetchall()
    assert len(rows) == 4 and len({(seed, o) for seed, o, _, _ in rows}) == 4  # each trial once
    assert {e for _, _, e, _ in rows} == {NAME}
    cells = json.loads((out / "cells.json").read_text())["cells"]
    for cell in cells:
        mine = [
            json.loads(m)["per_fragment_s"]
            for _, o, _, m in rows
            if f"execution.max_step_m={cell['execution.max_step_m']}" in o
        ]
        assert cell["trials"] == 2
        assert cell["per_fragment_s"] == pytest.approx(sum(mine) / 2)
        lo, _ = stats.t.interval(0.95, 1, loc=sum(mine) / 2, scale=stats.sem(mine))
        assert cell["per_fragment_s_ci95"] == pytest.approx(sum(mine) / 2 - lo)
    lines = (out / "trials.csv").read_text().strip().splitlines()
    assert len(lines) == 5 and "trial_id" in lines[0]  # the whole sweep, in an experiment's columns
    from server.data import load

    trials = load(db).trials
    assert set(trials["experiment"]) == {NAME}  # a sweep in one line
    assert (out / "sweep-per_fragment_s.png").stat().st_size > 1000


def test_a_grid_is_every_combination_and_a_bad_one_is_refused_with_its_reason():
    grid = parse_grid(["execution.max_step_m=0.025,0.05", "profile=paper,fast", "arms=1,2"])
    cells = cells_of(grid)
    assert len(cells) == 8 and cells[0] == {"execution.max_step_m": "0.025", "profile": "paper", "arms": "1"}
    assert len({tuple(c.items()) for c in cells}) == 8
    for bad, why in (
        (["execution.max_step_m"], "KEY=V1"),
        (["execution.nothing=1"], "unknown setting"),
        (["execution.max_step_m=abc"], "expected a number"),
        (["profile=slow"], "paper and fast"),
        (["arms=3"], "1 and 2"),
        (["profile=fast", "profile=paper"], "twice"),
        (["execution.max_step_m=0.05,0.05"], "value twice"),
    ):
        with pytest.raises(ValueError, match=why):
            parse_grid(bad)
    mean, half = interval([1.0, 2.0, 4.0])
    lo, hi = stats.t.interval(0.95, 2, loc=7 / 3, scale=stats.sem([1.0, 2.0, 4.0]))
    assert mean == pytest.approx(7 / 3) and half == pytest.approx((hi - lo) / 2)
