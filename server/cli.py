"""The ``debride`` command line: look at the simulated world, and benchmark it.

debride scene  --seed S [--layout random|packed|edge] [--fragments N] [--json]
debride render --seed S --out DIR [--layout ...] [--fragments N] [--bracket left|right]
debride calibrate [--out FILE] ...
debride trial --arms {1,2} --fragments N --seed S --profile {paper,fast} [--set K=V ...] [--json]
debride experiment --arms 1,2 --trials N --seed S --profile P[,P] --out DIR [--set K=V ...]
debride serve [--host H] [--port P] [--viser-port V] [--db PATH]
debride db upgrade [--db PATH]
debride export trials|fragments|failures|events|table1 [--db PATH] [--trials IDS] [--profile P] [--arms N] ...
debride bench world|perception|estimation|planning|api|scene [...]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from autonomy.config import SimConfig
from autonomy.harness.rig_calibration import ERROR_POSES


def _scene_config(args: argparse.Namespace) -> SimConfig:
    base = SimConfig()
    return replace(base, scene=replace(base.scene, fragments=args.fragments, layout=args.layout))


def _add_scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="scene seed (default 0)")
    p.add_argument("--layout", choices=("random", "packed", "edge"), default="random")
    p.add_argument("--fragments", type=int, default=6, help="number of fragments (default 6, as in the paper)")


def cmd_scene(args: argparse.Namespace) -> int:
    from autonomy.sim.scene_gen import generate_scene

    scene = generate_scene(_scene_config(args).scene, args.seed)
    if args.json:
        print(
            json.dumps(
                {
                    "seed": scene.seed,
                    "receptacle": {"centre_m": scene.receptacle.centre, "size_m": scene.receptacle.size},
                    "fragments": [
                        {
                            "id": f.id,
                            "x_m": f.x,
                            "y_m": f.y,
                            "yaw_rad": f.yaw,
                            "height_m": f.height,
                            "outline_m": f.outline.tolist(),
                        }
                        for f in scene.fragments
                    ],
                }
            )
        )
    else:
        print(scene.describe())
    return 0


def cmd_render(args: argparse.Namespace) -> int:
    import cv2

    from autonomy.sim.world import SimWorld

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    world = SimWorld(_scene_config(args), seed=args.seed)
    if args.bracket:
        world.mount_bracket(args.bracket)
    frame = world.camera.capture()
    for name, img in (("left", frame.left), ("right", frame.right)):
        path = out / f"{name}.png"
        if not cv2.imwrite(str(path), img):
            print(f"error: could not write {path}", file=sys.stderr)
            return 1
        print(f"wrote {path} ({img.shape[1]}x{img.shape[0]})")
    print(world.scene.describe())
    return 0


BENCHMARKS = ("world", "perception", "estimation", "planning", "api", "scene")  # each bench/<name>.py has main(argv)


def cmd_bench(args: argparse.Namespace) -> int:
    import importlib

    main_of = importlib.import_module(f"bench.{args.what}").main
    return int(main_of(args.rest))


def cmd_calibrate(args: argparse.Namespace) -> int:
    """Calibrate the simulated rig, print the figures, save the calibration file."""
    from autonomy.geometry import pose_error
    from autonomy.harness.rig_calibration import calibrate_error_models, calibrate_sim_rig
    from autonomy.kinematics import ARMS
    from autonomy.perception.calibration import CalibrationError
    from autonomy.sim.world import SimWorld

    base = SimConfig()
    config = replace(base, rig=replace(base.rig, seed=args.rig_seed), scene=replace(base.scene, fragments=0))
    world = SimWorld(config, seed=0)
    try:
        calib = calibrate_sim_rig(world, views=args.views, progress=lambda m: print(f"  {m}", file=sys.stderr))
        took = (
            calibrate_error_models(world, calib, args.error_poses, progress=lambda m: print(f"  {m}", file=sys.stderr))
            if args.error_poses
            else {}
        )
    except CalibrationError as e:
        print(f"error: calibration failed: {e}", file=sys.stderr)
        return 1
    calib.save(args.out)
    print(f"camera pair {calib.camera_serial}: {calib.views} board views")
    print(f"  stereo reprojection error: {calib.reprojection_px:.3f} px RMS (target <= 0.3)")
    print(
        "  registration residuals (board fits): " + ", ".join(f"{k} {v:.3f} mm" for k, v in calib.residuals_mm.items())
    )
    # The sim knows the truth: show how close the registration came (not possible on a real rig).
    dp, dr = pose_error(calib.T_world_left, world.rig.left.T_world_camera)
    print(
        f"  camera-to-world vs the sim's truth: {dp * 1e3:.3f} mm, {np.degrees(dr):.3f} deg (target <= 0.5 mm, 0.1 deg)"
    )
    for arm in ARMS:
        dp, dr = pose_error(calib.T_world_rcm[arm], world.truth.T_world_rcm(arm))
        print(f"  {arm} arm base vs the sim's truth: {dp * 1e3:.3f} mm, {np.degrees(dr):.3f} deg")
    T_lr = np.linalg.inv(calib.T_world_rcm["left"]) @ calib.T_world_rcm["right"]
    print(f"  right base seen from the left base: {np.round(T_lr[:3, 3] * 1e3, 2).tolist()} mm")
    for arm in ARMS if took else ():
        b = np.asarray(calib.models[arm]["backlash_rad"])  # type: ignore[call-overload]
        n = int(took[f"{arm}_samples"])
        print(
            f"  {arm} arm error model: {n // 2} poses seen from both directions ({n} observations) in"
            f" {took[f'{arm}_wall_s']:.0f} s ({took[f'{arm}_sim_s']:.0f} s of robot time); backlash"
            f" {np.round(np.degrees(b[[0, 1, 3, 4, 5]]), 2).tolist()} deg (shoulder, elbow, roll, wrist, jaw),"
            f" {b[2] * 1e3:.2f} mm (insertion)"
        )
    print(f"wrote {args.out}")
    return 0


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
    if args.db:
        from server.db import open_db
        from server.store import run_and_store

        _, factory = open_db(args.db)
        tid, result = run_and_store(factory, spec, calib, config)
        print(f"stored as trial {tid} in {args.db}", file=sys.stderr)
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
    failed = {k: v for k, v in m["failures"].items() if v}
    print("  failure modes: " + (", ".join(f"{k} {v}" for k, v in failed.items()) if failed else "none"))
    for f in result.failures:
        print(f"    {f.t:7.2f} s {f.arm or '-':5s} {f.mode}: {f.detail}")
    if args.json:
        print(json.dumps(m))
    return 0


def cmd_serve(args: argparse.Namespace) -> int:
    """The REST API on the simulated robot (127.0.0.1 unless told otherwise)."""
    import uvicorn

    from server.api import Settings, create_app

    db = Path(args.db)
    viser_port = None if args.no_console else args.viser_port
    settings = Settings(
        db=db,
        tokens=db.parent / "tokens.json",
        calibration=args.calibration,
        viser_host=args.viser_host or args.host,
        viser_port=viser_port,
    )
    print(
        f"debride: the console at http://{args.host}:{args.port}/ (API docs at /docs), database {db}", file=sys.stderr
    )
    if viser_port is not None:
        print(f"debride: the 3D scene at http://{settings.viser_host}:{viser_port}/", file=sys.stderr)
    uvicorn.run(create_app(settings), host=args.host, port=args.port, workers=1, log_level=args.log_level)
    return 0


def cmd_db(args: argparse.Namespace) -> int:
    """Apply the database migrations (the server does this at start-up too)."""
    from server.db import current_revision, make_engine, upgrade

    engine = make_engine(args.db)
    before = current_revision(engine)
    upgrade(engine)
    print(f"{args.db}: schema {before or 'none'} -> {current_revision(engine)}")
    return 0


def _when(text: str | None, name: str) -> object:
    from datetime import UTC, datetime

    if text is None:
        return None
    try:
        d = datetime.fromisoformat(text)
    except ValueError:
        raise ValueError(
            f"--{name}: expected an ISO 8601 date or time (2026-12-16, 2026-12-16T10:00), got {text!r}"
        ) from None
    return d.astimezone(UTC).replace(tzinfo=None) if d.tzinfo else d


def cmd_export(args: argparse.Namespace) -> int:
    """Tidy CSV of stored trials (or Table I as JSON), offline, from the database file."""
    from autonomy.harness.report import table1
    from server.db import make_engine, sessions, upgrade
    from server.export import TrialFilter, export

    if not Path(args.db).exists():
        raise ValueError(f"no database at {args.db}: run a trial with --db, or start the server, first")
    try:
        ids = tuple(int(x) for x in args.trials.split(",")) if args.trials else ()
    except ValueError:
        raise ValueError(f"--trials: expected comma-separated trial ids, got {args.trials!r}") from None
    which = TrialFilter(ids, args.profile, args.arms, _when(args.since, "since"), _when(args.until, "until"))  # type: ignore[arg-type]
    engine = make_engine(args.db)
    upgrade(engine)
    with sessions(engine)() as s:
        if args.what == "table1":
            done = [t.metrics for t in s.scalars(which.trials()) if t.status == "done" and t.metrics]
            text = json.dumps(table1(done), indent=2) + "\n"
        else:
            text = export(s, args.what, which)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
        print(f"wrote {args.out}", file=sys.stderr)
    else:
        sys.stdout.write(text)
    return 0


def _progress(done: int, total: int, label: str) -> None:
    width = 30
    filled = int(width * done / max(total, 1))
    end = "\n" if done == total else ""
    print(
        f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total} {label[:60]:60s}",
        end=end,
        file=sys.stderr,
        flush=True,
    )


def _run_one(job: tuple) -> object:  # type: ignore[type-arg]
    """One trial of an experiment; a trial that crashes comes back as (spec, error) so that the others are kept."""
    import traceback

    from autonomy.harness.trial import TrialSpec, run_trial
    from autonomy.perception.calibration import StereoCalibration

    spec_args, calib_path = job
    spec = TrialSpec(*spec_args)
    config = spec.config()
    serial = f"sim-stereo-{config.sim.rig.seed}"
    try:
        return run_trial(spec, StereoCalibration.load(calib_path, serial), config=config)
    except Exception as e:  # noqa: BLE001 - reported with its traceback, the experiment goes on
        return (spec, f"{type(e).__name__}: {e}\n{traceback.format_exc()}")


def cmd_experiment(args: argparse.Namespace) -> int:
    """Many trials: Table I beside the paper's, tidy CSVs and a chart of the time breakdown."""
    from autonomy.harness.report import breakdown_chart, format_table1, table1, write_csvs
    from autonomy.harness.rig_calibration import DEFAULT_CALIBRATION, load_or_calibrate
    from autonomy.harness.trial import TrialSpec
    from autonomy.perception.calibration import CalibrationError

    try:
        arms = [int(a) for a in args.arms.split(",")]
    except ValueError:
        print(f"error: --arms takes a comma-separated list of 1 and 2, got {args.arms!r}", file=sys.stderr)
        return 2
    profiles = args.profile.split(",")
    if args.trials < 1:
        print("error: --trials must be at least 1", file=sys.stderr)
        return 2
    specs = [
        TrialSpec(a, args.fragments, args.seed + k, p, tuple(args.set or ()))
        for p in profiles
        for a in arms
        for k in range(args.trials)
    ]
    calib_path = Path(args.calibration or DEFAULT_CALIBRATION)
    try:
        load_or_calibrate(calib_path, specs[0].config(), _say)
    except CalibrationError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    jobs = [((s.arms, s.fragments, s.seed, s.profile, s.overrides), str(calib_path)) for s in specs]
    results = []
    _progress(0, len(jobs), "starting")
    if args.jobs > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(args.jobs) as pool:
            for k, r in enumerate(pool.map(_run_one, jobs)):
                results.append(r)
                _progress(k + 1, len(jobs), _label(r))
    else:
        for k, job in enumerate(jobs):
            r = _run_one(job)
            results.append(r)
            _progress(k + 1, len(jobs), _label(r))
    crashed = [r for r in results if isinstance(r, tuple)]
    results = [r for r in results if not isinstance(r, tuple)]
    metrics = [r.metrics() for r in results]  # type: ignore[attr-defined]
    groups = table1(metrics)
    print(format_table1(groups))
    out = Path(args.out)
    paths = write_csvs(results, out)  # type: ignore[arg-type]
    chart = out / "breakdown.png"
    breakdown_chart(groups, chart)
    (out / "table1.json").write_text(json.dumps(groups, indent=1, default=float))
    written = [*paths, chart, out / "table1.json"]
    if crashed:
        errors = out / "errors.txt"
        errors.write_text("\n\n".join(f"{s.arms} arm(s), seed {s.seed}, {s.profile}: {msg}" for s, msg in crashed))
        written.append(errors)
        for s, msg in crashed:
            print(
                f"error: trial {s.profile} {s.arms} arm seed {s.seed} crashed: {msg.splitlines()[0]}", file=sys.stderr
            )
    for p in written:
        print(f"wrote {p}")
    return 1 if crashed else 0


