"""The simulated arms' servo controller: setpoints ahead, halts (an arm's, or the e-stop's
latched one), and a shared timing for arms that move in step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from autonomy.geometry import Array
from autonomy.kinematics import ARMS, ArmSide
from autonomy.ports import ArmsHalted
from autonomy.trajectory import JointTrajectory

if TYPE_CHECKING:
    from autonomy.sim.world import SimWorld


@dataclass(frozen=True)
class Share:
    """One arm's part of a trajectory timed for several arms together (its six columns)."""

    traj: JointTrajectory
    cols: slice

    @property
    def duration(self) -> float:
        return self.traj.duration

    def sample(self, t: float) -> tuple[Array, Array]:
        q, qd = self.traj.sample(t)
        return q[self.cols], qd[self.cols]


class Servo:
    """The arms' servo controller: its setpoints ahead, a halt, and a call at every tick (for
    the robot's safety monitor, which may halt an arm before the next tick)."""

    def __init__(self, world: SimWorld) -> None:
        self._world = world
        self.on_tick: Callable[[float], None] | None = None
        self.revisions: dict[ArmSide, int] = dict.fromkeys(ARMS, 0)  # counts changes of each arm's motion
        self.signal: Callable[[], bool] | None = None  # the e-stop's channel, polled at every tick
        self.requested = False  # halt() asked (from any thread): latched at the next tick
        self.latched = False

    def check(self) -> None:
        """At a servo tick, and before any motion command: latch a halt that was asked for or
        signalled, and raise :class:`ArmsHalted` while it is latched."""
        if not self.latched and (self.requested or (self.signal is not None and self.signal())):
            self.latched = True
            for a, st in self._world._arms.items():  # commanded joints and jaws freeze where they are
                st.traj = None
                st.grasp_target = st.grasp
                st.closing_on = None
                self.revisions[a] += 1
        if self.latched:
            raise ArmsHalted("the arms are halted: nothing moves until the halt is cleared")

    def clear(self) -> None:
        self.requested = self.latched = False

    def setpoint_ahead(self, arm: ArmSide, dt: float) -> Array:
        st = self._world._arms[arm]
        if st.traj is None:
            return st.q_motor.copy()
        t = min(self._world.t - st.traj_t0 + max(dt, 0.0), st.traj.duration)
        return st.traj.sample(t)[0]

    def grasp_target(self, arm: ArmSide) -> float:
        return float(self._world._arms[arm].grasp_target)

    def halt(self, arm: ArmSide, jaws: bool = False) -> None:
        held = self._world._arms[arm]
        if held.grasp_target > held.grasp or (jaws and held.grasp_target != held.grasp):
            held.grasp_target = held.grasp  # opening jaws stop where they are (closing ones close on, unless told)
            if jaws:
                held.closing_on = None
        traj = held.traj
        # An arm moving in step with the other halts with it: the other's half assumed it moved.
        shared = isinstance(traj, Share)
        for a, st in self._world._arms.items():
            if a == arm or (shared and isinstance(st.traj, Share) and st.traj.traj is traj.traj):  # type: ignore[union-attr]
                st.traj = None  # the motor holds where the last tick left it
                self.revisions[a] += 1
