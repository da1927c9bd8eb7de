"""One arm's task as a state machine (paper, Section IV-A): fetch a fragment, over it with the
jaws open, down around it, close, lift, check the pickup with the cameras, take the receptacle
token, over the receptacle, open, give the token back, and again until none is left.

The machine is pure logic: each cycle the executor hands it what the robot believes (the
estimated jaw pose, the fragments seen) and asks what the arm should do next, an
:class:`Intent`; the executor plans and moves, and reports back when a move fails or a pickup
check has its verdict. Recovery follows the paper's failure modes: an empty pickup check
opens the jaws and gives the fragment back (grasp failure, pickup failure, a false detection);
a fragment dropped on the way or outside the receptacle is simply seen again on the surface
and fetched again; a place that keeps failing is left alone after a few attempts. A move given
up because its plans kept failing backs off: the jaws open, the arm goes to its safe pose (home,
above the surface) and waits there for a person's word (``stuck``) before it goes on.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.events import AttemptEnded, BackedOff, EventSink, NullSink, StageEntered
from autonomy.execution.clutter import covered, grasp_base, supports
from autonomy.execution.coordination import Candidate, FragmentAllocator, ReceptacleToken
from autonomy.execution.poses import drop_pose, grasp_poses, home_pose
from autonomy.geometry import Array, pose_error
from autonomy.kinematics import ArmSide, JointLimits, fk
from autonomy.perception.fragments import FragmentDetection
from autonomy.planning.collision import Box
from autonomy.scene import Receptacle
from autonomy.surface import HeightField, surface_height


def fragment_box(det: FragmentDetection, name: str, relief: HeightField | None = None) -> Box:
    """A detected fragment as a box obstacle: its outline's minimum-area rectangle, from the
    surface under its centroid (z = 0, or the ``relief`` measured) to its top."""
    (cx, cy), (w, h), deg = cv2.minAreaRect(det.outline.astype(np.float32))
    a = np.deg2rad(deg)
    R = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    top = float(det.centroid[2])
    if relief is None:
        return Box(name, np.array([cx, cy, top / 2]), R, np.array([w / 2, h / 2, top / 2]))
    base = min(surface_height(relief, float(det.centroid[0]), float(det.centroid[1])), top - 0.001)
    return Box(name, np.array([cx, cy, (top + base) / 2]), R, np.array([w / 2, h / 2, (top - base) / 2]))


Stage = Literal[
    "fetch", "approach", "descend", "close", "lift", "check", "put back", "token", "carry", "release", "home", "idle",
    "manual", "back off",
]  # fmt: skip
"""The task's stages, in the order a fragment goes through them ("put back": the pickup check
saw nothing; "manual": a move to a person's target; "back off": to the safe pose after a move
given up for its plans)."""


@dataclass(frozen=True)
class Beliefs:
    """What the robot believes at one look: time [s], estimated T_world_gripper, encoder
    joints, the fragments on the surface (as approved by the supervisor), and the joint limits
    in estimated joints that the planner will impose (the encoders' limits moved by the
    estimator's correction; the nominal limits when None)."""

    t: float
    T_gripper: Array
    q: Array
    fragments: tuple[FragmentDetection, ...]
    limits: JointLimits | None = None
    relief: HeightField | None = None  # the surface as measured (None: flat, z = 0)


@dataclass(frozen=True)
class Move:
    """Go to ``target`` (T_world_gripper); ``fragment``: the place (x, y) of the fragment the jaws
    may touch on this move (the one being grasped or carried), or None. ``then``: the move that
    follows once this one has arrived (over the fragment, the descent; lifted, the carry), so
    that the executor may plan both at once and, if the arm arrives where the plan said, run
    the second without planning again. ``short_of_receptacle``: travel only until just
    outside the receptacle, and wait there (for the token)."""

    stage: Stage
    target: Array
    tol_m: float
    tol_rad: float
    fragment: tuple[float, float] | None
    then: Move | None = None
    short_of_receptacle: bool = False  # go only as far as the receptacle's edge (waiting for the token)
    speed_mps: float | None = None  # a person's tip-speed cap [m/s] (manual moves); None: the arm's limit


@dataclass(frozen=True)
class Jaws:
    stage: Stage
    closed: bool


@dataclass(frozen=True)
class Check:
    """Look between the jaws: is the fragment held?"""

    stage: Stage


@dataclass(frozen=True)
class Wait:
    """Nothing to do this cycle: ``reason`` is ``token`` (the other arm is at the receptacle),
    ``idle`` (no fragment for this arm), ``unreachable`` (its fragment was out of reach) or
    ``stuck`` (backed off after failed plans, waiting for a person's word)."""

    stage: Stage
    reason: str


Intent = Move | Jaws | Check | Wait


@dataclass
class Attempt:
    """The accounting of one attempt at one fragment (times in trial seconds)."""

    arm: ArmSide
    x: float
    y: float
    t_start: float
    t_end: float | None = None
    removed: bool = False
    stage: str = ""
    reason: str = ""
    replans: int = 0
    perception_s: float = 0.0
    planning_s: float = 0.0
    movement_s: float = 0.0
    waiting_s: float = 0.0


@dataclass
class _Poses:
    above: Array
    down: Array
    lift: Array
    drop: Array | None = None
    home: Array | None = None


@dataclass
class ArmTaskMachine:
    """The state machine of one arm's debridement task."""

    arm: ArmSide
    T_world_rcm: Array  # the registered base, for reachability of grasp poses
    receptacle: Receptacle
    allocator: FragmentAllocator
    token: ReceptacleToken
    cfg: ExecutionConfig = field(default_factory=ExecutionConfig)
    sink: EventSink = field(default_factory=NullSink)
    stage: Stage = "fetch"
    attempt: Attempt | None = None
    attempts: list[Attempt] = field(default_factory=list)
    _poses: _Poses | None = None
    _jaw_angle: float = 0.0
    _plans_this_move: int = 0
    _rejections: int = 0
    _backing: tuple[str, Array | None] | None = None  # backing off: why, and the safe pose once chosen
    stuck: str | None = None  # backed off and waiting for a person's word: why (see ``take_stuck``)

    # ---- what next -------------------------------------------------------------------------
    def intent(self, b: Beliefs) -> Intent:
        """What the arm should do now, given the beliefs of this look (advances past reached poses)."""
        self._return_token_when_clear(b)
        for _ in range(12):  # stages that complete at once chain within one look
            out = self._step(b)
            if out is not None:
                return out
        raise RuntimeError(f"{self.arm} arm: the task did not settle (stage {self.stage})")

    def _step(self, b: Beliefs) -> Intent | None:
        c = self.cfg
        tol_rad = float(np.deg2rad(c.tol_deg))
        if self.stuck is not None:
            return Wait("idle", "stuck")
        if self.stage in ("fetch", "idle"):
            return self._fetch(b)
        if self.stage == "back off":
            return self._back_off(b)
        assert self._poses is not None or self.stage == "home"
        if self.stage == "home":  # where the last carry planned to go on to, if it did
            last = self._poses.home if self._poses is not None else None
            target = last if last is not None else self.home_pose(b)
            if target is None or self._at(b, target, c.via_tol_m, tol_rad):
                self._enter("idle", b.t)
                return Wait("idle", "idle")
            return Move("home", target, c.via_tol_m, tol_rad, None)
        assert self._poses is not None and self.attempt is not None
        here = (self.attempt.x, self.attempt.y)
        if self.stage == "approach":
            if self._at(b, self._poses.above, c.via_tol_m, tol_rad):
                self._enter("descend", b.t)
                return None
            descend = Move("descend", self._poses.down, c.grasp_tol_m, tol_rad, here)
            return Move("approach", self._poses.above, c.via_tol_m, tol_rad, None, descend)
        if self.stage == "descend":
            if self._at(b, self._poses.down, c.grasp_tol_m, tol_rad):
                self._enter("close", b.t)
                return None
            return Move("descend", self._poses.down, c.grasp_tol_m, tol_rad, here)
        if self.stage == "close":
            self._enter("lift", b.t)
            return Jaws("close", True)
        if self.stage == "lift":
            if self._at(b, self._poses.lift, c.via_tol_m, tol_rad):
                self._enter("check", b.t)
                return None
            carry = None if self._drop(b) is None else self._carry(b, here)
            return Move("lift", self._poses.lift, c.via_tol_m, tol_rad, here, carry)
        if self.stage == "check":
            return Check("check")
        if self.stage == "put back":  # the check saw nothing: open where we are, try again
            self._end(False, "pickup", "nothing seen between the jaws after lifting", b.t)
            self._enter("fetch", b.t)
            return Jaws("put back", False)
        if self.stage == "token":
            if not self.token.try_acquire(self.arm, b.t):
                if self._drop(b) is None or not c.overlap:
                    return Wait("token", "token")
                return replace(self._carry(b, here), short_of_receptacle=True)  # as near as it may
            if self._drop(b) is None:
                self._fail("carry", "no reachable pose over the receptacle", b.t)
                return Jaws("put back", False)
            self._enter("carry", b.t)
            return None
        if self.stage == "carry":
            assert self._poses.drop is not None
            if self._at(b, self._poses.drop, c.drop_tol_m, tol_rad):
                self._enter("release", b.t)
                return None
            return self._carry(b, here)
        if self.stage == "release":
            self._end(True, "done", "", b.t)
            self._enter("fetch", b.t)
            return Jaws("release", False)
        raise AssertionError(self.stage)

    def _fetch(self, b: Beliefs) -> Intent | None:
        # Healthy tissue, and what may be, stays where it is: only the surely diseased is fetched;
        # and in clutter the top one first (what something lies on waits).
        on = supports(b.fragments, b.relief, self.cfg)  # in clutter: which detection lies on which
        under = covered(b.fragments, b.relief, self.cfg, on)
        cands = [
            Candidate(i, float(d.centroid[0]), float(d.centroid[1]))
            for i, d in enumerate(b.fragments)
            if d.p_diseased >= self.cfg.tissue_min_p and i not in under
        ]
        tip = (self.T_world_rcm @ fk(b.q, self.arm))[:3, 3]
        pick = self.allocator.request(self.arm, cands, b.t, tuple(float(v) for v in tip))
        if pick is None:
            if self.stage == "idle":
                return Wait("idle", "idle")
            self._enter("home", b.t)
            return None
        det = b.fragments[pick.index]
        self.attempt = Attempt(self.arm, pick.x, pick.y, b.t)
        self._plans_this_move = self._rejections = 0
        x, y, top = float(det.centroid[0]), float(det.centroid[1]), float(det.centroid[2])
        base = grasp_base(pick.index, b.fragments, b.relief, self.cfg, on)
        poses = grasp_poses(self.arm, self.T_world_rcm, x, y, det.jaw_angle, top, self.cfg, b.q, b.limits, base)
        if poses is None:
            # Given back (the place counts a failure); the next look offers the next fragment.
            self._fail("approach", "no reachable grasp at the fragment", b.t)
            return Wait("fetch", "unreachable")
        above, down, lift = poses
        self._poses = _Poses(above[0], down[0], lift)
        self._jaw_angle = det.jaw_angle
        self._enter("approach", b.t)
        return None

    # ---- reports from the executor ---------------------------------------------------------
    def planned(self) -> None:
        """A plan for this arm's current move was made (counted towards the move's budget)."""
        self._plans_this_move += 1
        if self.attempt is not None:
            self.attempt.replans += 1

    def over_budget(self) -> bool:
        return self._plans_this_move >= self.cfg.max_plans_per_move

    def move_failed(self, reason: str, t: float, rejected: bool = False, back_off: bool = False) -> Jaws | None:
        """The current move cannot go on: a failed plan, a rejected plan, too many replans.

        A rejected plan is planned again, up to ``max_rejections`` in a row. Otherwise the
        attempt ends: the jaws open (returned as the intent to carry out) and the fragment
        goes back to the allocator. Moving home is simply given up. With ``back_off`` (the
        plans kept failing) and ``execution.back_off`` the arm then goes to its safe pose and
        waits for a person's word; a back-off that cannot be planned either waits where it is.
        """
        if rejected:
            self._rejections += 1
            if self._rejections < self.cfg.max_rejections:
                return None
        if self.stage == "back off":
            self._stuck_now(t)
            return None
        if self.stage == "home":
            self._enter("idle", t)
            return None
        if not (back_off and self.cfg.back_off):
            return self._fail(self.stage, reason, t)
        jaws = self._fail(self.stage, reason, t, then="back off")
        self._backing = (reason, None)
        self.sink.emit(BackedOff(t, self.arm, reason))
        return jaws

    def take_stuck(self) -> str | None:
        """Why the arm backed off, once it is at its safe pose (or could not get there): the
        question to ask a person, handed out once. The task waits, ``idle``, until ``resume``."""
        why, self.stuck = self.stuck, None
        return why

    def pickup_checked(self, holding: bool, t: float) -> None:
        if self.stage != "check":
            raise ValueError(f"{self.arm} arm: a pickup check arrived in stage {self.stage}")
        self._enter("token" if holding else "put back", t)

    def moved(self) -> None:
        """A step of the current move was carried out (resets the supervisor's rejection count)."""
        self._rejections = 0

    def hand_over(self, t: float) -> Jaws | None:
        """A person takes the arm over: the attempt ends, the fragment and the token go back."""
        out = None
        self._backing = self.stuck = None  # a person has the arm: nothing left to ask about it
        if self.attempt is not None:
            out = self._fail(self.stage, "the arm was taken over by hand", t)
        self._enter("fetch", t)
        return out

    def fault(self, why: str, t: float) -> None:
        """The arm halted for a fault: the attempt ends where it is (the jaws stay as they are:
        a faulty arm does not move), the fragment and the token go back, and the task is over."""
        if self.attempt is not None:
            self._end(False, self.stage, f"arm fault: {why}", t)
        if self.token.holds(self.arm):
            self.token.release(self.arm, t)
        self._backing = self.stuck = None  # the fault's question is asked instead
        self._enter("idle", t)

    def resume(self, t: float) -> None:
        """A person let the arm go on after a fault: its task starts again from the next fragment."""
        self.stuck = None
        self._enter("fetch", t)

    @property
    def finished(self) -> bool:
        return self.stage == "idle" and self.stuck is None

    def _back_off(self, b: Beliefs) -> Intent:
        """To the safe pose (chosen once), then stuck: a person is asked whether the arm goes on."""
        assert self._backing is not None
        why, target = self._backing
        if target is None:
            target = self.home_pose(b)
            self._backing = (why, target)
        tol_rad = float(np.deg2rad(self.cfg.tol_deg))
        if target is None or self._at(b, target, self.cfg.via_tol_m, tol_rad):
            self._stuck_now(b.t)
            return Wait("back off", "stuck")
        return Move("back off", target, self.cfg.via_tol_m, tol_rad, None)

    def _stuck_now(self, t: float) -> None:
        assert self._backing is not None
        self.stuck, self._backing = self._backing[0], None
        self._enter("idle", t)

    # ---- helpers ---------------------------------------------------------------------------
    def _drop(self, b: Beliefs) -> Array | None:
        """The attempt's pose over the receptacle, chosen once (None when out of reach)."""
        assert self._poses is not None
        if self._poses.drop is None:
            drop = drop_pose(self.arm, self.T_world_rcm, self.receptacle, self._jaw_angle, self.cfg, b.q, b.limits)
            self._poses.drop = None if drop is None else drop[0]
        return self._poses.drop

    def _carry(self, b: Beliefs, here: tuple[float, float]) -> Move:
        """The move over the receptacle, and home after it (where the arm goes if nothing is left)."""
        assert self._poses is not None and self._poses.drop is not None
        c, tol_rad = self.cfg, float(np.deg2rad(self.cfg.tol_deg))
        if self._poses.home is None:  # chosen once per attempt, so that a path planned to it can be kept
            self._poses.home = self.home_pose(b)
        home = self._poses.home
        after = None if home is None else Move("home", home, c.via_tol_m, tol_rad, None)
        return Move("carry", self._poses.drop, c.drop_tol_m, tol_rad, here, after)

    def home_pose(self, b: Beliefs) -> Array | None:
        found = home_pose(self.arm, self.T_world_rcm, self.cfg, b.q, b.limits)
        return None if found is None else found[0]

    def _at(self, b: Beliefs, T: Array, tol_m: float, tol_rad: float) -> bool:
        dp, dr = pose_error(b.T_gripper, T)
        return dp <= tol_m and dr <= tol_rad

    def _enter(self, stage: Stage, t: float) -> None:
        if stage != self.stage:
            self.stage = stage
            self._plans_this_move = 0
            self.sink.emit(StageEntered(t, self.arm, stage))

    def _fail(self, stage: Stage, reason: str, t: float, then: Stage = "fetch") -> Jaws:
        self._end(False, stage, reason, t)
        self._enter(then, t)
        return Jaws("put back", False)

    def _end(self, removed: bool, stage: str, reason: str, t: float) -> None:
        a = self.attempt
        if a is None:
            return
        a.t_end, a.removed, a.stage, a.reason = t, removed, stage, reason
        self.attempts.append(a)
        self.attempt = None
        self._poses = None
        if self.allocator.held(self.arm) is not None:
            self.allocator.release(self.arm, t, removed)
        self.sink.emit(AttemptEnded(t, self.arm, a.x, a.y, removed, stage, reason, a.replans))

    def _return_token_when_clear(self, b: Beliefs) -> None:
        """The token goes back once the fragment is dropped: from then on the arm leaving the
        receptacle and the arm coming to it are planned together, which keeps them apart."""
        if self.token.holds(self.arm) and self.stage not in ("token", "carry", "release"):
            self.token.release(self.arm, b.t)
