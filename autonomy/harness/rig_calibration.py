"""The calibration procedure on the simulated rig: what a technician does before trials.

1. hold a checkerboard in view at many poses (stereo calibration);
2. lay the world board at its mark on the worksurface (defines the world frame);
3. mount the bracket on each arm in turn (registers each arm base, and so the transform
   between the two bases, through the cameras).

The arms are parked out of the way first. This module wires the sim to perception, as the CLI
and the trial runner do; perception itself never sees the sim.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np

from autonomy.camera import nominal_pair_poses
from autonomy.config import Config
from autonomy.geometry import exp_so3, invert, make
from autonomy.kinematics import ARMS, ArmSide, random_grasp, reach_grasp
from autonomy.perception.calibration import (
    Board,
    CalibrationError,
    StereoCalibration,
    calibrate_stereo,
    register_arm,
    register_world,
)
from autonomy.perception.relief import RELIEF, dense_bias
from autonomy.perception.stereo import DenseStereo
from autonomy.ports import ArmsHalted
from autonomy.scene import (
    BRACKET_BOARD_SQUARE_M,
    BRACKET_BOARD_SQUARES,
    WORLD_BOARD_SQUARE_M,
    WORLD_BOARD_SQUARES,
    bracket_pose,
    nominal_mount,
    world_board_pose,
)
from autonomy.sim.world import SimWorld

STEREO_BOARD = Board((9, 7), 0.006)
WORLD_BOARD = Board(WORLD_BOARD_SQUARES, WORLD_BOARD_SQUARE_M)
BRACKET_BOARD = Board(BRACKET_BOARD_SQUARES, BRACKET_BOARD_SQUARE_M)
PARK_TIPS = {"left": (-0.085, 0.07, 0.07), "right": (0.085, 0.07, 0.07)}
# Poses per arm for the learned error model: 120 hold 10 cm of travel to 0.8 deg and 0.5 mm
# (80 gave 0.95 deg; `debride bench estimation --poses N`), for about 8 min of robot time per arm.
ERROR_POSES = 120

Progress = Callable[[str], None]


def stereo_views(n: int, seed: int = 0) -> list[np.ndarray]:
    """T_world_board of n calibration-board poses spread over the view, tilted up to ~25 deg."""
    rng = np.random.default_rng([seed, 51])
    w, h = STEREO_BOARD.squares[0] * STEREO_BOARD.square_m, STEREO_BOARD.squares[1] * STEREO_BOARD.square_m
    out = []
    grid = [(x, y) for y in (-0.045, -0.008, 0.03) for x in (-0.04, 0.0, 0.04)]
    for k in range(n):
        cx, cy = grid[k % len(grid)]
        cx += rng.uniform(-0.005, 0.005)
        cy += rng.uniform(-0.005, 0.005)
        z = rng.uniform(0.02, 0.06)
        tilt = np.deg2rad(rng.uniform(-25, 25, 2))
        R = exp_so3([tilt[0], tilt[1], rng.uniform(-0.4, 0.4)])
        centre = np.array([cx, cy, z])
        out.append(make(R, centre - R @ np.array([w / 2, h / 2, 0.0])))
    return out


def park_arms(world: SimWorld) -> None:
    """Move both arms out of the cameras' way (jaw tips up at the back corners)."""
    for arm in ARMS:
        x, y, z = PARK_TIPS[arm]
        found = reach_grasp(arm, world.arms[arm].T_world_rcm, x, y, np.pi / 2, z)
        if found is None:
            raise CalibrationError(f"cannot park the {arm} arm")
        world.arms[arm].move(found[1])
    world.clock.wait_until_still()


def calibrate_sim_rig(world: SimWorld, views: int = 15, progress: Progress | None = None) -> StereoCalibration:
    """Run the whole calibration procedure on a simulated rig (an empty worksurface is best)."""
    say = progress or (lambda _msg: None)
    park_arms(world)
    pairs = []
    for k, T in enumerate(stereo_views(views)):
        world.show_board(T, STEREO_BOARD.squares, STEREO_BOARD.square_m)
        f = world.camera.capture()
        pairs.append((f.left, f.right))
        say(f"stereo view {k + 1}/{views}")
    calib = calibrate_stereo(pairs, STEREO_BOARD, world.camera.serial)
    say(f"stereo calibration: {calib.views} views, reprojection {calib.reprojection_px:.3f} px")
    world.show_board(world_board_pose(), WORLD_BOARD.squares, WORLD_BOARD.square_m)
    f = world.camera.capture()
    design_left, _ = nominal_pair_poses(world.config.camera)
    register_world(calib, f.left, f.right, WORLD_BOARD, world_board_pose(), design_left)
    say(f"world registered (board fit {calib.residuals_mm['world']:.3f} mm RMS)")
    for arm in ARMS:
        world.mount_bracket(arm)
        f = world.camera.capture()
        register_arm(
            calib,
            arm,
            f.left,
            f.right,
            BRACKET_BOARD,
            bracket_pose(world.config.rig, arm),
            nominal_mount(world.config.rig, arm),
        )
        say(f"{arm} arm base registered (board fit {calib.residuals_mm[arm]:.3f} mm RMS)")
    world.mount_bracket(None)
    return calib


