"""The sim's faces to the outside: the ports the brain is handed (arms, arm group, camera,
clock), each holding the world privately, and the truth view for the harness and tests."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from autonomy.geometry import Array
from autonomy.kinematics import ARMS, ArmSide, Capsule, fk
from autonomy.ports import StereoFrame
from autonomy.scene import nominal_mount

if TYPE_CHECKING:
    from autonomy.scene import Scene
    from autonomy.sim.render import StereoRig
    from autonomy.sim.world import Contact, FragmentState, GraspEvent, SimWorld


class SimArm:
    """ArmDriver for one simulated arm."""

    def __init__(self, world: SimWorld, name: ArmSide) -> None:
        self._world = world
        self.name: ArmSide = name
        self.T_world_rcm = nominal_mount(world.config.rig, name)
        self.limits = world.limits

    def joints(self) -> Array:
        st = self._world._arms[self.name]
        w = self._world
        return w.faults.encoder(self.name, w.t, st.cable.encoder_reading(st.q_motor), w._arm_busy(self.name))

    def grasp(self) -> float:
        return float(self._world._arms[self.name].grasp)

    def peek_joints(self) -> Array:
        """The encoders as a second reader (a live view) sees them: noise of its own, so that
        looking changes nothing in the trial."""
        st = self._world._arms[self.name]
        return st.cable.encoder_reading(st.q_motor, self._world.peek_rng)

    def calculated_pose(self) -> Array:
        return self.T_world_rcm @ fk(self.joints(), self.name)

    def move(self, q: Array) -> None:
        self.follow(np.atleast_2d(q))

    def follow(self, path: Array, tip_speed_mps: float | None = None) -> None:
        cap = self._world.tip_speed_cap(tip_speed_mps)
        self._world._start_path(self.name, self.checked(path), cap)

    def checked(self, path: Array) -> Array:
        """The path as an (N, 6) array, refused when not finite or outside the joint limits."""
        P = np.atleast_2d(np.asarray(path, dtype=float))
        if P.ndim != 2 or P.shape[1] != 6 or not np.isfinite(P).all():
            raise ValueError(f"{self.name}: a joint path must be a finite (N, 6) array, got shape {P.shape}")
        for k, q in enumerate(P):
            bad = self.limits.violations(q)
            if bad:
                raise ValueError(f"{self.name}: waypoint {k} outside joint limits: " + "; ".join(bad))
        return P

    def set_grasp(self, closed: bool) -> None:
        self._world._set_grasp(self.name, closed)

    def is_moving(self) -> bool:
        return self._world._arm_busy(self.name)

    def remaining_s(self) -> float:
        return self._world._remaining(self.name)


class SimCamera:
    """StereoCamera: renders the true scene at the next frame time, then waits the latency."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world
        self.serial = f"sim-stereo-{world.config.rig.seed}"
        self.image_size = (world.config.camera.width, world.config.camera.height)
        self._jitter = np.random.default_rng([world.seed, 25])  # its own stream: other draws stay as they were

    def capture(self) -> StereoFrame:
        w, faults = self._world, self._world.faults
        period = 1.0 / w.config.camera.frame_rate_hz
        t_exp = np.ceil(w.t / period - 1e-9) * period
        while faults.dropped():  # a lost frame: the next one is the one that arrives
            t_exp += period
        w.advance(t_exp - w.t)
        frozen = faults.frozen_frame(t_exp)
        if frozen is not None:  # a frozen camera hands out its last frame again, timestamp and all
            left, right, t_frame = frozen
        else:
            left, right = faults.delivered(*w.render(), t_exp)
            t_frame = t_exp
        jitter = w.config.camera.latency_jitter_s
        latency = w.config.camera.latency_s + (jitter * self._jitter.random() if jitter > 0 else 0.0)
        w.advance(latency + faults.extra_latency_s())
        return StereoFrame(left, right, float(t_frame))


class SimArmGroup:
    """ArmGroup: the arms of a sim world as the brain sees them (drivers and moving them
    together), with no way to reach the world's truth."""

    def __init__(self, world: SimWorld) -> None:
        self._arms: dict[ArmSide, SimArm] = dict(world.arms)
        self._follow_together = world.follow_together
        self._servo = world.servo

    @property
    def arms(self) -> dict[ArmSide, SimArm]:
        return self._arms

    def follow_together(self, paths: dict[ArmSide, Array], tip_speed_mps: float | None = None) -> None:
        self._follow_together(paths, tip_speed_mps)

    # The latched halt (the e-stop).
    def halt(self) -> None:
        self._servo.requested = True

    def clear_halt(self) -> None:
        self._servo.clear()

    def halted(self) -> bool:
        return self._servo.latched or self._servo.requested

    def halt_when(self, signal: Callable[[], bool] | None) -> None:
        self._servo.signal = signal

    # ServoController: the arms' controller, for the safety monitor.
    def on_servo_tick(self, fn: Callable[[float], None] | None) -> None:
        self._servo.on_tick = fn

    def setpoint_ahead(self, arm: ArmSide, dt: float) -> Array:
        return self._servo.setpoint_ahead(arm, dt)

    def halt_arm(self, arm: ArmSide, jaws: bool = False) -> None:
        self._servo.halt(arm, jaws)

    def revision(self, arm: ArmSide) -> int:
        return self._servo.revisions[arm]

    def grasp_target(self, arm: ArmSide) -> float:
        return self._servo.grasp_target(arm)


class SimClock:
    """Clock: simulated seconds."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world

    def now(self) -> float:
        return self._world.t

    def sleep(self, seconds: float) -> None:
        if seconds < 0:
            raise ValueError("cannot sleep a negative time")
        self._world.servo.check()
        self._world.advance(seconds)

    def wait_until_still(self, timeout_s: float = 60.0) -> float:
        w = self._world
        w.servo.check()
        t0 = w.t
        while any(w._arm_busy(a) for a in ARMS) and w.t - t0 < timeout_s:
            remaining = max((w._remaining(a) for a in ARMS), default=0.0)
            w.advance(min(max(remaining, w.config.servo.step_s), timeout_s - (w.t - t0)))
        return w.t - t0


class Truth:
    """Read-only ground truth of the sim: for failure labelling, tests and benchmarks only."""

    def __init__(self, world: SimWorld) -> None:
        self._w = world

    @property
    def scene(self) -> Scene:
        return self._w.scene

    @property
    def rig(self) -> StereoRig:
        """The true stereo pair (intrinsics, distortion, poses)."""
        return self._w.rig

    def T_world_rcm(self, arm: ArmSide) -> Array:
        return self._w.mounts[arm].copy()

    def joints(self, arm: ArmSide) -> Array:
        return self._w.true_joints(arm)

    def motor_joints(self, arm: ArmSide) -> Array:
        return self._w._arms[arm].q_motor.copy()

    def T_world_gripper(self, arm: ArmSide) -> Array:
        return self._w.mounts[arm] @ fk(self.joints(arm), arm)

    def grasp(self, arm: ArmSide) -> float:
        return float(self._w._arms[arm].grasp)

    def capsules(self, arm: ArmSide) -> list[Capsule]:
        """The arm's true link capsules now (shaft, wrist, two jaws; world frame [m])."""
        return self._w.true_capsules(arm)

    def fragments(self) -> list[FragmentState]:
        return list(self._w.fragments.values())

    def contacts(self) -> list[Contact]:
        return list(self._w.contacts)

    def min_clearance(self) -> dict[str, float]:
        return dict(self._w.min_clearance)

    def grasp_events(self) -> list[GraspEvent]:
        return list(self._w.grasp_events)
