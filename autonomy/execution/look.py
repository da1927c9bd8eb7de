"""One stereo look and what it shows: the frame, its detections, the fragments still on the
surface, and where low jaws hide part of the surface from one camera.

A look waits for the camera (its latency is the clock's), charges the perception compute to
the clock (measured, or fixed for exact replay), and hands each still arm's estimator its
detected gripper pose; a moving arm's joints, read after the latency, no longer match its pose
in the frame, so its estimator only tracks the encoders. A frame not to act on (``stale``) is
not perceived at all; a detected gripper far from its estimate is doubted, confirmed, or taken
as an arm fault (``autonomy.execution.vigilance``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.events import EstimateReset, EventSink, FrameStale, Looked, SightDoubted, SurfaceSurveyed
from autonomy.execution.charges import ComputeCharges
from autonomy.execution.slots import ArmSlot
from autonomy.execution.vigilance import frame_stale
from autonomy.geometry import Array
from autonomy.kinematics import GRASP_OPEN, JAW_LENGTH, ArmSide, capsules
from autonomy.perception.fragments import FragmentDetection
from autonomy.perception.markers import GripperDetection, placed_by_marks
from autonomy.perception.pipeline import Detections, Perception
from autonomy.perception.relief import RELIEF, survey
from autonomy.perception.stereo import DenseStereo
from autonomy.ports import Clock, StereoCamera, StereoFrame
from autonomy.scene import Receptacle
from autonomy.surface import HeightField, surface_height

SURVEY_TRIES = 3  # looks that try to measure the relief before the plane is kept for good


@dataclass(frozen=True)
class Look:
    """What one look shows. ``t``: when its results are in [s]; ``surface``: detections that are
    fragments still to remove; ``low_jaws``: world (x, y) of each arm's estimated jaws that are
    low enough to hide what lies under them."""

    frame: StereoFrame
    detections: Detections
    t: float
    surface: tuple[FragmentDetection, ...]
    low_jaws: dict[ArmSide, Array]
    under_jaws_m: float
    stale: str | None = None  # why the frame is not to act on (nothing was perceived), or None
    doubted: frozenset[ArmSide] = frozenset()  # arms whose detected pose waits for the next look
    faults: dict[ArmSide, str] = field(default_factory=dict)  # arms seen far from their estimate
    relief: HeightField | None = None  # the worksurface as the first look measured it; None: flat

    def under_jaws(self, d: FragmentDetection, arms: list[ArmSide] | None = None) -> bool:
        """Whether a detection lies under an arm's low jaws, which hide part of it from one
        camera, so that its stereo match, and so its place, are not to be trusted."""
        return any(
            float(np.hypot(*(d.centroid[:2] - p))) < self.under_jaws_m
            for arm, p in self.low_jaws.items()
            if arms is None or arm in arms
        )

    def choices(self) -> tuple[FragmentDetection, ...]:
        """The fragments an arm may choose from: on the surface and not under low jaws."""
        return tuple(d for d in self.surface if not self.under_jaws(d))


class Looker:
    """Takes looks: the camera, perception, and the clock they are charged to."""

    def __init__(
        self,
        camera: StereoCamera,
        perception: Perception,
        clock: Clock,
        receptacle: Receptacle,
        cfg: ExecutionConfig,
        sink: EventSink,
        charges: ComputeCharges | None = None,
    ) -> None:
        self.camera, self.perception, self.clock = camera, perception, clock
        self.receptacle, self.cfg, self.sink = receptacle, cfg, sink
        self.charges = charges or ComputeCharges(cfg)
        self.looks = 0
        self.last: Look | None = None  # the last look acted on (a stale one is not kept)
        self._frame_t: float | None = None  # the newest frame's exposure time [s]
        self.relief: HeightField | None = None  # the surface's relief, from the first look (None: flat)
        self._dense: DenseStereo | None = None
        self.told_relief: list[Callable[[HeightField | None], None]] = []  # told the relief once measured
        self.survey_s: float | None = None  # what measuring it took [s] (set-up: not charged to the clock)
        self.survey_note: str | None = None  # why the survey could not measure the relief (the plane is kept)
        self.surveys = 0  # tries so far: one that fails is tried again at the next look, up to SURVEY_TRIES

    def look(self, slots: dict[ArmSide, ArmSlot], ready: set[ArmSide]) -> Look:
        """One stereo frame, perceived; the estimators of the ``ready`` (still) arms observe it."""
        t0 = self.clock.now()
        watched = self.cfg.watch_period_s > 0
        q_ask = {a: s.driver.joints() for a, s in slots.items() if watched and a not in ready and s.driver.is_moving()}
        frame = self.camera.capture()
        t_cam = self.clock.now() - t0
        q_came = {arm: slots[arm].driver.joints() for arm in q_ask}
        stale = frame_stale(frame, self._frame_t, self.clock.now(), self.cfg.max_frame_age_s)
        rest = [s.busy_until for a, s in slots.items() if a in ready and s.busy_until is not None]
        if stale is None and rest and frame.t < max(rest) - 1e-9:
            stale = f"frame exposed at {frame.t:.3f} s, before the arms came to rest"
        self._frame_t = frame.t if self._frame_t is None else max(self._frame_t, frame.t)
        if stale is not None:
            return self._stale(frame, slots, stale)
        det = self.perception.detect(frame)
        compute = self.charges.charge("perception", det.timings["total"])
        self.clock.sleep(compute)
        self.looks += 1
        now = self.clock.now()
        seen, doubted, faults = [], set(), {}
        read: dict[ArmSide, Array] = {}
        for arm, slot in slots.items():
            q = read[arm] = slot.driver.joints()
            g = det.grippers[arm]
            if arm in ready:
                slot.off_path_m.clear()  # at rest: a watch of the next motion starts afresh
            if g.T_world_gripper is not None and arm in ready:
                verdict, error, bound = slot.gate.check(slot.est, g.T_world_gripper, q, now)
                if verdict == "accept" and slot.probation and slot.stepped:  # a step, seen where it was meant to go
                    slot.probation -= 1
                    slot.stepped = False
                if verdict == "doubt":
                    slot.est.track(q)
                    doubted.add(arm)
                    self.sink.emit(SightDoubted(now, arm, error, bound))
                    continue
                if verdict != "accept":  # confirmed, or far beyond any estimate's error: start again from it
                    slot.est.reset()
                    self.sink.emit(EstimateReset(now, arm, error))
                    if verdict == "fault":
                        j = slot.gate.stalled
                        faults[arm] = (
                            f"the gripper was seen {error * 1e3:.1f} mm from where its encoders put it" + _stalled(j)
                        )
                slot.est.observe(g.T_world_gripper, q, now)
                seen.append(arm)
            elif arm in ready and (T_marks := placed_by_marks(g, slot.est.estimate(q), _opening(slot))) is not None:
                self._by_marks(arm, slot, T_marks, q, now, doubted, faults)
            else:
                slot.est.track(q)
        if q_ask and t0 - 1e-9 <= frame.t:  # the moving arms, as a watch sees them
            faults.update(self._off_path(slots, q_ask, q_came, det))
        self.sink.emit(Looked(now, t_cam, compute, len(det.fragments), tuple(seen)))
        if self.survey_s is None:
            self._survey(frame, slots, read)
        low = {}
        for arm, slot in slots.items():
            T = slot.est.estimate(slot.driver.joints())
            p = T[:3, 3] + T[:3, 0] * (0.5 * JAW_LENGTH)  # halfway along the jaws, where a held fragment is
            if p[2] - surface_height(self.relief, p[0], p[1]) < self.cfg.under_jaws_z_m:
                low[arm] = p[:2]
        self.last = Look(
            frame, det, now, self._surface(det), low, self.cfg.under_jaws_m, None, frozenset(doubted), faults,
            self.relief,
        )  # fmt: skip
        return self.last

    def _survey(self, frame: StereoFrame, slots: dict[ArmSide, ArmSlot], read: dict[ArmSide, Array]) -> None:
        """Measure the worksurface's relief from this (the first) frame, the arms where their
        estimators put them at the joints ``read`` for the look left out (``autonomy.perception.relief``).
        Set-up, as the paper's static point cloud: its compute is kept in ``survey_s``, not charged to the clock."""
        t0 = time.perf_counter()
        caps = []
        for arm, slot in slots.items():
            q = slot.est.joint_estimate(read[arm])
            caps += [(c.a, c.b, c.radius) for c in capsules(slot.est.T_world_rcm, q, arm, slot.driver.grasp())]
        if self._dense is None:
            self._dense = DenseStereo(self.perception.calib, scale=RELIEF.scale)
        self.surveys += 1
        try:
            self.relief = survey(self._dense, frame.left, frame.right, caps, RELIEF.area_m, RELIEF, self.receptacle)
            self.survey_note = None
        except (ValueError, IndexError, RuntimeError) as e:  # seen too little, or too little to fill from
            self.relief, self.survey_note = None, f"the survey could not measure the surface: {e}"
        spent = time.perf_counter() - t0
        self.survey_s = spent if self.survey_note is None or self.surveys >= SURVEY_TRIES else None  # else: again
        if self.survey_note is not None or self.relief is not None:  # a flat surface, as always, goes unsaid
            z = self.relief.z if self.relief is not None else np.zeros(1)
            outcome = "measured" if self.survey_note is None else "failed"
            self.sink.emit(
                SurfaceSurveyed(
                    self.clock.now(), outcome, spent, float(z.min()), float(z.max()), self.survey_note or ""
                )
            )
        for tell in self.told_relief:
            tell(self.relief)

    def watch(self, slots: dict[ArmSide, ArmSlot], moving: list[ArmSide]) -> dict[ArmSide, str]:
        """One frame while ``moving`` arms move: each is compared with its estimate at the
        frame's exposure, which lies between the encoders read just before the frame was asked
        for and just after it came (the distance to the segment of estimated tips between them,
        however the motion was timed in between). Returns the arms seen drifting off their paths
        (``_drifting_off``: a stalled joint), with why, to be halted now. Estimators learn
        nothing here: a moving arm's pose and joints are not in step."""
        t_ask = self.clock.now()
        q_ask = {arm: slots[arm].driver.joints() for arm in moving}
        frame = self.camera.capture()
        t_came = self.clock.now()
        q_came = {arm: slots[arm].driver.joints() for arm in moving}
        if frame.t < t_ask - 1e-9 or frame.t > t_came + 1e-9:  # an old frame (frozen camera): no exposure to match
            return {}
        det = self.perception.detect(frame)
        self.clock.sleep(self.charges.charge("perception", det.timings["total"]))
        return self._off_path(slots, q_ask, q_came, det)

    def _off_path(
        self, slots: dict[ArmSide, ArmSlot], q_ask: dict[ArmSide, Array], q_came: dict[ArmSide, Array], det: Detections
    ) -> dict[ArmSide, str]:
        """The moving arms seen off the segment of estimated tips between their encoders read
        before the frame was asked for and after it came as a faulty arm is (``_drifting_off``),
        with why. A good arm shows about 2.3 mm at most, placed by one finger's marks."""
        off: dict[ArmSide, str] = {}
        for arm in q_ask:
            slot, g = slots[arm], det.grippers[arm]
            if not np.isfinite(slot.est.sigma_m(q_came[arm], det.t)):
                continue  # an estimator that keeps no uncertainty is not checked (the paper's)
            a, b = slot.est.estimate(q_ask[arm]), slot.est.estimate(q_came[arm])
            T_seen = g.T_world_gripper if g.T_world_gripper is not None else placed_by_marks(g, b, _opening(slot))
            if T_seen is None:
                continue
            error = _off_segment(T_seen[:3, 3], a[:3, 3], b[:3, 3])
            slot.off_path_m.append((det.t, error))
            if _drifting_off(slot.off_path_m, self.cfg):
                j = slot.gate.diagnose(slot.est, T_seen, q_came[arm])
                off[arm] = f"the gripper was seen {error * 1e3:.1f} mm off its estimate while it moved" + _stalled(j)
        return off

    def _by_marks(
        self, arm: ArmSide, slot: ArmSlot, T_marks: Array, q: Array, now: float, doubted: set, faults: dict
    ) -> None:
        """An arm seen only by some of its marks (jaws too closed for a pose, or a carried fragment
        hiding one finger) is still checked for a fault: a stalled joint or a slipped cable shows
        while it carries, not only once it opens. The marks place it to a few millimetres, so
        only the fault's bound applies, and it must hold at two looks running (the first holds
        the arm for the second); the estimator learns nothing from so rough a pose."""
        slot.est.track(q)
        error = float(np.linalg.norm(T_marks[:3, 3] - slot.est.estimate(q)[:3, 3]))
        if error <= self.cfg.arm_fault_m or not np.isfinite(slot.est.sigma_m(q, now)):
            slot.marks_doubted = False
            return  # near enough, or an estimator that keeps no uncertainty (the paper had no check)
        if not slot.marks_doubted:  # once: held for the next look, which must say the same
            slot.marks_doubted = True
            doubted.add(arm)
            self.sink.emit(SightDoubted(now, arm, error, self.cfg.arm_fault_m))
            return
        slot.marks_doubted = False
        j = slot.gate.diagnose(slot.est, T_marks, q)
        slot.est.reset()
        self.sink.emit(EstimateReset(now, arm, error))
        faults[arm] = f"its marks were seen {error * 1e3:.1f} mm from where its encoders put them" + _stalled(j)

    def _stale(self, frame: StereoFrame, slots: dict[ArmSide, ArmSlot], why: str) -> Look:
        """A look at a frame not to act on: said, the encoders tracked, nothing perceived."""
        now = self.clock.now()
        for slot in slots.values():
            slot.est.track(slot.driver.joints())
        self.sink.emit(FrameStale(now, why, frame.t))
        unseen = {arm: GripperDetection(arm, None, reason="stale frame") for arm in slots}
        return Look(frame, Detections(frame.t, (), unseen), now, (), {}, self.cfg.under_jaws_m, why)

    def _surface(self, det: Detections) -> tuple[FragmentDetection, ...]:
        """Detections that are fragments still to remove: not in the jaws (too high), and not
        over the receptacle (a stereo mismatch among the fragments already in it can put one
        above its floor)."""
        rec, m = self.receptacle, self.cfg.receptacle_margin_m
        return tuple(
            d
            for d in det.fragments
            if float(d.centroid[2]) - surface_height(self.relief, float(d.centroid[0]), float(d.centroid[1]))
            <= self.cfg.max_fragment_z_m
            and not rec.contains(d.centroid, m)
        )