def collect_error_samples(
    world: SimWorld,
    calib: StereoCalibration,
    arm: ArmSide,
    poses: int,
    seed: int = 0,
    progress: Progress | None = None,
    frames: int = 3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drive one arm through the workspace and observe it: (q_encoder, q_observed, approach).

    Each pose is visited twice, arriving once with every joint moving one way and once the
    other way (a random sign per joint), so that backlash can be told from the systematic
    error. q_observed are the joints that reproduce the detected gripper pose through the
    registered base, averaged over ``frames`` camera frames (the arm stands still; each frame's
    sensor noise is its own). Poses where the marks are not seen are skipped.
    """
    from autonomy.config import PerceptionConfig
    from autonomy.kinematics import ik_nearest
    from autonomy.perception.colour import ColourImage
    from autonomy.perception.markers import detect_gripper

    say = progress or (lambda _msg: None)
    rng = np.random.default_rng([seed, 71, ARMS.index(arm)])
    cfg = PerceptionConfig()
    other: ArmSide = "right" if arm == "left" else "left"
    x, y, z = PARK_TIPS[other]
    found = reach_grasp(other, world.arms[other].T_world_rcm, x, y, np.pi / 2, z)
    if found is not None:
        world.arms[other].move(found[1])
    T_reg = calib.T_world_rcm[arm]
    step = np.array([0.02, 0.02, 0.003, 0.05, 0.05, 0.05])
    q_enc, q_obs, approach = [], [], []
    done = 0
    while done < poses:
        box = (-0.06, 0.02) if arm == "left" else (-0.02, 0.06)
        _, q = random_grasp(arm, T_reg, rng, (*box, -0.06, 0.06), (0.005, 0.05))
        s = rng.choice([-1.0, 1.0], 6)
        pair = []
        for sign in (1.0, -1.0):
            try:
                world.arms[arm].follow(np.array([q - sign * s * step, q]))
            except ValueError:
                break
            world.clock.wait_until_still()
            qe = world.arms[arm].joints()
            seen = []
            for _ in range(frames):
                frame = world.camera.capture()
                left, right = ColourImage(frame.left, cfg.downscale), ColourImage(frame.right, cfg.downscale)
                det = detect_gripper(left, right, calib, arm, cfg)
                if det.T_world_gripper is not None:
                    seen.append(ik_nearest(invert(T_reg) @ det.T_world_gripper, arm, qe))
            if not seen:
                break
            pair.append((qe, np.mean(seen, axis=0), sign * s))
        if len(pair) == 2:
            for a, b, c in pair:
                q_enc.append(a)
                q_obs.append(b)
                approach.append(c)
            done += 1
            if done % 5 == 0 or done == poses:  # [k/n]: the whole calibration's share done, for a progress bar
                k = done + (poses if arm == "right" else 0)
                say(f"{arm} arm: {done}/{poses} poses observed [{k}/{2 * poses}]")
    return np.array(q_enc), np.array(q_obs), np.array(approach)


def _levelled(calib: StereoCalibration, config: Config, path: Path, say: Progress) -> StereoCalibration:
    """The calibration with its dense stereo levelled: one made before that was measured is
    levelled now (on the bare rig) and saved to ``path`` again."""
    if calib.dense_offset_m is None:
        say(f"{path} has no dense stereo levelling: levelling on the bare worksurface")
        level_dense_stereo(_bare_world(config), calib, say)
        calib.save(path)
    return calib


def _bare_world(config: Config) -> SimWorld:
    """The rig with nothing on its worksurface, which is flat: where it is calibrated."""
    return SimWorld(
        replace(config.sim, scene=replace(config.sim.scene, fragments=0, healthy=0, surface="flat")), seed=0
    )


def level_dense_stereo(world: SimWorld, calib: StereoCalibration, progress: Progress | None = None) -> None:
    """Measure dense stereo's height bias on the bare, flat worksurface (the arms parked, no
    board), where the world frame puts z = 0; a survey of the relief takes it off."""
    park_arms(world)
    world.show_board(None)
    world.mount_bracket(None)
    f = world.camera.capture()
    calib.dense_offset_m = dense_bias(DenseStereo(calib, scale=RELIEF.scale), f.left, f.right, RELIEF.fragment_area_m)
    if progress is not None:
        progress(f"dense stereo levelled on the bare worksurface (its bias {calib.dense_offset_m * 1e3:+.2f} mm)")


def calibrate_error_models(
    world: SimWorld,
    calib: StereoCalibration,
    poses: int = ERROR_POSES,
    progress: Progress | None = None,
    frames: int = 3,
) -> dict[str, float]:
    """Learn each arm's systematic error and store the models in the calibration.

    Returns how much it took: samples and seconds (wall clock) per arm, and sim seconds.
    """
    import time

    from autonomy.estimation import fit_joint_error_model

    out: dict[str, float] = {}
    for arm in ARMS:
        t0, s0 = time.perf_counter(), world.t
        qe, qo, ap = collect_error_samples(world, calib, arm, poses, progress=progress, frames=frames)
        model = fit_joint_error_model(arm, qe, qo, ap, frames=frames)
        calib.models[arm] = model.to_dict()
        out[f"{arm}_samples"] = float(len(qe))
        out[f"{arm}_wall_s"] = time.perf_counter() - t0
        out[f"{arm}_sim_s"] = world.t - s0
    park_arms(world)
    return out


DEFAULT_CALIBRATION = Path("out") / "calibration.json"
KNOWN_RIGS = Path(__file__).resolve().parents[1] / "data" / "rigs"  # calibrations shipped, one per rig
CACHE_ENV = "DEBRIDE_RIG_CACHE"  # a folder of rig calibrations kept across checkouts; "off": none


def rig_cache() -> Path | None:
    """Where calibrations made here are kept for the next server or checkout (None: nowhere)."""
    where = os.environ.get(CACHE_ENV, "")
    if where == "off":
        return None
    return Path(where) if where else Path.home() / ".cache" / "debride" / "rigs"


def cached_calibration(config: Config) -> tuple[StereoCalibration, Path] | None:
    """The rig's calibration kept for its identity (camera serial, from the rig's seed, and image
    size): made here before (the cache) or shipped for the default rig; None when there is none,
    or when the cache is off."""
    if rig_cache() is None:
        return None
    serial, size = rig_identity(config)
    name = f"{serial}-{size[0]}x{size[1]}.json"
    for folder in (rig_cache(), KNOWN_RIGS):
        f = folder / name  # type: ignore[operator]
        if f.exists():
            try:
                calib = StereoCalibration.load(f, serial, size)
            except (CalibrationError, ValueError, OSError):
                continue
            if all(arm in calib.models for arm in ARMS):
                return calib, f
    return None


def _keep(calib: StereoCalibration, config: Config) -> None:
    """Keep a calibration just made in the cache, for this rig's next first start."""
    folder = rig_cache()
    if folder is None:
        return
    serial, size = rig_identity(config)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        calib.save(folder / f"{serial}-{size[0]}x{size[1]}.json")
    except OSError:
        pass  # a cache that cannot be written is only slower next time


