"""``debride trial`` and ``experiment``: one trial, or many with Table I, CSVs and a chart."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any


def _say(msg: str) -> None:
    print(f"  {msg}", file=sys.stderr)


def cmd_trial(args: argparse.Namespace) -> int:
    """One trial on the simulated robot; with --json the last line is its metrics."""
    from autonomy.harness.rig_calibration import load_or_calibrate
    from autonomy.harness.trial import TrialSpec, run_trial
    from autonomy.perception.calibration import CalibrationError

    spec = TrialSpec(args.arms, args.fragments, args.seed, args.profile, tuple(args.set or ()))
    config = spec.config()
    try:
        calib = load_or_calibrate(args.calibration, config, _say)
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(
        f"trial: {spec.arms} arm(s), {spec.fragments} fragments, seed {spec.seed}, profile {spec.profile}",
        file=sys.stderr,
    )
    if not args.no_db:
        from server.db import open_db
        from server.store import run_and_store

        _, factory = open_db(args.db)
        tid, result = run_and_store(factory, spec, calib, config, origin="cli")
        print(f"stored as trial {tid} in {args.db}", file=sys.stderr)
        if config.recording.enabled:
            from server.store import recording_name

            print(
                f"recorded in {Path(args.db).parent / recording_name(tid)} (MCAP: Foxglove opens it)", file=sys.stderr
            )
    else:
        result = run_trial(spec, calib, config=config)
    m = result.metrics()
    b = m["breakdown"]
    print(
        f"removed {m['fragments_removed']}/{m['fragments_total']} in {m['sim_seconds']:.1f} s of robot time"
        f" ({m['wall_seconds']:.1f} s here), {m['stop_reason']}"
    )
    if m["per_fragment_s"] is not None:
        print(
            f"  {m['per_fragment_s']:.2f} s per fragment: perception {b['perception']:.1%}, planning {b['planning']:.1%},"
            f" movement {b['movement']:.1%}, waiting {b['waiting']:.1%}"
        )
    print(
        f"  {m['replans_per_fragment']:.2f} plans per fragment; motion lower bound {m['motion_lower_bound_s']:.1f} s"
        f" (trial / bound {m['lower_bound_ratio'] or float('nan'):.2f}); collisions {m['collisions']};"
        f" min true clearance {1e3 * (m['min_clearance_m'] or float('nan')):.2f} mm"
    )
    tissue = m["tissue"]
    if tissue["healthy_total"]:
        print(
            f"  healthy tissue: {tissue['healthy_removed']} of {tissue['healthy_total']} taken (the worst outcome);"
            f" diseased left {tissue['diseased_left']}"
        )
    failed = {k: v for k, v in m["failures"].items() if v}
    print("  failure modes: " + (", ".join(f"{k} {v}" for k, v in failed.items()) if failed else "none"))
    for f in result.failures:
        print(f"    {f.t:7.2f} s {f.arm or '-':5s} {f.mode}: {f.detail}")
    if args.json:
        print(json.dumps(m))
    return 0


class Progress:
    """A progress bar on stderr: trials done of all, those crashed and those with a failure mode,
    and the wall time left at the pace so far."""

    def __init__(self, total: int) -> None:
        self.total, self.done, self.crashed, self.failing = total, 0, 0, 0
        self.started = time.monotonic()
        self._show("starting")

    def step(self, r: object) -> None:
        """One trial back (a result, or a crash as ``_run_one`` gives it)."""
        self.done += 1
        if isinstance(r, tuple):
            self.crashed += 1
        elif any(r.metrics()["failures"].values()):  # type: ignore[attr-defined]
            self.failing += 1
        self._show(_label(r))

    def _show(self, label: str) -> None:
        width = 30
        filled = int(width * self.done / max(self.total, 1))
        left = (time.monotonic() - self.started) / self.done * (self.total - self.done) if self.done else None
        eta = "" if left is None else f", {left:.0f} s left" if self.done < self.total else ""
        tally = f"{self.crashed} crashed, {self.failing} with failure modes{eta}"
        end = "\n" if self.done == self.total else ""
        print(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} ({tally}) {label[:50]:50s}",
            end=end,
            file=sys.stderr,
            flush=True,
        )


def _run_one(job: tuple) -> object:  # type: ignore[type-arg]
    """One trial of an experiment; a trial that crashes comes back as (spec, error) so that the others are kept."""
    import traceback

    from autonomy.harness.trial import TrialSpec, run_trial
    from autonomy.perception.calibration import StereoCalibration

    spec_args, calib_path, recording = job
    spec = TrialSpec(*spec_args)
    config = spec.config()
    serial = f"sim-stereo-{config.sim.rig.seed}"
    recorder = None
    try:
        if recording is not None and config.recording.enabled:
            from server.recording import TrialRecorder

            recorder = TrialRecorder(recording, config.recording.image_hz)
        return run_trial(spec, StereoCalibration.load(calib_path, serial), config=config, recorder=recorder)
    except Exception as e:  # noqa: BLE001 - reported with its traceback, the experiment goes on
        return (spec, f"{type(e).__name__}: {e}\n{traceback.format_exc()}")
    finally:
        if recorder is not None:
            recorder.close()


def cmd_experiment(args: argparse.Namespace) -> int:
    """Many trials: Table I beside the paper's, tidy CSVs and a chart of the time breakdown."""
    from autonomy.harness.report import breakdown_chart, format_table1, table1, write_csvs
    from autonomy.harness.trial import TrialSpec

    try:
        arms = [int(a) for a in args.arms.split(",")]
    except ValueError:
        print(f"error: --arms takes a comma-separated list of 1 and 2, got {args.arms!r}", file=sys.stderr)
        return 2
    profiles = args.profile.split(",")
    if args.trials < 1:
        print("error: --trials must be at least 1", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("error: --jobs must be at least 1", file=sys.stderr)
        return 2
    if args.address and args.engine != "ray":
        print("error: --address names a Ray cluster: use it with --engine ray", file=sys.stderr)
        return 2
    specs = [
        TrialSpec(a, args.fragments, args.seed + k, p, tuple(args.set or ()))
        for p in profiles
        for a in arms
        for k in range(args.trials)
    ]
    jobs = experiment_jobs(specs, args)
    if jobs is None:
        return 1
    keep = _store(args)
    got, interrupted = _run_all(jobs, keep, args.jobs, args.engine, args.address)
    if not got:
        return 130 if interrupted else 1
    crashed = [r for k, r in sorted(got.items()) if isinstance(r, tuple)]
    done = [k for k, r in sorted(got.items()) if not isinstance(r, tuple)]
    results = [got[k] for k in done]
    metrics = [r.metrics() for r in results]  # type: ignore[attr-defined]
    groups = table1(metrics)
    print(format_table1(groups))
    out = Path(args.out)
    ids = None if args.no_db else [keep.ids.get(k) for k in done]
    paths = write_csvs(results, out, ids)  # type: ignore[arg-type]  # (a trial not stored: its label)
    paths += _parquet(paths)
    chart = out / "breakdown.png"
    breakdown_chart(groups, chart)
    (out / "table1.json").write_text(json.dumps(groups, indent=1, default=float))
    written = [*paths, chart, out / "table1.json"]
    written += _errors(out, crashed)
    for p in written:
        print(f"wrote {p}")
    if ids is not None:
        stored = [i for i in ids if i is not None]
        print(f"stored as trials {stored[0]}-{stored[-1]} in {args.db}" if stored else f"nothing stored in {args.db}")
    if interrupted:
        print(f"interrupted after {len(got)} of {len(jobs)} trials: what is written holds those", file=sys.stderr)
        return 130
    return 1 if crashed else 0


def experiment_jobs(specs: list[Any], args: argparse.Namespace) -> list[tuple] | None:  # type: ignore[type-arg]
    """The jobs of an experiment's trials (spec, calibration file, where each records), the rig
    calibrated first if it was not (None, said, when it cannot be)."""
    from autonomy.harness.rig_calibration import DEFAULT_CALIBRATION, load_or_calibrate
    from autonomy.perception.calibration import CalibrationError

    calib_path = Path(args.calibration or DEFAULT_CALIBRATION)
    try:
        load_or_calibrate(calib_path, specs[0].config(), _say)
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return None
    from server.db import recordings_folder

    folder = None if args.no_db else recordings_folder(args.db)
    pending = None if folder is None else folder / "recordings"
    return [
        (
            (s.arms, s.fragments, s.seed, s.profile, s.overrides),
            str(calib_path),
            str(pending / f"pending-{os.getpid()}-{k}.mcap") if pending is not None else None,
        )
        for k, s in enumerate(specs)
    ]


def _errors(out: Path, crashed: list[Any]) -> list[Path]:
    """The crashed trials' tracebacks in errors.txt (and each said in a line), if any crashed."""
    if not crashed:
        return []
    errors = out / "errors.txt"
    errors.write_text("\n\n".join(f"{s.arms} arm(s), seed {s.seed}, {s.profile}: {msg}" for s, msg in crashed))
    for s, msg in crashed:
        print(f"error: trial {s.profile} {s.arms} arm seed {s.seed} crashed: {msg.splitlines()[0]}", file=sys.stderr)
    return [errors]


def write_outputs(args: argparse.Namespace, out: Path, got: dict[int, object], ids: list[int]) -> list[Path]:
    """A sweep's CSVs (and Parquet) in an experiment's columns: every trial of it in the store
    (``ids``), or with --no-db the trials just run."""
    from autonomy.harness.report import write_csvs

    out.mkdir(parents=True, exist_ok=True)
    crashed = [r for r in got.values() if isinstance(r, tuple)]
    if args.no_db:
        paths = write_csvs([r for _, r in sorted(got.items()) if not isinstance(r, tuple)], out)  # type: ignore[misc]
    else:
        from server.db import open_db
        from server.export import TrialFilter, export

        _, factory = open_db(args.db)
        paths = []
        with factory() as s:
            for table in ("trials", "fragments", "failures", "collisions"):
                path = out / f"{table}.csv"
                # No trial stored: the header alone (no ids would mean every trial of the store).
                path.write_text(export(s, table, TrialFilter(ids=tuple(sorted(ids)) or (0,))))
                paths.append(path)
    return [*paths, *_parquet(paths), *_errors(out, crashed)]


def _run_all(
    jobs: list[tuple],  # type: ignore[type-arg]
    keep: Any,
    workers: int,
    engine: str = "local",
    address: str | None = None,
) -> tuple[dict[int, object], bool]:
    """Every trial of an experiment (``workers`` at once, in processes here or as Ray tasks), each
    kept as it comes back (``keep(k, result, recording)``), with a progress bar. Returns the
    results by job, a crashed trial as (spec, error), and whether a Ctrl-C stopped it early (what
    had finished is kept)."""
    from autonomy.harness.trial import TrialSpec

    got: dict[int, object] = {}
    bar = Progress(len(jobs))

    def one(k: int, r: object, recording: str | None) -> None:
        got[k] = r
        keep(k, r, recording)
        bar.step(r)

    try:
        if engine == "ray":
            from server.cli.ray_engine import run_on_ray

            run_on_ray(jobs, one, address, workers if address is None else None)
        elif workers > 1:
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(workers) as pool:
                futures = {pool.submit(_run_one, job): k for k, job in enumerate(jobs)}
                try:
                    for f in as_completed(futures):
                        k = futures[f]
                        try:
                            r = f.result()
                        except Exception as e:  # noqa: BLE001 - its worker died: a crash, the others go on
                            r = (TrialSpec(*jobs[k][0]), f"{type(e).__name__}: {e}")
                        one(k, r, jobs[k][2])
                except KeyboardInterrupt:
                    pool.shutdown(wait=False, cancel_futures=True)
                    raise
        else:
            for k, job in enumerate(jobs):
                one(k, _run_one(job), job[2])
    except KeyboardInterrupt:
        print(f"\ninterrupted: the {len(got)} trials finished are kept", file=sys.stderr)
        return got, True
    return got, False


def _parquet(csvs: list[Path]) -> list[Path]:
    """Each CSV again as Parquet beside it (the same columns, typed), for pandas and the like."""
    import pandas as pd

    out = []
    for p in csvs:
        frame = pd.read_csv(p)
        frame.to_parquet(p.with_suffix(".parquet"), index=False)
        out.append(p.with_suffix(".parquet"))
    return out


def _store(args: argparse.Namespace, experiment: str | None = None) -> Any:
    """What keeps each finished trial of an experiment: in the database (``--db``, the console's
    by default) as it comes back, as part of the named ``experiment`` if any; nowhere with ``--no-db``."""
    if args.no_db:
        return lambda k, r, recording: None
    from server.db import open_db
    from server.store import store_result

    _, factory = open_db(args.db)
    ids: dict[int, int | None] = {}  # by job, each trial that did not crash (None: it could not be stored)

    def keep(k: int, r: object, recording: str | None) -> None:
        rec = Path(recording) if recording is not None else None
        if isinstance(r, tuple):  # a crash is reported with the others, not stored
            if rec is not None:
                rec.unlink(missing_ok=True)
            return
        try:
            ids[k] = store_result(factory, r, origin="experiment", recording=rec, experiment=experiment)  # type: ignore[arg-type]
        except Exception as e:  # noqa: BLE001 - the experiment goes on; this trial is in its CSVs only
            ids[k] = None
            print(f"\nerror: trial {_label(r)} was not stored in {args.db}: {e}", file=sys.stderr)

    keep.ids = ids  # type: ignore[attr-defined]
    return keep


def _label(r: object) -> str:
    if isinstance(r, tuple):
        spec, msg = r
        return f"{spec.profile} {spec.arms} arm seed {spec.seed}: CRASHED ({msg.splitlines()[0][:40]})"
    m = r.metrics()  # type: ignore[attr-defined]
    return (
        f"{m['profile']} {m['arms']} arm seed {m['seed']}: {m['fragments_removed']}/{m['fragments_total']}"
        f" in {m['sim_seconds']:.0f} s"
    )


def _db_flags(p: argparse.ArgumentParser, what: str) -> None:
    from server.db import DEFAULT_DB

    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--db",
        default=str(DEFAULT_DB),
        help=f"store {what} in this SQLite file or PostgreSQL server (postgresql://user@host/db;"
        f" default {DEFAULT_DB}, the console's)",
    )
    g.add_argument("--no-db", action="store_true", help="keep nothing in a database")


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add this module's commands to the ``debride`` parser."""
    t = sub.add_parser("trial", help="run one trial on the simulated robot")
    t.add_argument("--arms", type=int, choices=(1, 2), default=2, help="1 (the left arm) or 2 (default)")
    t.add_argument("--fragments", type=int, default=6, help="fragments on the surface (default 6, as in the paper)")
    t.add_argument("--seed", type=int, default=0, help="trial seed: scene, per-trial errors, noise (default 0)")
    t.add_argument("--profile", choices=("paper", "fast"), default="paper", help="the paper's settings or ours")
    t.add_argument(
        "--set", action="append", metavar="K=V", help="override a config value, e.g. execution.max_step_m=0.05"
    )
    t.add_argument("--json", action="store_true", help="end with one line of JSON metrics")
    t.add_argument(
        "--calibration", help="calibration file (made and saved there if missing; default out/calibration.json)"
    )
    _db_flags(t, "the trial and its events, as they happen")
    t.set_defaults(func=cmd_trial)
    e = sub.add_parser("experiment", help="many trials: Table I, CSVs and a chart")
    e.add_argument("--arms", default="1,2", help="comma-separated arm counts (default 1,2)")
    e.add_argument(
        "--trials", type=int, default=10, help="trials per arm count and profile (default 10, as in the paper)"
    )
    e.add_argument("--fragments", type=int, default=6, help="fragments per trial (default 6)")
    e.add_argument("--seed", type=int, default=0, help="first seed; trials use seed, seed+1, ... (default 0)")
    e.add_argument("--profile", default="paper", help="paper, fast, or both: paper,fast (same seeds side by side)")
    e.add_argument("--set", action="append", metavar="K=V", help="override a config value for every trial")
    e.add_argument("--out", default="out/experiment", help="folder for the CSVs, table1.json and breakdown.png")
    e.add_argument("--jobs", type=int, default=1, help="trials run at once (default 1; compute is charged as measured)")
    e.add_argument("--calibration", help="calibration file (default out/calibration.json)")
    engine_flags(e)
    _db_flags(e, "every trial, with its events, as it ends,")
    e.set_defaults(func=cmd_experiment)


def engine_flags(p: argparse.ArgumentParser) -> None:
    """Where an experiment's trials run: processes on this machine, or Ray tasks."""
    p.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: --jobs processes here (default); ray: each trial a Ray task (Ray started here with"
        " --jobs CPUs, or the cluster at --address)",
    )
    p.add_argument("--address", help="with --engine ray: join the Ray cluster there (e.g. ray://head:10001 or auto)")
