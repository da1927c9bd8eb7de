"""The safety monitor: a check apart from the planner, at every servo tick, as a real robot's
safety controller runs beside its planner.

At each tick it takes each moving arm's servo setpoints from now to ``horizon_s`` ahead, turns
them into believed true joints through the arm's estimator (the brain's belief, never the
sim's truth), and takes the arms' capsules at those poses, grown by the estimate's predicted
tip error. When the predicted clearance between the arms, to the receptacle's walls, or of the
shaft and wrist to the worksurface falls below ``safety.margin_m`` (``env_margin_m`` for the
walls and the surface) while the motion comes nearer, it halts the arms that move, before the
next tick, and reports the trip with the clearance it saw. Distances are its
own closed forms (``autonomy.safety.distance``), with a box test first so that a tick far from
everything costs little. A check covers its whole horizon, so while the commanded motions stay
as they were checked, the ticks up to halfway along it need no new one.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from autonomy.config import SafetyConfig
from autonomy.estimation import Estimator
from autonomy.events import EventSink, SafetyTripped
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide
from autonomy.planning.arm_model import CAPSULE_NAMES, CAPSULE_RADII, ArmGeometry
from autonomy.ports import ArmDriver, ServoController
from autonomy.safety.distance import box_gap, segment_box_distances, segment_distances
from autonomy.scene import Receptacle
from autonomy.surface import HeightField

N_CAPSULES = len(CAPSULE_NAMES)  # per pose; the first pose is the arm's now
REUSE_Q = np.array([0.01, 0.01, 0.001, 0.01, 0.01, 0.01])  # rad, m: the correction is kept this near
SAMPLE_EVERY_S = 0.005  # poses along the horizon this far apart in time (a servo tick at the default rate)
CLOSING_M = 1e-6  # a motion comes nearer when its least clearance ahead is this much below now's [m]
SQRT2 = float(np.sqrt(2.0))  # two arms' growths at most combine to this times the largest
ON_SURFACE = np.array([True, True, False, False])  # shaft and wrist; the jaws touch the surface to grasp


@dataclass
class _Swept:
    """One arm's capsules at its poses over the horizon: ends a, b (K, 3), radii (K,), which
    may not touch the surface (K,), and their bounding box grown by the radii."""

    a: Array
    b: Array
    r: Array
    surface: Array
    lo: Array
    hi: Array
    q: Array  # the encoder setpoint now
    growth: float | None = None  # for the estimate's predicted error, worked out when needed [m]


class SafetyMonitor:
    """Halts an arm whose motion the next moment would cross the safety margin (see module)."""

    def __init__(
        self,
        servo: ServoController,
        drivers: Mapping[ArmSide, ArmDriver],
        estimators: Mapping[ArmSide, Estimator],
        receptacle: Receptacle,
        cfg: SafetyConfig,
        sink: EventSink,
        told: Callable[[ArmSide, str, float], None] | None = None,
    ) -> None:
        self.servo, self.drivers, self.estimators, self.cfg, self.sink = servo, drivers, estimators, cfg, sink
        self.told = told  # the brain, told of each trip: (arm, kind, the clearance it wants beyond its plans' [m])
        walls = receptacle.walls()
        self._centres = np.array([c for c, _ in walls])
        self._sizes = np.array([s for _, s in walls])
        self._walls_lo = (self._centres - self._sizes / 2).min(axis=0)
        self._walls_hi = (self._centres + self._sizes / 2).max(axis=0)
        self._still: dict[ArmSide, tuple[bytes, float, Array, _Swept]] = {}  # a still arm's capsules, kept
        self._corrections: dict[ArmSide, tuple[Array, Array, Array]] = {}
        self._covered: tuple[object, float] | None = None  # (the motions checked, until when they are covered)
        self._beliefs: dict[ArmSide, tuple[Array, Array]] = {}  # each arm's belief at the last check
        self.relief: HeightField | None = None  # the surface as the brain measured it (a cavity); None: z = 0

    def attach(self) -> None:
        """Run at every servo tick from now on."""
        self.servo.on_servo_tick(self.tick)

    def detach(self) -> None:
        self.servo.on_servo_tick(None)

    def tick(self, t: float) -> None:
        """One servo tick: predict, and halt the arms whose motion would cross the margin while
        coming nearer (a motion that opens the clearance is let run, so that arms held close
        can part)."""
        moving = [arm for arm, d in self.drivers.items() if d.is_moving()]
        if not moving:
            self._covered = None
            return
        # The last check covered the commanded motions over its whole horizon: while they are
        # the same (no new command, no halt, the jaws as they were), the next check is due
        # halfway along it, and the ticks between are covered by it.
        motions = tuple(
            (arm, arm in moving, self.servo.revision(arm), d.grasp(), self.servo.grasp_target(arm))
            for arm, d in self.drivers.items()
        )
        if self._covered is not None and self._covered[0] == motions and t < self._covered[1] and self._same_beliefs():
            return
        cfg = self.cfg
        swept = {arm: self._swept(arm, arm in moving) for arm in self.drivers}
        halt: dict[ArmSide, tuple[str, float]] = {}
        for arm in moving:
            s = swept[arm]
            for kind, (ahead, now) in (("receptacle", self._to_walls(s)), ("surface", self._to_surface(s))):
                if ahead - cfg.max_growth_m < cfg.env_margin_m and ahead < now - CLOSING_M:
                    ahead -= self._growth(arm, s, t)
                    if ahead < cfg.env_margin_m:
                        halt.setdefault(arm, (kind, ahead))
        if len(swept) == 2:
            (a, sa), (b, sb) = swept.items()
            ahead, now = _between(sa, sb, cfg.margin_m + SQRT2 * cfg.max_growth_m)
            if ahead - SQRT2 * cfg.max_growth_m < cfg.margin_m and ahead < now - CLOSING_M:
                ahead -= float(np.hypot(self._growth(a, sa, t), self._growth(b, sb, t)))
                if ahead < cfg.margin_m:
                    for arm in (x for x in (a, b) if x in moving):
                        halt.setdefault(arm, ("arm", ahead))
        self._covered = None if halt else (motions, t + 0.5 * cfg.horizon_s)
        self._beliefs = {arm: (sw.q, self.estimators[arm].estimate(sw.q)) for arm, sw in swept.items()}
        for arm, (kind, clearance) in halt.items():
            # Jaws that close into the other arm stop too (seen: paper, two arms, packed, seed 10,
            # the left jaws closing on a fragment 0.23 mm into the right jaws, halted in vain).
            self.servo.halt_arm(arm, jaws=kind == "arm")
            self.sink.emit(SafetyTripped(t, arm, kind, float(clearance)))
            if self.told is not None:
                worst = (
                    cfg.margin_m + SQRT2 * cfg.max_growth_m if kind == "arm" else cfg.env_margin_m + cfg.max_growth_m
                )
                self.told(arm, kind, worst)

    def _same_beliefs(self) -> bool:
        """Whether every estimator believes what it did at the last check (a look since may
        have moved a belief by millimetres)."""
        return all(np.array_equal(self.estimators[arm].estimate(q), pose) for arm, (q, pose) in self._beliefs.items())

    def _swept(self, arm: ArmSide, moving: bool) -> _Swept:
        """The arm's capsules at its poses along the horizon (one pose when still)."""
        est, drv = self.estimators[arm], self.drivers[arm]
        now = self.servo.setpoint_ahead(arm, 0.0)
        grasp = drv.grasp()
        if not moving:
            kept = self._still.get(arm)
            if kept is not None and kept[:2] == (now.tobytes(), grasp) and np.array_equal(est.estimate(now), kept[2]):
                kept[3].growth = None  # the predicted error grows with time: worked out again when needed
                return kept[3]
        n = max(int(np.ceil(self.cfg.horizon_s / SAMPLE_EVERY_S)), 2)
        steps = range(1, n + 1) if moving else range(0)
        Q = np.array([now] + [self.servo.setpoint_ahead(arm, self.cfg.horizon_s * k / n) for k in steps])
        Q = Q + self._correction(arm, now)
        target = self.servo.grasp_target(arm)
        # Jaws on their way to another opening: the capsules at it and halfway to it too (the
        # first block, at the opening now, starts with the pose now).
        openings = [grasp] + ([0.5 * (grasp + target), target] if abs(target - grasp) > 1e-6 else [])
        F = ArmGeometry(arm, est.T_world_rcm, grasp).world_frames(Q)
        ends = [ArmGeometry(arm, est.T_world_rcm, g).capsules(F) for g in openings]
        a = np.concatenate([e[0].reshape(-1, 3) for e in ends])
        b = np.concatenate([e[1].reshape(-1, 3) for e in ends])
        r = np.tile(CAPSULE_RADII, len(Q) * len(openings))
        lo = np.minimum(a, b).min(axis=0) - r.max()
        hi = np.maximum(a, b).max(axis=0) + r.max()
        out = _Swept(a, b, r, np.tile(ON_SURFACE, len(Q) * len(openings)), lo, hi, now)
        if not moving:
            self._still[arm] = (now.tobytes(), grasp, est.estimate(now), out)
        return out

    def _correction(self, arm: ArmSide, q: Array) -> Array:
        """The estimator's correction (believed true joints less encoder joints) at ``q``. An
        estimator whose correction varies smoothly with q (``smooth_correction``: the paper's,
        an inverse kinematics per call) has it kept while the arm stays within ``REUSE_Q`` of
        where it was worked out and its belief there is unchanged."""
        est = self.estimators[arm]
        kept = self._corrections.get(arm)
        if not getattr(est, "smooth_correction", False):  # e.g. a backlash term: exact, each tick
            return est.joint_estimate(q) - q
        if kept is not None:
            q_ref, pose, corr = kept
            if np.all(np.abs(q - q_ref) <= REUSE_Q) and np.array_equal(est.estimate(q_ref), pose):
                return corr
        corr = est.joint_estimate(q) - q
        self._corrections[arm] = (q.copy(), est.estimate(q), corr)
        return corr

    def _growth(self, arm: ArmSide, s: _Swept, t: float) -> float:
        """How much the arm's capsules grow for its estimate's predicted tip error [m]."""
        if s.growth is None:
            sigma = self.estimators[arm].sigma_m(s.q, t)
            s.growth = min(self.cfg.sigmas * sigma, self.cfg.max_growth_m) if np.isfinite(sigma) else 0.0
        return s.growth

    def _to_walls(self, s: _Swept) -> tuple[float, float]:
        """Clearance of the arm's capsules to the receptacle's walls over the horizon, and now
        [m] (far: a lower bound, for both)."""
        far = box_gap(s.lo, s.hi, self._walls_lo, self._walls_hi)
        if far > self.cfg.env_margin_m + self.cfg.max_growth_m:
            return far, np.inf
        d = (segment_box_distances(s.a, s.b, self._centres, self._sizes) - s.r[:, None]).min(axis=1)
        return float(d.min()), float(d[:N_CAPSULES].min())

    def _to_surface(self, s: _Swept) -> tuple[float, float]:
        """Clearance of the shaft and wrist capsules to the worksurface over the horizon, and
        now [m]: the plane z = 0, or the relief the brain measured."""
        if self.relief is None:
            above = np.minimum(s.a[:, 2], s.b[:, 2])
        else:
            above = np.full(len(s.a), np.inf)
            above[s.surface] = self.relief.segment_clearance(s.a[s.surface], s.b[s.surface])[0]
        low = np.where(s.surface, above - s.r, np.inf)
        return float(low.min()), float(low[:N_CAPSULES].min())


def _between(first: _Swept, second: _Swept, near_m: float) -> tuple[float, float]:
    """The least clearance between any capsule of one arm's poses and any of the other's over
    the horizon (every pose of one against every pose of the other: their timing within the
    horizon is not assumed), and between their poses now [m]; beyond ``near_m`` only a lower
    bound (their boxes' gap), for both."""
    far = box_gap(first.lo, first.hi, second.lo, second.hi)
    if far > near_m:
        return far, np.inf
    i = np.repeat(np.arange(len(first.a)), len(second.a))
    j = np.tile(np.arange(len(second.a)), len(first.a))
    d = segment_distances(first.a[i], first.b[i], second.a[j], second.b[j]) - first.r[i] - second.r[j]
    now = (i < N_CAPSULES) & (j < N_CAPSULES)
    return float(d.min()), float(d[now].min())
