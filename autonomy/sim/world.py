"""The simulated world: true state, time, servo motion, grasp/carry/drop physics, contacts.

``SimWorld`` implements the ports through the adapters of ``autonomy.sim.adapters``: one
``SimArm`` (ArmDriver) per arm, the ``SimArmGroup`` the brain is handed, a ``SimCamera``
(StereoCamera) and a ``SimClock`` (Clock). Ground truth is reachable only through
``world.truth`` (a ``Truth``), for failure labelling and tests.
Time advances only when the clock sleeps, waits or a frame is captured.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from autonomy.config import FaultConfig, SimConfig
from autonomy.geometry import Array, invert, make, rot_z, transform_points
from autonomy.kinematics import ARMS, GRASP_OPEN, ArmSide, Capsule, JointLimits, capsules, frames, jacobian, reach_grasp
from autonomy.scene import (
    BRACKET_BOARD_SQUARE_M,
    BRACKET_BOARD_SQUARES,
    Fragment,
    Scene,
    bracket_pose,
    nominal_mount,
)
from autonomy.sim.adapters import SimArm, SimArmGroup, SimCamera, SimClock, Truth
from autonomy.sim.cables import CableErrorModel
from autonomy.sim.contact import ContactChecker
from autonomy.sim.faults import SimFaults
from autonomy.sim.grasp import fragment_samples, grip_quality
from autonomy.sim.render import ArmView, BoardView, FragmentView, Renderer, RenderView, make_rig, tissue_colours
from autonomy.sim.scene_gen import generate_scene, true_mounts
from autonomy.sim.servo import Servo, Share
from autonomy.surface import surface_height
from autonomy.trajectory import JointTrajectory, corner_speed, time_parameterize, unit_direction

HOME_LEFT = (-0.045, 0.035, 0.05)  # m, where each arm starts: jaw tips above the workspace


@dataclass
class Contact:
    """A collision episode: bodies a and b touched from t_start to t_end, max depth [m]."""

    t_start: float
    a: str
    b: str
    kind: str
    depth: float
    t_end: float | None = None
    at_fragment: bool = False  # jaws on the surface while a fragment lay between them (a grasp)


@dataclass
class GraspEvent:
    """What closing the jaws captured, decided by geometry at the true jaw pose."""

    t: float
    arm: ArmSide
    captured: dict[int, float]  # fragment id -> grip quality


@dataclass
class FragmentState:
    """A fragment's true state. status: surface, carried, receptacle."""

    fragment: Fragment
    T_world_fragment: Array
    status: str = "surface"
    carried_by: ArmSide | None = None
    T_gripper_fragment: Array | None = None
    quality: float = 0.0
    lift_from_z: float | None = None  # slips out when the jaw rises lift_height above this
    slip_budget_m: float | None = None  # falls after this much carried travel
    cling_m: float | None = None  # clings to the open jaw for this much travel
    history: list[tuple[float, str]] = field(default_factory=list)
    on: int | None = None  # the fragment it lies on (clutter), while it does


@dataclass
class _ArmState:
    q_motor: Array
    cable: CableErrorModel
    traj: JointTrajectory | Share | None = None
    traj_t0: float = 0.0
    grasp: float = GRASP_OPEN
    grasp_target: float = GRASP_OPEN
    closing_on: dict[int, float] | None = None
    carried: list[int] = field(default_factory=list)
    last_tip: Array | None = None


