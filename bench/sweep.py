"""How fast experiments run here: trials per minute of the same experiment with ``--engine local
--jobs 1``, ``--jobs 2`` and ``--engine ray`` (two CPUs), each the whole command as a researcher
types it (start-up, storing and recordings included), in one run; the headless wall time of one
six-fragment two-arm ``fast`` trial, and where it goes (rendering, perception, planning, the
world's step, estimation, the rest), for a tuning seed and a held-out one.

    debride bench sweep [--trials N] [--seed S] [--json]

Targets (issue: experiments that outgrow one machine): Ray within 10% of ``--jobs 2`` on two
cores; a 60-fragment experiment (10 trials of six) in at most 60 s of wall time.
"""

from __future__ import annotations

import cProfile
import pstats
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.common import finish, parser, say

HELD_OUT = 10_000
RAY_WITHIN = 1.10
EXPERIMENT_S = 60.0
PARTS = (  # where a trial's time goes, by the module of ours a function is in (the first that matches)
    ("rendering", ("autonomy/sim/render", "autonomy/camera")),
    ("perception", ("autonomy/perception",)),
    ("planning", ("autonomy/planning", "autonomy/trajectory")),
    ("kinematics", ("autonomy/kinematics",)),
    ("estimation", ("autonomy/estimation",)),
    ("the sim's contacts", ("autonomy/sim/contact",)),
    ("the rest of the world's step", ("autonomy/sim/",)),
    ("safety monitor", ("autonomy/safety",)),
)


def _experiment(engine: list[str], trials: int, seed: int, calib: str, folder: Path) -> float:
    """Wall seconds of one ``debride experiment`` of ``trials`` two-arm fast trials of six."""
    cmd = [
        sys.executable, "-m", "server.cli", "experiment", "--arms", "2", "--trials", str(trials), "--fragments", "6",
        "--seed", str(seed), "--profile", "fast", "--calibration", calib, "--db", str(folder / "d.sqlite"),
        "--out", str(folder / "out"), *engine,
    ]  # fmt: skip
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(engine)} failed: {done.stderr[-2000:]}")
    return wall


RAY_PHASES = """
import json, time
t0 = time.perf_counter()
import ray
ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False,
         runtime_env={"worker_process_setup_hook": "server.cli.ray_engine.warm"})
t1 = time.perf_counter()
f = ray.remote(num_cpus=1)(lambda: 0)
ray.get([f.remote() for _ in range(2)])
t2 = time.perf_counter()
ray.shutdown()
t3 = time.perf_counter()
print(json.dumps({"start_s": t1 - t0, "first_tasks_s": t2 - t1, "shutdown_s": t3 - t2}))
"""


