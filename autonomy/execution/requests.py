"""Planner requests: what each arm asks of the centralized planner this cycle (its task, its
joint limits in estimated joints, the obstacles it may touch), the planner's settings (the
arms' margin grown by their predicted error), and each call charged to the clock.

Plans are made in the arms' estimated true joints; the encoders must keep the real joint
limits, so the limits move by the estimator's correction and shrink by a margin for its change
along a plan (grown for a stage whose commands overshot them before).
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import replace

import numpy as np

from autonomy.config import ExecutionConfig, PlanningConfig
from autonomy.events import EventSink, PlanComputed
from autonomy.execution.arm_task import Move, fragment_box
from autonomy.execution.charges import ComputeCharges
from autonomy.execution.look import Look
from autonomy.execution.slots import ArmSlot
from autonomy.execution.steps import beyond_limits, encoder_commands
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide, JointLimits
from autonomy.perception.fragments import FragmentDetection
from autonomy.planning.collision import Box, Relief
from autonomy.planning.planner import Plan, plan
from autonomy.planning.task import ArmTask
from autonomy.ports import Clock
from autonomy.surface import HeightField

Joints = dict[ArmSide, Array]


class PlanRequests:
    """Builds the planner's problems for the arms and runs them, charging the compute."""

    def __init__(
        self,
        slots: dict[ArmSide, ArmSlot],
        walls: list[Box],
        cfg: ExecutionConfig,
        plan_cfg: PlanningConfig,
        clock: Clock,
        sink: EventSink,
        camera_position: Array,
        charges: ComputeCharges | None = None,
    ) -> None:
        self.slots, self.walls, self.cfg, self.plan_cfg = slots, walls, cfg, plan_cfg
        self.clock, self.sink, self.camera_position = clock, sink, camera_position
        self.charges = charges or ComputeCharges(cfg)
        self.compute_s: list[float] = []  # every planner call's charged compute [s]
        self.relief: HeightField | None = None  # the surface as the looks measured it (None: flat)

    # ---- the problem ----------------------------------------------------------------------
    def obstacles(self, surface: tuple[FragmentDetection, ...], arms: Iterable[ArmSide] = ()) -> list[Box]:
        """The receptacle's walls and every fragment on the surface, as boxes; the walls grown by
        the most any of ``arms`` (those planned) must keep farther from them (``trip_margin``);
        and the surface's relief, when it is not flat."""
        walls = self.walls if self.plan_cfg.avoid_walls else []  # off only to test the safety monitor
        grow = max((self.slots[a].trip_margin("receptacle") for a in arms), default=0.0)
        if grow > 0:
            walls = [replace(w, half=w.half + grow) for w in walls]
        relief = self.relief
        boxes = walls + [fragment_box(d, f"fragment{i}", relief) for i, d in enumerate(surface)]
        return boxes if relief is None else [Relief.of(relief), *boxes]

    def ignore(self, look: Look, move: Move, arm: ArmSide) -> frozenset[str]:
        """The obstacles an arm's move may touch: its own fragment, seen where it was chosen or
        (part hidden, so misplaced) under the arm's own jaws."""
        if move.fragment is None:
            return frozenset()
        x, y = move.fragment
        near = self.cfg.same_fragment_m**2
        return frozenset(
            f"fragment{i}"
            for i, d in enumerate(look.surface)
            if (float(d.centroid[0]) - x) ** 2 + (float(d.centroid[1]) - y) ** 2 <= near or look.under_jaws(d, [arm])
        )

    def limits(self, slot: ArmSlot, q_true: Array, q_enc: Array) -> JointLimits:
        """One arm's joint limits in estimated true joints, so that its encoder commands keep the
        real ones; they always contain where the arm is now."""
        base = JointLimits()
        corr = q_true - q_enc
        margin = np.asarray(self.cfg.limit_margin) + (slot.extra_margin[1] if slot.extra_margin is not None else 0.0)
        lo = np.minimum(base.lo() + corr + margin, q_true - 1e-6)
        hi = np.maximum(base.hi() + corr - margin, q_true + 1e-6)
        return JointLimits(tuple(lo), tuple(hi))

    def task(
        self,
        slot: ArmSlot,
        look: Look,
        move: Move | None,
        q_true: Array,
        q_enc: Array,
        brushed: frozenset[str] = frozenset(),
    ) -> ArmTask:
        """The arm's part of the problem: its move, or standing where it is (``move`` None);
        a grasp may also touch the ``brushed`` neighbours (see ``plan``)."""
        if move is None:
            return ArmTask(slot.geometry(), q_true, path=np.repeat(q_true[None], self.plan_cfg.waypoints, 0))
        limits = self.limits(slot, q_true, q_enc)
        ignore = self.ignore(look, move, slot.name) | (brushed if move.stage == "descend" else frozenset())
        return ArmTask(slot.geometry(), q_true, move.target, ignore=ignore, limits=limits)

    def settings(self, q_enc: Joints) -> PlanningConfig:
        """The planner's settings for this cycle: the arms kept apart by ``margin_sigmas`` times
        their combined predicted tip error more than the margin (an estimator without one adds
        nothing), at most ``max_margin_growth_m``, and by what the safety monitor asked for when
        it halted either of them near the other in the stage it is in. Near the surface and the fragments the
        margin stays: the jaws must reach them, and the last look before a grasp is close by."""
        k = self.cfg.margin_sigmas
        tripped = max((self.slots[arm].trip_margin("arm") for arm in q_enc), default=0.0)
        growth = 0.0
        if k > 0:
            now = self.clock.now()
            sigmas = [self.slots[arm].est.sigma_m(q, now) for arm, q in q_enc.items()]
            growth = min(k * float(np.sqrt(sum(s * s for s in sigmas if np.isfinite(s)))), self.cfg.max_margin_growth_m)
        if growth + tripped <= 0:
            return self.plan_cfg
        return replace(self.plan_cfg, arm_extra_m=self.plan_cfg.arm_extra_m + growth + tripped)

    # ---- planning -------------------------------------------------------------------------
    def plan(
        self,
        moving: list[ArmSide],
        moves: dict[ArmSide, Move],
        look: Look,
        obstacles: list[Box],
        q_true: Joints,
        q_enc: Joints,
        fixed: dict[ArmSide, Array] | None = None,
        brushed: frozenset[str] = frozenset(),
    ) -> Plan:
        """Plan the ``moving`` arms; the others stand where they are, or follow their ``fixed`` path.

        A grasp whose jaws would end inside a neighbouring fragment's box by at most
        ``neighbour_touch_m`` is planned again with that fragment let touch (``brushed``): the box
        is the hull of a soft fragment's outline, and brushing it is no collision (taking it
        too is the paper's multiple grasp)."""
        fixed = fixed or {}
        tasks = [
            ArmTask(slot.geometry(), q_true[arm], path=fixed[arm])
            if arm in fixed and arm not in moving
            else self.task(slot, look, moves.get(arm) if arm in moving else None, q_true[arm], q_enc[arm], brushed)
            for arm, slot in self.slots.items()
        ]
        if len(moving) == 1 and len(tasks) == 2:
            tasks.sort(key=lambda t: t.path is not None)  # the planned arm first
        result = self.run(moving, tasks, obstacles, q_enc)
        if result.inside is not None:
            arm, what, depth = result.inside
            move = moves.get(arm)
            grasp = move is not None and move.stage == "descend" and what.startswith("fragment")
            if grasp and what not in brushed and depth <= self.cfg.neighbour_touch_m:
                return self.plan(moving, moves, look, obstacles, q_true, q_enc, fixed, brushed | {what})
        return result

    def run(self, arms: list[ArmSide], tasks: list[ArmTask], obstacles: list[Box], q_enc: Joints) -> Plan:
        """One call of the planner, its compute charged to the clock and reported for ``arms``."""
        t0 = time.perf_counter()
        result = plan(tasks, obstacles, self.settings(q_enc), self.camera_position)
        measured = time.perf_counter() - t0
        compute = self.charges.charge("planning", measured)
        budget = self.plan_cfg.budget_ms / 1e3
        if budget > 0 and compute > budget:  # not done in time: a failed plan, stopped at its budget
            compute = budget
            why = f"no plan within the {self.plan_cfg.budget_ms:g} ms budget"
            result = Plan("timeout", why, {}, result.iterations, result.qp_solves, compute)
        self.clock.sleep(compute)
        self.compute_s.append(compute)
        for arm in arms:
            self.sink.emit(
                PlanComputed(
                    self.clock.now(), arm, result.status, result.compute_s, result.iterations, result.min_clearance_m
                )
            )
        return result

    def plan_moves(
        self,
        to_plan: dict[ArmSide, Move],
        look: Look,
        obstacles: list[Box],
        q_true: Joints,
        q_enc: Joints,
        fixed: dict[ArmSide, Array],
    ) -> tuple[dict[ArmSide, Array], bool, str]:
        """The arms' plans: together, around the ``fixed`` (kept) paths or else with those arms
        standing; when that fails, each alone with the other holding still (the first that
        works moves). Returns the plans, whether they were made around the kept paths, and why
        planning failed (each arm left without a plan has one more failure counted)."""
        order = sorted(to_plan)
        if not order:
            return {}, False, ""
        result = self.plan(order, to_plan, look, obstacles, q_true, q_enc, fixed)
        coplanned = bool(fixed) and result.ok
        if fixed and not result.ok:  # against the other arm standing instead: it may wait
            result = self.plan(order, to_plan, look, obstacles, q_true, q_enc)
        if result.ok:
            return {arm: result.paths[arm] for arm in order}, coplanned, ""
        for arm in order:  # a plan out of time may well come next time: those are counted apart
            if result.status == "timeout":
                self.slots[arm].plan_timeouts += 1
            else:
                self.slots[arm].plan_failures += 1
        if len(order) == 2:
            for arm in order:
                solo = self.plan([arm], to_plan, look, obstacles, q_true, q_enc)
                if solo.ok:
                    return {arm: solo.paths[arm]}, coplanned, f"{result.status}: {result.reason}"
        return {}, coplanned, f"{result.status}: {result.reason}"

    # ---- from plan to commands ------------------------------------------------------------
    def commands(self, slot: ArmSlot, path: Array, stage: str, q_enc: Array) -> Array | None:
        """Encoder commands for a plan's waypoints after its start, or None when they leave the
        real joint limits: the correction changed along the plan more than the margin allowed
        for, so the stage is planned again with limits pulled in by what they overshot."""
        commands = encoder_commands(slot.est, path[1:], q_enc)
        excess = beyond_limits(commands)
        if excess.max() <= 0:
            return commands
        extra = slot.extra_margin[1] if slot.extra_margin is not None else np.zeros(6)
        grown = np.minimum(extra + excess + 0.01 * (excess > 0), np.asarray(self.cfg.extra_margin_max))
        slot.extra_margin = (stage, grown)
        slot.plan_failures += 1
        return None