def rig_identity(config: Config) -> tuple[str, tuple[int, int]]:
    """The camera pair's serial and image size a calibration must have been made for."""
    return f"sim-stereo-{config.sim.rig.seed}", (config.sim.camera.width, config.sim.camera.height)


def load_or_calibrate(
    path: Path | str | None,
    config: Config,
    progress: Progress | None = None,
    poses: int | None = None,
    stop: Callable[[], bool] | None = None,
    tap: Callable[[SimWorld, float], None] | None = None,
) -> StereoCalibration:
    """The rig's calibration from ``path``, or made now on an empty copy of the rig and saved there.

    ``stop``: polled at every servo tick of the calibration's motions; True halts the arms there
    and raises ``ArmsHalted`` (nothing is saved). ``tap``: told after every servo tick (a benchmark)."""
    told = progress or (lambda _m: None)

    def say(message: str) -> None:  # the board views move no arm: the stop is seen between them too
        if stop is not None and stop():
            raise ArmsHalted("the calibration was stopped")
        told(message)

    p = Path(path) if path is not None else DEFAULT_CALIBRATION
    if p.exists():
        calib = StereoCalibration.load(p, *rig_identity(config))
        if all(arm in calib.models for arm in ARMS):
            return _levelled(calib, config, p, say)
        say(f"{p} has no kinematic error models: calibrating again")
    else:
        kept = cached_calibration(config)
        if kept is not None:  # this rig was calibrated before (or ships calibrated): the same numbers
            calib, source = kept
            say(f"the rig's calibration for {calib.camera_serial}, from {source}; saved to {p}")
            p.parent.mkdir(parents=True, exist_ok=True)
            calib.save(p)
            return _levelled(calib, config, p, say)
    say(f"calibrating the rig (once; saved to {p}) ...")
    world = _bare_world(config)
    world.arm_group().halt_when(stop)
    if tap is not None:
        world.tap = lambda t: tap(world, t)
    calib = calibrate_sim_rig(world, progress=say)
    calibrate_error_models(world, calib, ERROR_POSES if poses is None else poses, progress=say)
    level_dense_stereo(world, calib, say)
    p.parent.mkdir(parents=True, exist_ok=True)
    calib.save(p)
    if poses is None:  # the full calibration: kept for this rig's next first start
        _keep(calib, config)
    return calib