def _ray_fixed() -> dict[str, float]:
    """Ray's own cost, whatever the experiment: its start, two fresh workers' first (empty) tasks
    with the trial's code imported, its shutdown [s]."""
    import json

    done = subprocess.run([sys.executable, "-c", RAY_PHASES], capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


def _where(seed: int, calib: Any) -> dict[str, float]:
    """One headless trial under the profiler: its wall seconds, and each part's share of its time
    (a function's own time, given to the part of its module)."""
    from autonomy.harness.trial import TrialSpec, run_trial

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    run_trial(TrialSpec(2, 6, seed, "fast", ("execution.compute_charge=fixed",)), calib)
    prof.disable()
    wall = time.perf_counter() - t0
    t1 = time.perf_counter()
    run_trial(TrialSpec(2, 6, seed, "fast", ("execution.compute_charge=fixed",)), calib)
    plain = time.perf_counter() - t1
    totals = dict.fromkeys([name for name, _ in PARTS] + ["the rest"], 0.0)

    def part(func: tuple[str, int, str]) -> str | None:  # None: not our code (a library's, or C)
        file = func[0].replace("\\", "/")
        if "site-packages" in file or not any(f"/{pkg}/" in file for pkg in ("autonomy", "server")):
            return None
        return next((name for name, keys in PARTS if any(k in file for k in keys)), "the rest")

    for func, (_, _, own, _, callers) in pstats.Stats(prof).stats.items():  # type: ignore[attr-defined]
        mine = part(func)
        if mine is not None:
            totals[mine] += own
            continue
        # A library's own time (numpy, OSQP, OpenCV, C) goes to the parts of ours that called it,
        # by their share of the calls' time.
        spent_by = sum(c[3] for c in callers.values()) or 1.0
        for caller, c in callers.items():
            totals[part(caller) or "the rest"] += own * c[3] / spent_by
    spent = sum(totals.values()) or 1.0
    return {"wall_s": plain, "profiled_wall_s": wall, **{k: v / spent for k, v in totals.items()}}


def main(argv: list[str] | None = None) -> int:
    p = parser("debride bench sweep", __doc__)
    p.add_argument("--trials", type=int, default=10, help="trials of each engine's experiment (default 10)")
    a = p.parse_args(argv)
    if a.trials < 1:
        p.error("--trials must be at least 1")
    from autonomy.config import profile
    from autonomy.harness.rig_calibration import DEFAULT_CALIBRATION, load_or_calibrate

    started = time.time()
    calib = load_or_calibrate(DEFAULT_CALIBRATION, profile("fast"), say)
    engines = {
        "local, --jobs 1": ["--jobs", "1"],
        "local, --jobs 2": ["--jobs", "2"],
        "ray, 2 CPUs": ["--engine", "ray", "--jobs", "2"],
    }
    walls: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for k, (name, flags) in enumerate(engines.items()):
            say(f"[{k + 1}/{len(engines)}] {name}: {a.trials} trials")
            walls[name] = _experiment(flags, a.trials, a.seed, str(DEFAULT_CALIBRATION), Path(tmp) / str(k))
    say("Ray's own start and stop")
    fixed = _ray_fixed()
    parts = {}
    for range_, seed in (("tuning", a.seed), ("held-out", HELD_OUT)):
        say(f"one trial, {range_} seed {seed}, where its time goes")
        parts[range_] = _where(seed, calib)
    fragments = 6 * a.trials
    lines = [
        f"Experiments here: {a.trials} two-arm fast trials of six fragments ({fragments} fragments), whole commands"
    ]
    for name, wall in walls.items():
        lines.append(f"  {name:16s} {wall:6.1f} s  {60 * a.trials / wall:5.1f} trials per minute")
    ratio = walls["ray, 2 CPUs"] / walls["local, --jobs 2"]
    overhead = sum(fixed.values())
    net = (walls["ray, 2 CPUs"] - overhead) / walls["local, --jobs 2"]
    best = min(walls["local, --jobs 2"], walls["ray, 2 CPUs"])
    per60 = best * 60 / fragments  # the same pace for 60 fragments
    lines.append(
        f"  ray / --jobs 2: {ratio:.3f}x (target <= {RAY_WITHIN:.2f}x): {'met' if ratio <= RAY_WITHIN else 'NOT met'}"
    )
    lines.append(
        f"  Ray's own start and stop, whatever the size: {overhead:.1f} s (start {fixed['start_s']:.1f}, fresh workers'"
        f" first tasks {fixed['first_tasks_s']:.1f}, shutdown {fixed['shutdown_s']:.1f}) ="
        f" {overhead / walls['local, --jobs 2']:.0%} of --jobs 2's wall here; without it ray / --jobs 2 is {net:.3f}x"
    )
    lines.append(
        f"  60 fragments at the best pace: {per60:.1f} s (target <= {EXPERIMENT_S:.0f} s):"
        f" {'met' if per60 <= EXPERIMENT_S else 'NOT met'}"
    )
    for range_, f in parts.items():
        shares = ", ".join(f"{k} {f[k]:.0%}" for k in [name for name, _ in PARTS] + ["the rest"])
        lines.append(f"  one trial, {range_}: {f['wall_s']:.2f} s headless; its time: {shares}")
    result = {
        "walls_s": walls,
        "ray_over_jobs2": ratio,
        "ray_fixed_s": fixed,
        "ray_over_jobs2_without_fixed": net,
        "sixty_fragments_s": per60,
        "parts": parts,
    }
    return finish("\n".join(lines), result, a.json, started)