def _label(r: object) -> str:
    if isinstance(r, tuple):
        spec, msg = r
        return f"{spec.profile} {spec.arms} arm seed {spec.seed}: CRASHED ({msg.splitlines()[0][:40]})"
    m = r.metrics()  # type: ignore[attr-defined]
    return (
        f"{m['profile']} {m['arms']} arm seed {m['seed']}: {m['fragments_removed']}/{m['fragments_total']}"
        f" in {m['sim_seconds']:.0f} s"
    )


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="debride", description="Supervised autonomous debridement on a simulated Raven II."
    )
    sub = p.add_subparsers(dest="command", required=True)
    s = sub.add_parser("scene", help="print a seeded scene")
    _add_scene_args(s)
    s.add_argument("--json", action="store_true", help="print the scene as JSON")
    s.set_defaults(func=cmd_scene)
    r = sub.add_parser("render", help="write the left and right camera images of a seeded scene")
    _add_scene_args(r)
    r.add_argument("--out", required=True, help="folder for left.png and right.png")
    r.add_argument("--bracket", choices=("left", "right"), help="mount the checkerboard bracket on an arm")
    r.set_defaults(func=cmd_render)
    c = sub.add_parser("calibrate", help="calibrate the stereo pair and register the world and arm bases")
    c.add_argument("--out", default="calibration.json", help="calibration file to write (default calibration.json)")
    c.add_argument("--rig-seed", type=int, default=2014, help="which simulated rig (default 2014)")
    c.add_argument("--views", type=int, default=15, help="checkerboard views for stereo calibration (default 15)")
    c.add_argument(
        "--error-poses",
        type=int,
        default=ERROR_POSES,
        help=f"poses per arm to learn the kinematic error from (0: skip; default {ERROR_POSES})",
    )
    c.set_defaults(func=cmd_calibrate)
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
    t.add_argument("--db", help="store the trial and its events, as they happen, in this SQLite file")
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
    e.set_defaults(func=cmd_experiment)
    v = sub.add_parser("serve", help="serve the REST API: trials, supervision, e-stop and exports")
    v.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    v.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    v.add_argument("--db", default="out/debride.sqlite", help="SQLite file (default out/debride.sqlite)")
    v.add_argument("--calibration", help="calibration file (default out/calibration.json; made if missing)")
    v.add_argument("--viser-port", type=int, default=8080, help="the 3D console's port (default 8080)")
    v.add_argument("--viser-host", help="address the 3D console binds (default: as --host)")
    v.add_argument("--no-console", action="store_true", help="serve the API and page without the 3D console")
    v.add_argument("--log-level", default="warning", choices=("debug", "info", "warning", "error"))
    v.set_defaults(func=cmd_serve)
    d = sub.add_parser("db", help="the trial database")
    d.add_argument("action", choices=("upgrade",), help="upgrade: apply the migrations")
    d.add_argument("--db", default="out/debride.sqlite", help="SQLite file (default out/debride.sqlite)")
    d.set_defaults(func=cmd_db)
    x = sub.add_parser("export", help="tidy CSV of stored trials, fragments, failures or events; Table I as JSON")
    x.add_argument("what", choices=("trials", "fragments", "failures", "events", "table1"))
    x.add_argument("--db", default="out/debride.sqlite", help="SQLite file (default out/debride.sqlite)")
    x.add_argument("--trials", help="comma-separated trial ids (default: all)")
    x.add_argument("--profile", help="only trials of this profile")
    x.add_argument("--arms", type=int, choices=(1, 2), help="only trials with this many arms")
    x.add_argument("--since", help="only trials created at or after this UTC date or time (ISO 8601)")
    x.add_argument("--until", help="only trials created before this UTC date or time (ISO 8601)")
    x.add_argument("--out", help="file to write (default: standard output)")
    x.set_defaults(func=cmd_export)
    b = sub.add_parser("bench", help="run a benchmark", add_help=True)
    b.add_argument("what", choices=BENCHMARKS, help="which benchmark")
    b.add_argument("rest", nargs=argparse.REMAINDER, help="options of the benchmark (see debride bench world --help)")
    b.set_defaults(func=cmd_bench)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "fragments", 0) is not None and getattr(args, "fragments", 0) < 0:
        parser.error("--fragments must be >= 0")
    try:
        return int(args.func(args))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
