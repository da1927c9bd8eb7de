"""Every tunable, as frozen dataclasses with the paper's value or a documented source as default.

A :class:`Config` is stored with each trial. Named profiles (``paper``, ``fast``) are functions
of the defaults; a researcher overrides any field with ``section.field=value`` strings, e.g.
``execution.max_step_m=0.05`` or ``sim.cables.hysteresis_rad=[0.004,0.004,0.0005,0.01,0.01,0.01]``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from autonomy.fault_config import ARM_NAMES, GLARE_TINTS, FaultConfig  # noqa: F401 - a section of Config, in its own module
from autonomy.overrides import with_overrides  # noqa: F401 - the text overrides of any config, in their own module

Vec6 = tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class ServoConfig:
    """Arm motion limits (Raven II software: 3 rad/s, 1 rad/s^2 on rotary joints).

    Insertion limits are in m/s and m/s^2. ``tip_speed_mps`` caps the gripper origin speed.
    ``corner_blend_s``: at a waypoint the path may turn only as fast as the acceleration limit
    allows within this time (the servo's corner smoothing). ``step_s``: simulation step.
    """

    velocity_max: Vec6 = (3.0, 3.0, 0.15, 3.0, 3.0, 3.0)
    accel_max: Vec6 = (1.0, 1.0, 0.2, 1.0, 1.0, 1.0)
    tip_speed_mps: float = 0.05
    grasp_speed_rps: float = 3.0
    corner_blend_s: float = 0.05
    step_s: float = 0.005


@dataclass(frozen=True)
class CableConfig:
    """Cable-driven kinematic error of a Raven arm (preset ``raven``).

    Magnitudes are chosen so that raw forward kinematics is off by 1-2.5 cm at the tip (Mahler
    et al. 2014 measured 2.6 cm and 20.6 deg before calibration), with an error that varies
    smoothly over the workspace (learnable), direction-dependent backlash (1-2 mm at the tip),
    a per-trial offset and a slow drift (so offline calibration alone never suffices), and a
    small per-reading encoder noise. Joint order: shoulder, elbow, insertion, roll, wrist, jaw.
    """

    systematic_rad: Vec6 = (0.034, 0.034, 0.004, 0.20, 0.16, 0.12)
    systematic_features: int = 4
    systematic_frequency: float = 0.10  # spatial frequency scale per joint range (smoothness)
    hysteresis_rad: Vec6 = (0.0035, 0.0035, 0.0004, 0.008, 0.008, 0.008)
    trial_offset_rad: Vec6 = (0.012, 0.012, 0.002, 0.03, 0.03, 0.03)
    drift_rad: Vec6 = (0.003, 0.003, 0.0005, 0.01, 0.01, 0.01)
    drift_timescale_s: float = 120.0
    reading_noise_rad: Vec6 = (2e-5, 2e-5, 5e-6, 1e-4, 1e-4, 1e-4)
    # The split between the arm's proximal joints (shoulder, elbow, insertion: most of the tip's
    # position error) and its distal ones (roll, wrist, jaw: most of its orientation error):
    # every error term of the distal joints but the reading noise is scaled by this (up to 4, four
    # times the orientation error a real Raven shows raw). 1 (the default) puts about 18 of
    # 20 degrees of orientation error in the distal joints (see the README's fidelity section).
    distal_scale: float = 1.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.distal_scale <= 4.0:
            raise ValueError(f"sim.cables.distal_scale must be within 0..4, got {self.distal_scale}")


_ZERO6: Vec6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def cable_preset(name: str) -> CableConfig:
    """``raven``: the default, a cable-driven Raven II; ``ideal``: no kinematic error at all."""
    if name == "raven":
        return CableConfig()
    if name == "ideal":
        return CableConfig(
            systematic_rad=_ZERO6,
            hysteresis_rad=_ZERO6,
            trial_offset_rad=_ZERO6,
            drift_rad=_ZERO6,
            reading_noise_rad=_ZERO6,
        )
    raise ValueError(f"unknown cable preset {name!r}: choose 'raven' or 'ideal'")


@dataclass(frozen=True)
class CameraConfig:
    """The stereo pair of the paper: Prosilica GC1290C, 6 mm lenses, 4.68 cm baseline.

    1280x960 pixels of 3.75 um: focal length 6 mm / 3.75 um = 1600 px. Misalignment,
    principal-point offset and lens distortion are drawn once per rig and must be recovered by
    calibration. ``noise_sigma`` is the sensor noise in grey levels.
    """

    width: int = 1280
    height: int = 960
    focal_mm: float = 6.0
    pixel_um: float = 3.75
    baseline_m: float = 0.0468
    height_m: float = 0.29
    centre_xy_m: tuple[float, float] = (0.0, -0.008)
    misalignment_deg: float = 0.5
    principal_offset_px: float = 8.0
    distortion_k1: float = -0.08
    distortion_k2: float = 0.05
    distortion_p: float = 0.0005
    noise_sigma: float = 2.0
    frame_rate_hz: float = 10.0
    latency_s: float = 0.03
    latency_jitter_s: float = 0.0  # extra latency per frame, uniform in [0, this), seeded [s]

    def __post_init__(self) -> None:
        if not (0 <= self.latency_s < np.inf and 0 <= self.latency_jitter_s < np.inf):
            raise ValueError(
                f"camera latency_s and latency_jitter_s must be finite and >= 0, got {self.latency_s}, {self.latency_jitter_s}"
            )

    @property
    def focal_px(self) -> float:
        return self.focal_mm * 1e-3 / (self.pixel_um * 1e-6)


@dataclass(frozen=True)
class RigConfig:
    """The physical set-up, fixed across trials: arm mounts and their imprecision.

    ``rcm_left_m`` and ``rcm_left_rotvec`` give the nominal pose of the left arm's RCM frame in
    the world (found by maximising the joint-limit margin over the fragment area and the
    receptacle; see tests/test_kinematics.py). The right arm is the mirror image in x.
    The true mounts differ by ``mount_error_m`` and ``mount_error_deg`` (standard deviations),
    drawn from ``seed``: the bases are not precisely placed relative to each other.
    """

    seed: int = 2014
    rcm_left_m: tuple[float, float, float] = (-0.10634, 0.06595, 0.09)
    rcm_left_rotvec: tuple[float, float, float] = (-0.02376, -2.76807, -0.01731)
    mount_error_m: float = 0.004
    mount_error_deg: float = 2.0


SURFACES = ("flat", "cavity")


@dataclass(frozen=True)
class SceneConfig:
    """Worksurface, receptacle and the seeded fragment layout (the paper: six foam fragments).

    ``layout``: ``random`` (separated), ``packed`` (some touching pairs: the paper's lumping
    case), ``edge`` (some fragments at the border of the fragment area) or ``clutter`` (every
    second fragment lies partly on top of another: 30-50% of it over the one under it).
    """

    fragments: int = 6  # diseased fragments: the ones to remove
    healthy: int = 0  # healthy tissue fragments besides them, to leave where they are
    # Healthy tissue's top: the same red, paler. Its HSV saturation (0-255) is drawn per fragment
    # (mean, spread); the diseased tissue's is 208. The tails come near, so a classifier errs at times.
    healthy_saturation: tuple[float, float] = (150.0, 12.0)
    layout: str = "random"
    fragment_area_m: tuple[float, float, float, float] = (-0.06, 0.06, 0.005, 0.06)
    size_range_m: tuple[float, float] = (0.008, 0.020)
    height_range_m: tuple[float, float] = (0.003, 0.008)
    min_gap_m: float = 0.004
    receptacle_centre_m: tuple[float, float] = (0.0, -0.05)
    receptacle_size_m: tuple[float, float] = (0.11, 0.07)
    receptacle_wall_height_m: float = 0.012
    receptacle_wall_thickness_m: float = 0.003
    worksurface_m: tuple[float, float, float, float] = (-0.15, 0.15, -0.12, 0.12)
    # ``flat`` (z = 0) or ``cavity``: a curved, tilted floor under the fragments with walls
    # beside and behind it (``autonomy.sim.cavity``), seeded per scene.
    surface: str = "flat"
    cavity_tilt_deg: float = 10.0  # the floor's tilt is drawn in [0.5, 1] times this
    cavity_depth_m: float = 0.005  # how far the bowl rises from its middle to the fragment area's edges
    cavity_wall_m: float = 0.02  # the walls' height beside and behind the fragment area

    def __post_init__(self) -> None:
        if self.layout == "clutter" and self.healthy > (self.fragments + self.healthy + 1) // 2:
            raise ValueError(
                f"in clutter half the fragments lie on others and healthy tissue never does: at most"
                f" {(self.fragments + self.healthy + 1) // 2} of {self.fragments + self.healthy} may be healthy,"
                f" got {self.healthy}"
            )
        if self.surface not in SURFACES:
            raise ValueError(f"sim.scene.surface must be one of {', '.join(SURFACES)}, got {self.surface!r}")
        if not (
            0.0 <= self.cavity_tilt_deg <= 20.0
            and 0.0 <= self.cavity_depth_m <= 0.02
            and 0.0 <= self.cavity_wall_m <= 0.04
        ):
            raise ValueError(
                "the cavity's tilt is 0-20 deg, its depth 0-0.02 m and its walls 0-0.04 m high, got "
                f"{self.cavity_tilt_deg:g} deg, {self.cavity_depth_m:g} m and {self.cavity_wall_m:g} m"
            )
        mean, spread = self.healthy_saturation
        if not (0.0 <= mean <= 255.0 and 0.0 <= spread < np.inf):
            raise ValueError(
                "sim.scene.healthy_saturation is (mean, spread) of an HSV saturation: a mean in 0-255"
                f" and a spread >= 0, got ({mean:g}, {spread:g})"
            )


@dataclass(frozen=True)
class GraspConfig:
    """Grasp physics decided by geometry at the true jaw pose.

    A fragment is captured when at least ``capture_fraction`` of its volume lies in the region
    the closing jaws sweep; below ``lift_fraction`` it slips out on lifting (pickup failure);
    below ``secure_fraction`` its grip wears off with carried distance, ``slip_m_per_fraction``
    metres of travel per unit of fraction above ``lift_fraction`` (drop en route). Static cling
    (the paper saw it) holds a released fragment for ``cling_distance_m`` of travel, with
    probability ``cling_probability`` per release.
    """

    capture_fraction: float = 0.02
    lift_fraction: float = 0.12
    secure_fraction: float = 0.30
    slip_m_per_fraction: float = 0.8
    lift_height_m: float = 0.004
    cling_probability: float = 0.01
    cling_distance_m: float = 0.02
    sample_spacing_m: float = 0.0008


@dataclass(frozen=True)
class SimConfig:
    """The simulated world."""

    servo: ServoConfig = field(default_factory=ServoConfig)
    cables: CableConfig = field(default_factory=CableConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    rig: RigConfig = field(default_factory=RigConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)
    grasp: GraspConfig = field(default_factory=GraspConfig)


@dataclass(frozen=True)
class PerceptionConfig:
    """Colour thresholds (OpenCV HSV: H in 0-180) and the geometry of the detectors.

    As in the paper, each colour has a known HSV range under the workspace lighting: red for
    the fragments, one colour per jaw finger for the marks. Detection runs at 1/``downscale``
    resolution and centroids are refined at full resolution with soft (saturation) weights.
    """

    fragment_hue: tuple[int, int] = (172, 8)  # wraps through 0
    fragment_top_value: tuple[float, float] = (160.0, 185.0)  # brightness ramp: lit top, not shaded sides
    mark_hues: tuple[tuple[str, int, int], ...] = (
        ("yellow", 18, 34),
        ("green", 50, 75),
        ("cyan", 82, 100),
        ("blue", 102, 125),
    )
    min_saturation: int = 100
    # Tissue: diseased above this HSV saturation (0-255) of a fragment's top, healthy below,
    # with a logistic confidence of this width (``autonomy.perception.tissue``).
    tissue_saturation_split: float = 185.0
    tissue_saturation_width: float = 4.0

    def __post_init__(self) -> None:
        if not self.stack_split_m > 0.0:
            raise ValueError(f"perception.stack_split_m must be > 0, got {self.stack_split_m:g}")
        if not (0.0 <= self.tissue_saturation_split <= 255.0 and 0.0 < self.tissue_saturation_width < np.inf):
            raise ValueError(
                "perception.tissue_saturation_split must be in 0-255 and tissue_saturation_width positive,"
                f" got {self.tissue_saturation_split:g} and {self.tissue_saturation_width:g}"
            )

    min_value: int = 60
    downscale: int = 2
    min_fragment_area_px: int = 120  # full-resolution pixels
    min_mark_area_px: int = 12
    lump_solidity: float = 0.92  # below this a red region is examined for touching fragments
    stack_split_m: float = 0.0025  # ... and is two tops, one on another, when its outline's heights part by this
    occlusion_offset_px: float = 12.0  # the paper's reference point: this far above the lower bound
    max_row_error_px: float = 3.0  # rectified rows of a left-right match must agree this well
    height_range_m: tuple[float, float] = (-0.005, 0.045)  # where fragments can be (above the surface)
    receptacle_margin_m: float = 0.004
    refine_gripper_in_pixels: bool = True  # fit the gripper pose to the marks' pixels in both views


@dataclass(frozen=True)
class ExecutionConfig:
    """How the arms carry out their tasks: MPC steps, tolerances, recovery, time accounting.

    Defaults are the paper's: replan after at most 2.5 cm of tip travel with the adjustment
    estimator (the 1 mm safety margin lives in :class:`PlanningConfig`). ``step_policy``
    ``uncertainty`` (ours) travels until the estimator's predicted tip error would exceed
    ``step_sigma_m``, never less than ``min_step_m`` nor more than ``max_step_m``.
    ``compute_charge`` ``fixed`` charges constant compute times instead of the measured ones,
    so that a trial replays exactly (tests); ``jitter`` draws them from the trial's seed around
    each stage's measured (median, p95), so that seeds vary the event order and still replay. Poses are reached when the estimate is within the
    stage's tolerance: ``via_tol_m`` above a fragment and when lifting, ``grasp_tol_m`` at the
    grasp, ``drop_tol_m`` over the receptacle, and ``tol_deg`` everywhere. With ``overlap``
    (ours) an arm whose step ended looks, plans and moves again while the other arm still
    moves, whenever their paths' swept volumes keep the arms' margin whatever the timing;
    without it (the paper) every cycle waits until both arms are still.
    """

    max_step_m: float = 0.025
    estimator: str = "adjustment"  # "adjustment" (the paper's) or "calibrated" (ours)
    adjustment_alpha: float = 0.5
    step_policy: str = "fixed"  # "fixed" or "uncertainty"
    allocation: str = (
        "greedy"  # "greedy" (the paper's left-most / right-most) or "planned" (the split that ends soonest)
    )
    step_sigma_m: float = 0.0005
    min_step_m: float = 0.01
    via_tol_m: float = 0.002
    grasp_tol_m: float = 0.001
    drop_tol_m: float = 0.004
    tol_deg: float = 3.0
    approach_m: float = 0.012  # open jaws this far above the fragment's top before descending
    grasp_tip_z_m: float = 0.0022  # finger tips above the surface when closing (the grasp height)
    grasp_touch_tol_m: float = 0.001  # jaws on the surface in a grasp up to this deep are a touch, deeper a collision
    lift_m: float = 0.02
    drop_above_walls_m: float = 0.015  # finger tips above the receptacle's walls when releasing
    drop_offset_m: float = 0.025  # each arm drops this far to its own side of the receptacle's centre
    # Each arm its own side's receptacle token (ours); the paper's one token: an arm over the
    # receptacle at a time.
    token_per_side: bool = False
    home_tip_m: tuple[float, float, float] = (-0.045, 0.035, 0.05)  # left arm; the right is mirrored in x
    overlap: bool = False
    # The paper looks before every move. Ours lifts from the look before the jaws closed: the arm
    # stood still through the closing, so a new frame would show it where that one did.
    look_after_close: bool = True
    margin_sigmas: float = 0.0  # keep the arms apart by this many more combined predicted tip errors (the paper: none)
    max_margin_growth_m: float = (
        0.003  # ... at most this much; and the lockstep schedule runs steps apart only this much beyond the margin
    )
    max_plans_per_move: int = 30
    max_rejections: int = 3  # plans a supervisor may reject in a row before the arm gives the fragment up
    attempts_per_spot: int = 3  # failed attempts at one place before the arms leave it
    max_fragment_z_m: float = 0.015  # detections higher than this are in the jaws, not on the surface
    # Clutter (``autonomy.execution.clutter``): no fragment alone stands taller than this above
    # the surface (the foam is cut to at most 8 mm; stereo errs up to about 1.2 mm), so a higher
    # top lies on another: on the one beside it (outlines this near) whose top is at least this
    # much lower.
    single_fragment_max_m: float = 0.0095
    stack_gap_m: float = 0.003
    stack_step_m: float = 0.002
    stack_bite_m: float = 0.004  # ... and one that tall on nothing seen is grasped this far below its top
    compute_charge: str = "measured"  # "measured" or "fixed"
    fixed_perception_s: float = 0.01
    fixed_planning_s: float = 0.02
    jitter_perception_s: tuple[float, float] = (0.009, 0.013)  # jitter's median and 95th percentile [s]
    jitter_planning_s: tuple[float, float] = (0.022, 0.07)  # ... per planner call
    jitter_seed: int = 0  # with the trial's seed, draws the jittered charges: one scene, many event orders
    time_limit_s: float = 1800.0
    # The loop's finer settings (ours; the paper does not say).
    same_fragment_m: float = 0.008  # detections this close to an arm's fragment are that fragment
    neighbour_touch_m: float = 0.001  # a grasp's jaws may end this deep in a neighbouring fragment's box
    under_jaws_m: float = 0.012  # detections this close (x-y) to low jaws are not trusted (half hidden)
    under_jaws_z_m: float = 0.03  # jaws lower than this hide what lies under them from one camera
    # A fragment is fetched only when perception finds it at least this likely diseased: a doubtful
    # one is left (taking healthy tissue is the worst outcome; a person can still be asked).
    tissue_min_p: float = 0.9
    receptacle_margin_m: float = 0.004  # detections over the receptacle grown by this are already removed
    hold_back_m: float = 0.01  # an arm waiting for the token keeps its tip this far outside the receptacle
    reuse_tol_m: float = 0.001  # a path planned before runs when the arm is this near its start
    reuse_tol_deg: float = 2.0  # ... and turned this little from it
    detour_factor: float = 2.0  # a plan by the surface whose tip travels more than this times the distance
    detour_slack_m: float = 0.005  # ... plus this much winds, and is not run
    limit_margin: Vec6 = (0.02, 0.02, 0.002, 0.05, 0.05, 0.05)  # kept inside the limits along a plan (rad; m)
    extra_margin_max: Vec6 = (0.1, 0.1, 0.01, 0.3, 0.3, 0.3)  # at most this much more after an overshoot
    plan_failures_before_giving_up: int = 3  # failed plans in a row before an arm gives its move up
    plan_timeouts_before_giving_up: int = 12  # ... and plans out of the planning budget in a row
    back_off: bool = True  # an arm that gave a move up for its plans goes to its safe pose and asks a person
    stall_cycles: int = 40  # cycles in a row with nothing done before a trial ends as stalled
    still_poll_s: float = 0.01  # granularity of waiting for an arm that runs longer than its timing [s]
    review_poll_s: float = 0.1  # sim time let pass while every arm that could act waits for a person [s]
    stuck_after_s: float = 120.0  # an arm still moving this long after its step should have ended is stuck [s]
    # Faults noticed through the ports (ours; issue 17).
    max_frame_age_s: float = 1.0  # a frame older than this when it arrives is stale: the arms hold [s]
    innovation_gate_m: float = 0.003  # a detected gripper this far (or innovation_sigmas sigmas) off is doubted [m]
    innovation_sigmas: float = 6.0
    arm_fault_m: float = 0.008  # a gripper seen this far from its estimate: the arm is faulty and halts [m]
    encoder_tol_rad: float = 0.02  # a still arm's encoder reading that jumps more than this is a glitch [rad; m/10]
    # While arms move and the loop waits, a frame this often checks each moving arm against its
    # estimate at the frame's exposure (a stall or a slip halts it mid-step); 0: only the looks
    # between steps see the arms (the paper's system).
    watch_period_s: float = 0.0
    watch_frame_s: float = 0.3  # how long a watch's frame may take to come and be perceived [s]
    # A moving arm is faulty when seen beyond arm_fault_m off its path twice running, or beyond
    # watch_doubt_m twice running and farther by watch_growth_m, no faster than a tip can go (a
    # stall's error grows with the motion; a slipped cable's stays, a highlight's jumps anywhere).
    watch_doubt_m: float = 0.003
    watch_growth_m: float = 0.0015
    watch_drift_mps: float = 0.05  # the fastest a faulty arm's error can grow: the tip's top speed [m/s]

    def __post_init__(self) -> None:
        if not (0.0 < self.stack_step_m < self.single_fragment_max_m and self.stack_gap_m >= 0.0):
            raise ValueError(
                "execution.single_fragment_max_m must exceed stack_step_m > 0 and stack_gap_m must be >= 0, got"
                f" {self.single_fragment_max_m:g}, {self.stack_step_m:g} and {self.stack_gap_m:g}"
            )
        if not 0.5 <= self.tissue_min_p <= 1.0:
            raise ValueError(f"execution.tissue_min_p must be from 0.5 to 1, got {self.tissue_min_p}")
        if not self.watch_period_s >= 0:
            raise ValueError(f"execution.watch_period_s must be 0 (off) or positive, got {self.watch_period_s}")
        for name in (
            "watch_frame_s",
            "watch_doubt_m",
            "watch_growth_m",
            "watch_drift_mps",
            "grasp_touch_tol_m",
            "neighbour_touch_m",
        ):
            if not getattr(self, name) >= 0:
                raise ValueError(f"execution.{name} must be 0 or more, got {getattr(self, name)}")
        for name in ("still_poll_s", "review_poll_s", "stuck_after_s", "same_fragment_m", "reuse_tol_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"execution.{name} must be positive, got {getattr(self, name)}")
        if min(self.plan_failures_before_giving_up, self.plan_timeouts_before_giving_up, self.stall_cycles) < 1:
            raise ValueError(
                "execution.plan_failures_before_giving_up, plan_timeouts_before_giving_up and stall_cycles must be at least 1"
            )
        if self.estimator not in ("adjustment", "calibrated"):
            raise ValueError(f"execution.estimator must be 'adjustment' or 'calibrated', not {self.estimator!r}")
        if self.allocation not in ("greedy", "planned"):
            raise ValueError(f"execution.allocation must be 'greedy' or 'planned', not {self.allocation!r}")
        if self.step_policy not in ("fixed", "uncertainty"):
            raise ValueError(f"execution.step_policy must be 'fixed' or 'uncertainty', not {self.step_policy!r}")
        if self.compute_charge not in ("measured", "fixed", "jitter"):
            raise ValueError(
                f"execution.compute_charge must be 'measured', 'fixed' or 'jitter', not {self.compute_charge!r}"
            )
        if self.jitter_seed < 0:
            raise ValueError(f"execution.jitter_seed must be >= 0, got {self.jitter_seed}")
        for name in ("jitter_perception_s", "jitter_planning_s"):
            pair = getattr(self, name)
            if len(pair) != 2 or not np.all(np.isfinite(pair)):
                raise ValueError(f"execution.{name} must be two finite numbers (median, p95), got {pair}")
            median, p95 = pair
            if not 0 < median <= p95:
                raise ValueError(f"execution.{name} must be (median, p95) with 0 < median <= p95, got {(median, p95)}")
        if not 0.0 < self.min_step_m <= self.max_step_m:
            raise ValueError(
                f"execution steps need 0 < min_step_m <= max_step_m, got {self.min_step_m}, {self.max_step_m}"
            )
        if self.time_limit_s <= 0:
            raise ValueError(f"execution.time_limit_s must be positive, got {self.time_limit_s}")


@dataclass(frozen=True)
class PlanningConfig:
    """Trajectory optimisation (trajopt-style sequential convex optimisation) for one or two arms.

    Joint steps per waypoint interval are capped (rotary joints [rad], insertion [m]); the
    optimiser aims ``buffer_m`` beyond the safety margin and may eat into that buffer, never
    into the margin; the camera-facing cone keeps the jaw marks (+z6 face) turned to the cameras.
    """

    waypoints: int = 10
    safety_margin_m: float = 0.001
    buffer_m: float = 0.0002
    max_step_rad: float = 0.3
    max_step_insertion_m: float = 0.02
    camera_cone_deg: float = 80.0
    # A plan that fails within the cone is tried once more within this wider one (marks past
    # edge-on mid-motion, never at the ends); 0, or not wider than the cone: no second try.
    camera_fallback_deg: float = 120.0
    position_tol_m: float = 0.0002
    rotation_tol_deg: float = 0.5
    sample_spacing_m: float = 0.002  # sub-samples between waypoints: at most this far apart (any point)
    check_distance_m: float = 0.008  # pairs farther apart than this are left out of a step
    env_slots: int = 6  # worst arm-environment (sample, pair) entries per arm and interval given to the QP
    arm_slots: int = 4  # worst arm-arm entries per interval
    max_iterations: int = 15
    max_penalty_rounds: int = 4
    arm_extra_m: float = 0.0  # the two arms keep this much more than the margin from each other
    avoid_arms: bool = True  # off only to test the safety monitor: plans (and steps) ignore the other arm
    avoid_walls: bool = True  # ... and the receptacle's walls
    budget_ms: float = 0.0  # a plan's compute time budget [ms]: a plan not done in it has failed; 0: none

    def __post_init__(self) -> None:
        if not 0.0 <= self.camera_fallback_deg < 180.0:  # at or below the cone itself: no second try
            raise ValueError(
                f"planning.camera_fallback_deg must be from 0 (no second try) up to below 180, got {self.camera_fallback_deg:g}"
            )
        if not 0.0 <= self.budget_ms < np.inf:
            raise ValueError(f"planning.budget_ms must be finite and >= 0 (0: no budget), got {self.budget_ms}")

    @property
    def arm_margin_m(self) -> float:
        """The clearance the two arms keep from each other [m]."""
        return self.safety_margin_m + self.arm_extra_m

    def step_limits(self, share: float = 1.0) -> tuple[float, ...]:
        """Per-joint step limit per waypoint interval (rotary [rad], insertion [m]), times ``share``."""
        r, d = self.max_step_rad * share, self.max_step_insertion_m * share
        return (r, r, d, r, r, r)


@dataclass(frozen=True)
class SafetyConfig:
    """The safety monitor (ours; the paper had none): at every servo tick it predicts each
    arm's capsules ``horizon_s`` ahead along the commanded motion, grown by ``sigmas`` times
    the estimate's predicted tip error (at most ``max_growth_m``), and halts an arm whose
    predicted clearance to the other arm, the receptacle's walls, or the worksurface (shaft and
    wrist; the jaws touch it to grasp) falls below ``margin_m`` (the arms) or ``env_margin_m``
    (the walls and the surface) while the motion comes nearer.
    Two arms' growths combine as the planner's do (root sum of squares), so the monitor trips
    only below the planner's own margin. ``estimator``: the monitor's belief of where the arms
    are: ``calibrated``, the learned cable model fed the same looks as the trial's estimator
    (for a trial that runs another, the paper's), or ``trial``, the trial's own."""

    monitor: bool = True
    estimator: str = "calibrated"  # its own belief, the learned model beside the trial's; "trial": the trial's
    horizon_s: float = 0.05
    margin_m: float = 0.0008
    env_margin_m: float = 0.0  # to the walls and the surface: the planner may pass nearer them than the other arm
    sigmas: float = 2.0
    max_growth_m: float = 0.002

    def __post_init__(self) -> None:
        if self.estimator not in ("calibrated", "trial"):
            raise ValueError(f"safety.estimator must be 'calibrated' or 'trial', not {self.estimator!r}")
        if not 0 < self.horizon_s <= 1.0:
            raise ValueError(f"safety.horizon_s must be in (0, 1] s, got {self.horizon_s}")
        values = (self.margin_m, self.env_margin_m, self.sigmas, self.max_growth_m)
        if not all(0 <= v < np.inf for v in values):  # NaN fails too
            raise ValueError(
                f"safety.margin_m, env_margin_m, sigmas and max_growth_m must be finite and >= 0, got {values}"
            )


PAPER_READINGS = ("printed", "tool_frame", "world_frame")  # of Eq. 1-4 (autonomy.estimation.PaperEstimator)


@dataclass(frozen=True)
class EstimationConfig:
    """How the paper's estimator reads its Eq. 1-4 (``autonomy.estimation.PaperEstimator``):
    ``printed``, ``tool_frame`` (the default: the adjustments as the last detection's offset in
    the tool frame) or ``world_frame``. The README's fidelity section argues the default."""

    paper_reading: str = "tool_frame"

    def __post_init__(self) -> None:
        if self.paper_reading not in PAPER_READINGS:
            raise ValueError(
                f"estimation.paper_reading must be one of {', '.join(PAPER_READINGS)}, not {self.paper_reading!r}"
            )


@dataclass(frozen=True)
class RecordingConfig:
    """A stored trial's recording (``server.recording``, MCAP): on unless ``enabled`` is false;
    the cameras' images at most ``image_hz`` per trial second (0: none). It changes nothing of
    the trial itself."""

    enabled: bool = True
    image_hz: float = 2.0

    def __post_init__(self) -> None:
        if not 0 <= self.image_hz < np.inf:
            raise ValueError(f"recording.image_hz must be 0 (no images) or a positive rate, got {self.image_hz}")


@dataclass(frozen=True)
class Config:
    """Everything a trial depends on besides its seed."""

    profile: str = "paper"
    sim: SimConfig = field(default_factory=SimConfig)
    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    execution: ExecutionConfig = field(default_factory=ExecutionConfig)
    estimation: EstimationConfig = field(default_factory=EstimationConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    recording: RecordingConfig = field(default_factory=RecordingConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)


def profile(name: str) -> Config:
    """A named profile: ``paper`` (the paper's settings, 1 cm/s tip speed) or ``fast`` (ours)."""
    base = Config()
    if name == "paper":
        return replace(base, sim=replace(base.sim, servo=replace(base.sim.servo, tip_speed_mps=0.01)))
    if name == "fast":
        fast = replace(
            base.execution,
            estimator="calibrated",
            step_policy="uncertainty",
            max_step_m=0.15,
            margin_sigmas=2.0,
            overlap=True,
            watch_period_s=0.2,
            token_per_side=True,
            look_after_close=False,
        )
        return replace(base, profile="fast", execution=fast)
    raise ValueError(f"unknown profile {name!r}: choose 'paper' or 'fast'")