def _off_segment(p: Array, a: Array, b: Array) -> float:
    """Distance [m] of point p from the segment a-b."""
    ab = b - a
    s = float(np.clip((p - a) @ ab / max(float(ab @ ab), 1e-18), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * ab)))


def _drifting_off(seen: list[tuple[float, float]], cfg: ExecutionConfig) -> bool:
    """Whether what a motion's watches saw, (t [s], distance off its path [m]), says the arm is
    faulty: twice running beyond ``arm_fault_m``, or twice beyond ``watch_doubt_m`` and farther
    by ``watch_growth_m`` at no more than ``watch_drift_mps`` (plus ``watch_doubt_m``, what the
    marks' placement may add) over the time between (a stall's error grows with the
    motion; a slipped cable's stays where it jumped to; a highlight taken for a mark jumps
    anywhere, faster than a tip could go)."""
    if len(seen) < 2:
        return False
    (t0, e0), (t1, e1) = seen[-2:]
    if min(e0, e1) > cfg.arm_fault_m:
        return True
    rise = e1 - e0
    return e0 > cfg.watch_doubt_m and cfg.watch_growth_m <= rise <= cfg.watch_drift_mps * (t1 - t0) + cfg.watch_doubt_m


def _stalled(joint: int | None) -> str:
    """The words a fault's reason ends with when a stalled joint was diagnosed."""
    return "" if joint is None else f" (joint {joint + 1} did not follow its motor)"


def _opening(slot: ArmSlot) -> float:
    """The jaws' opening the arm was told [rad]: open before a grasp, closed (on a fragment) after."""
    return GRASP_OPEN if slot.jaws_open else 0.0