class SimWorld:
    """The simulated two-arm Raven II over a worksurface: a plane, or a cavity's height field."""

    def __init__(
        self,
        config: SimConfig | None = None,
        seed: int = 0,
        scene: Scene | None = None,
        faults: FaultConfig | None = None,
    ) -> None:
        self.config = config or SimConfig()
        self.seed = seed
        self.faults = SimFaults(faults or FaultConfig(), seed)
        self.limits = JointLimits()
        self.scene = scene if scene is not None else generate_scene(self.config.scene, seed)
        self.rng = np.random.default_rng([seed, 11])
        self.peek_rng = np.random.default_rng([seed, 12])  # encoder noise for readers outside the robot
        self.t = 0.0
        self.mounts = true_mounts(self.config.rig)
        self.rig = make_rig(self.config.camera, self.config.rig.seed)
        self.renderer = Renderer(self.rig, self.config.camera, self.config.rig.seed, self.scene.surface)
        self.fragments = {f.id: FragmentState(f, f.T_world_fragment, on=f.on) for f in self.scene.fragments}
        self._samples = {
            f.id: fragment_samples(f.outline, f.height, self.config.grasp.sample_spacing_m)
            for f in self.scene.fragments
        }
        self.contacts: list[Contact] = []
        self._active: dict[tuple[str, str], Contact] = {}
        self.min_clearance: dict[str, float] = {"surface": np.inf, "arm": np.inf, "receptacle": np.inf}
        self.grasp_events: list[GraspEvent] = []
        self.board: BoardView | None = None
        self._spans: dict[int, float] = {}
        self._checker = ContactChecker(self.scene.receptacle.walls(), self.scene.surface)
        self._posed: dict[ArmSide, tuple[tuple[bytes, float, bytes], Array, list[Any]]] = {}  # by arm: its last pose
        self._proximities: tuple[dict[ArmSide, list[Any]], list[Any]] | None = None  # the last capsules' answer
        self._watch: Callable[[float], None] | None = None
        self.tap: Callable[[float], None] | None = None  # harness: told after every servo tick (a bench's truth)
        self._watch_period, self._watch_next = 1 / 30, 0.0
        self._arms: dict[ArmSide, _ArmState] = {}
        for i, arm in enumerate(ARMS):
            rig_rng = np.random.default_rng([self.config.rig.seed, 21 + i])
            trial_rng = np.random.default_rng([seed, 31 + i])
            cable = CableErrorModel(self.config.cables, rig_rng, trial_rng, self.limits)
            q0 = home_joints(arm, self.config)
            cable.reset_backlash(q0)
            cable.update_motor(q0)
            self._arms[arm] = _ArmState(q_motor=q0, cable=cable)
        self.servo = Servo(self)
        self.arms = {arm: SimArm(self, arm) for arm in ARMS}
        self.camera = SimCamera(self)
        self.clock = SimClock(self)
        self.truth = Truth(self)
        for arm in ARMS:
            self._arms[arm].last_tip = self.truth.T_world_gripper(arm)[:3, 3]

    # ---- checkerboard bracket -------------------------------------------------------------
    def mount_bracket(self, arm: ArmSide | None, T_rcm_board: Array | None = None) -> None:
        """Fix the checkerboard bracket to an arm's base (or remove it with None)."""
        if arm is None:
            self.board = None
            return
        T = bracket_pose(self.config.rig, arm) if T_rcm_board is None else T_rcm_board
        self.board = BoardView(self.mounts[arm] @ T, BRACKET_BOARD_SQUARES, BRACKET_BOARD_SQUARE_M)

    def show_board(
        self, T_world_board: Array | None, squares: tuple[int, int] = (9, 7), square_m: float = 0.005
    ) -> None:
        """Hold a loose checkerboard in view (for stereo calibration), or remove it."""
        self.board = None if T_world_board is None else BoardView(T_world_board, squares, square_m)

    # ---- motion ---------------------------------------------------------------------------
    def _tip_gain(self, arm: ArmSide):  # type: ignore[no-untyped-def]
        def gain(q: Array, d: Array) -> float:
            return float(np.linalg.norm(jacobian(q, arm)[:3] @ d))

        return gain

    def tip_speed_cap(self, requested: float | None) -> float:
        """The tip-speed limit a motion runs under [m/s]: the servo's, or a lower one asked for
        (a higher one is refused, so no caller can drive an arm faster than its limit)."""
        limit = self.config.servo.tip_speed_mps
        if requested is None:
            return limit
        if not np.isfinite(requested) or requested <= 0:
            raise ValueError(f"a tip-speed cap must be positive and finite, not {requested!r} m/s")
        if requested > limit:
            raise ValueError(f"a tip speed of {requested:.4f} m/s is above the arm's limit of {limit:.4f} m/s")
        return float(requested)

    def _start_path(self, arm: ArmSide, P: Array, tip_speed_mps: float) -> None:
        self.servo.check()
        st = self._arms[arm]
        sv = self.config.servo
        v0 = 0.0
        if st.traj is not None:
            q_now, qd_now = st.traj.sample(self.t - st.traj_t0)
            speed = float(np.linalg.norm(qd_now * np.array([1, 1, 5, 1, 1, 1.0])))
            if speed > 1e-9 and len(P) > 0:
                d_now = unit_direction(qd_now)
                d_new = unit_direction(P[0] - q_now)
                v0 = min(speed, corner_speed(d_now, d_new, np.asarray(sv.accel_max), sv.corner_blend_s))
        path = np.vstack([st.q_motor[None, :], P])
        self.servo.revisions[arm] += 1
        st.traj = time_parameterize(
            path,
            np.asarray(sv.velocity_max),
            np.asarray(sv.accel_max),
            tip_speed_mps,
            self._tip_gain(arm),
            sv.corner_blend_s,
            v0,
        )
        st.traj_t0 = self.t

    def arm_group(self) -> SimArmGroup:
        """The arms as a narrow ArmGroup port, for the brain."""
        return SimArmGroup(self)

    def follow_together(self, paths: dict[ArmSide, Array], tip_speed_mps: float | None = None) -> None:
        """The arms follow their paths (same number of waypoints) in step, reaching
        each waypoint at the same instant, as a centralized plan assumes. The arms must be still."""
        self.servo.check()
        cap = self.tip_speed_cap(tip_speed_mps)
        arms = list(paths)
        P = {a: self.arms[a].checked(paths[a]) for a in arms}
        if len({len(p) for p in P.values()}) != 1:
            raise ValueError("paths followed together need the same number of waypoints")
        moving = [a for a in arms if self._remaining(a) > 1e-12 and self._arms[a].traj is not None]
        if moving:
            raise ValueError(f"the {', '.join(moving)} arm is still moving: a joint motion starts from rest")
        sv = self.config.servo
        stacked = np.hstack([np.vstack([self._arms[a].q_motor[None, :], P[a]]) for a in arms])
        gains = [self._tip_gain(a) for a in arms]

        def gain(q: Array, d: Array) -> float:
            return max(g(q[6 * i : 6 * i + 6], d[6 * i : 6 * i + 6]) for i, g in enumerate(gains))

        n = len(arms)
        traj = time_parameterize(
            stacked,
            np.tile(sv.velocity_max, n),
            np.tile(sv.accel_max, n),
            cap,
            gain,
            sv.corner_blend_s,
        )
        for i, a in enumerate(arms):
            self.servo.revisions[a] += 1
            self._arms[a].traj = Share(traj, slice(6 * i, 6 * i + 6))
            self._arms[a].traj_t0 = self.t

    def _set_grasp(self, arm: ArmSide, closed: bool) -> None:
        self.servo.check()
        st = self._arms[arm]
        if closed:
            st.grasp_target = 0.0
            st.closing_on = self._evaluate_grasp(arm)
            # Jaws stop on the captured material, squeezing the foam to about a third.
            spans = [self._spans[fid] for fid in st.closing_on]
            st.grasp_target = 2 * 0.35 * max(spans) if spans else 0.0
        else:
            st.grasp_target = GRASP_OPEN
            st.closing_on = None
            self._release(arm)

    def _arm_busy(self, arm: ArmSide) -> bool:
        return self._remaining(arm) > 1e-12

    def _remaining(self, arm: ArmSide) -> float:
        st = self._arms[arm]
        motion = 0.0 if st.traj is None else max(st.traj.duration - (self.t - st.traj_t0), 0.0)
        jaw = abs(st.grasp - st.grasp_target) / self.config.servo.grasp_speed_rps
        return max(motion, jaw)

    def advance(self, dt: float) -> None:
        """Let dt seconds pass: servo, cables, grasp, carried fragments, contacts."""
        if dt < -1e-12:
            raise ValueError("time cannot go backwards")
        end = self.t + max(dt, 0.0)
        h = self.config.servo.step_s
        while self.t < end - 1e-12:
            self.servo.check()  # the e-stop's channel, at every tick
            step = min(h, end - self.t)
            if not any(self._arm_busy(a) for a in ARMS):
                # Nothing moves: skip ahead to the end, telling a watcher of the ticks passed (its
                # looks must not change the sim's own arithmetic of time; a paced watcher sleeps, so
                # the channel is polled after each of its looks too).
                while self._watch is not None and self._watch_next <= end + 1e-12:
                    tick = max(self._watch_next, self.t)
                    self._watch_next = tick + self._watch_period
                    self._watch(tick)
                    self.t = max(self.t, min(tick, end))
                    self.servo.check()
                self.t = end
                break
            if self.servo.on_tick is not None:  # the safety controller sees the setpoints before they run
                self.servo.on_tick(self.t)
            self.t += step
            self._step(step)
            if self.tap is not None:
                self.tap(self.t)
            self._notify()
        for a in ARMS:
            self._arms[a].cable.advance_drift(self.t)

    def watch(self, fn: Callable[[float], None] | None, period_s: float = 1 / 30) -> None:
        """Call ``fn(t)`` every ``period_s`` simulated seconds as time passes (a live view, a pacer);
        None removes it. The watcher only reads: the sim evolves the same with or without it."""
        if period_s <= 0:
            raise ValueError(f"a watch period must be positive, not {period_s} s")
        self._watch, self._watch_period, self._watch_next = fn, period_s, self.t

    def _notify(self) -> None:
        if self._watch is not None and self.t >= self._watch_next - 1e-12:
            self._watch_next = self.t + self._watch_period
            self._watch(self.t)

    def _step(self, step: float) -> None:
        caps = {}
        for arm in ARMS:
            st = self._arms[arm]
            if st.traj is not None:
                q, _ = st.traj.sample(self.t - st.traj_t0)
                st.q_motor = q
                st.cable.update_motor(q)
                if self.t - st.traj_t0 >= st.traj.duration:
                    st.traj = None
            dg = self.config.servo.grasp_speed_rps * step
            if st.grasp != st.grasp_target:
                st.grasp = (
                    st.grasp_target
                    if abs(st.grasp_target - st.grasp) <= dg
                    else st.grasp + np.sign(st.grasp_target - st.grasp) * dg
                )
                if st.grasp == st.grasp_target and st.closing_on is not None:
                    self._capture(arm, st.closing_on)
                    st.closing_on = None
            q_true = self.true_joints(arm)
            # Once per tick, the gripper's pose and the capsules; an arm standing still (joints,
            # jaws and mount as at the last tick) keeps the very same ones, worked out once.
            key = self._pose_key(arm, q_true)
            posed = self._posed.get(arm)
            if posed is None or posed[0] != key:
                Fs = frames(q_true, arm)
                posed = (key, self.mounts[arm] @ Fs[-1], capsules(self.mounts[arm], q_true, arm, st.grasp, Fs))
                self._posed[arm] = posed
            self._carry(arm, posed[1])
            caps[arm] = posed[2]
        self._contacts(caps)

    def true_capsules(self, arm: ArmSide) -> list[Capsule]:
        """The arm's capsules as they truly are now (world frame [m]): the servo tick's own, when
        the arm has not changed since (the same values as computing them again)."""
        q_true = self.true_joints(arm)
        posed = self._posed.get(arm)
        if posed is not None and posed[0] == self._pose_key(arm, q_true):
            return posed[2]  # type: ignore[no-any-return]
        return capsules(self.mounts[arm], q_true, arm, self._arms[arm].grasp)

    def _pose_key(self, arm: ArmSide, q_true: Array) -> tuple[bytes, float, bytes]:
        """What an arm's pose and capsules depend on: its true joints, jaws and mount."""
        return (q_true.tobytes(), float(self._arms[arm].grasp), self.mounts[arm].tobytes())

    def true_joints(self, arm: ArmSide) -> Array:
        """The arm's true joints: what its cables make of its motors, and any fault of a joint."""
        st = self._arms[arm]
        return self.faults.true_joints(arm, self.t, st.cable.true_joints(st.q_motor))

    # ---- grasping -------------------------------------------------------------------------
    def _evaluate_grasp(self, arm: ArmSide) -> dict[int, float]:
        """Grip quality of every fragment on the surface, at the true jaw pose, jaws as they are now."""
        out, self._spans = self._grips(arm)
        return out

    def _at_fragment(self, arm: ArmSide) -> bool:
        """Whether the arm's jaws are around a fragment (closing on one, holding one, or open
        where closing would take one): where a grasp's touch of the surface is expected."""
        st = self._arms[arm]
        holding = any(fs.status == "carried" and fs.carried_by == arm for fs in self.fragments.values())
        return bool(st.closing_on) or holding or bool(self._grips(arm)[0])

    def _grips(self, arm: ArmSide) -> tuple[dict[int, float], dict[int, float]]:
        T = self.truth.T_world_gripper(arm)
        open_angle = self._arms[arm].grasp
        out, spans = {}, {}
        for fid, fs in self.fragments.items():
            if fs.status != "surface":
                continue
            pts = transform_points(fs.T_world_fragment, self._samples[fid])
            if np.min(np.linalg.norm(pts - T[:3, 3], axis=1)) > 0.03:
                continue
            quality, span = grip_quality(pts, T, open_angle)
            if quality >= self.config.grasp.capture_fraction:
                out[fid] = quality
                spans[fid] = span
        return out, spans

    def _capture(self, arm: ArmSide, captured: dict[int, float]) -> None:
        cfg = self.config.grasp
        T = self.truth.T_world_gripper(arm)
        # A fragment the other arm's jaws closed on first stays in them.
        captured = {fid: q for fid, q in captured.items() if self.fragments[fid].status == "surface"}
        push = self.faults.push() if captured else None
        if push is not None:  # the closing jaws shove the fragment aside instead of taking it
            for fid in captured:
                fs = self.fragments[fid]
                fs.T_world_fragment = fs.T_world_fragment.copy()
                fs.T_world_fragment[:2, 3] += push
                fs.history.append((self.t, f"pushed aside {np.linalg.norm(push) * 1e3:.1f} mm by the grasp"))
                self._slide_off(fid)
            captured = {}
        self.grasp_events.append(GraspEvent(self.t, arm, dict(captured)))
        st = self._arms[arm]
        for fid, q in captured.items():
            fs = self.fragments[fid]
            fs.status = "carried"
            fs.carried_by = arm
            fs.quality = q
            fs.T_gripper_fragment = invert(T) @ fs.T_world_fragment
            fs.lift_from_z = float(T[2, 3]) if q < cfg.lift_fraction or self.faults.slips_on_lift() else None
            fs.slip_budget_m = (
                (q - cfg.lift_fraction) * cfg.slip_m_per_fraction
                if cfg.lift_fraction <= q < cfg.secure_fraction
                else None
            )
            fs.history.append((self.t, f"grasped by {arm} (quality {q:.2f})"))
            fs.on = None
            st.carried.append(fid)
        for fid in captured:
            self._slide_off(fid)

    def _slide_off(self, fid: int) -> None:
        """What lay on fragment ``fid``, now taken or pushed from under it, drops to the surface where it is."""
        for other in self.fragments.values():
            if other.on == fid and other.status == "surface":
                T = other.T_world_fragment.copy()
                T[2, 3] = surface_height(self.scene.surface, float(T[0, 3]), float(T[1, 3]))
                other.T_world_fragment, other.on = T, None
                other.history.append((self.t, f"dropped to the surface as fragment {fid} went from under it"))

    def _release(self, arm: ArmSide) -> None:
        st = self._arms[arm]
        cfg = self.config.grasp
        for fid in list(st.carried):
            fs = self.fragments[fid]
            if fs.cling_m is None and self.rng.random() < cfg.cling_probability:
                fs.cling_m = cfg.cling_distance_m
                fs.history.append((self.t, "clings to the open jaw"))
                continue
            if fs.cling_m is not None:
                continue
            self._drop(fid, "released")

    def _drop(self, fid: int, why: str) -> None:
        fs = self.fragments[fid]
        arm = fs.carried_by
        if arm is not None and fid in self._arms[arm].carried:
            self._arms[arm].carried.remove(fid)
        T = fs.T_world_fragment
        x, y = float(T[0, 3]), float(T[1, 3])
        # Centroid of the outline in the world, to decide where it lands.
        c = (T @ np.array([0.0, 0.0, 0.0, 1.0]))[:3]
        yaw = float(np.arctan2(T[1, 0], T[0, 0]))
        rec = self.scene.receptacle
        x, y = float(c[0]), float(c[1])
        fs.status = "receptacle" if rec.contains((x, y)) else "surface"
        z = surface_height(self.scene.surface, x, y) if fs.status == "surface" else 0.0
        fs.T_world_fragment = make(rot_z(yaw), (x, y, z))
        fs.carried_by = None
        fs.T_gripper_fragment = None
        fs.lift_from_z = fs.slip_budget_m = fs.cling_m = None
        fs.history.append(
            (
                self.t,
                f"{why}: landed {'in the receptacle' if fs.status == 'receptacle' else 'on the worksurface'} at ({x * 1e3:.1f}, {y * 1e3:.1f}) mm",
            )
        )

    def _carry(self, arm: ArmSide, T: Array) -> None:
        """Move what the arm carries with its true gripper pose T; let weak grips slip."""
        st = self._arms[arm]
        tip = T[:3, 3]
        travel = float(np.linalg.norm(tip - st.last_tip)) if st.last_tip is not None else 0.0
        st.last_tip = tip
        for fid in list(st.carried):
            fs = self.fragments[fid]
            assert fs.T_gripper_fragment is not None
            fs.T_world_fragment = T @ fs.T_gripper_fragment
            if fs.lift_from_z is not None and tip[2] > fs.lift_from_z + self.config.grasp.lift_height_m:
                self._drop(fid, "slipped out on lifting")
            elif fs.slip_budget_m is not None:
                fs.slip_budget_m -= travel
                if fs.slip_budget_m <= 0:
                    self._drop(fid, "slipped out while carried")
            elif fs.cling_m is not None:
                fs.cling_m -= travel
                if fs.cling_m <= 0:
                    self._drop(fid, "fell off the open jaw")

    # ---- contacts -------------------------------------------------------------------------
    def _contacts(self, caps: dict[ArmSide, list]) -> None:  # type: ignore[type-arg]
        # Proximities depend on the capsules alone (the floor only leaves out pairs that can be
        # neither a contact nor a new least distance): with every arm's the same objects as at
        # the last tick, the last answer is this one's.
        if self._proximities is None or any(caps[a] is not self._proximities[0].get(a) for a in caps):
            self._proximities = (dict(caps), self._checker.proximities(caps, self.min_clearance))  # type: ignore[arg-type]
        seen = set()
        for p in self._proximities[1]:
            key = (p.a, p.b)
            self.min_clearance[p.kind] = min(self.min_clearance[p.kind], p.distance)
            if p.distance < 0:
                seen.add(key)
                if key in self._active:
                    self._active[key].depth = max(self._active[key].depth, -p.distance)
                else:
                    c = Contact(self.t, p.a, p.b, p.kind, -p.distance)
                    jaw = next((n for n in (p.a, p.b) if n.split(".")[-1].startswith("jaw")), None)
                    if p.kind == "surface" and jaw is not None:
                        c.at_fragment = self._at_fragment(jaw.split(".")[0])  # type: ignore[arg-type]
                    self._active[key] = c
                    self.contacts.append(c)
        for key in list(self._active):
            if key not in seen:
                self._active.pop(key).t_end = self.t

    # ---- rendering ------------------------------------------------------------------------
    def render_view(self) -> RenderView:
        frags = tuple(
            FragmentView(
                fs.fragment.outline, fs.fragment.height, fs.T_world_fragment, *tissue_colours(fs.fragment.saturation)
            )
            for fs in self.fragments.values()
        )
        arms = []
        for arm in ARMS:
            Fs = frames(self.truth.joints(arm), arm)
            M = self.mounts[arm]
            arms.append(ArmView(arm, M[:3, 3].copy(), M @ Fs[4], M @ Fs[5], self._arms[arm].grasp))
        return RenderView(frags, self.scene.receptacle, tuple(arms), self.board, self.faults.smear())

    def render(self) -> tuple[Array, Array]:
        """Left and right images of the current true state."""
        return self.renderer.render(self.render_view(), self.rng)


def home_joints(arm: ArmSide, config: SimConfig) -> Array:
    """Starting joints: jaws pointing down above the arm's side of the workspace."""
    x, y, z = HOME_LEFT
    found = reach_grasp(arm, nominal_mount(config.rig, arm), -x if arm == "right" else x, y, np.pi / 2, z)
    if found is None:
        raise RuntimeError(f"home pose of the {arm} arm is unreachable; the mount is misconfigured")
    return found[1]
