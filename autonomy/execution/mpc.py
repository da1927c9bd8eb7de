"""Model predictive control of one or two arms (paper, Sections V-B and V-C, Fig. 3).

Each cycle: look (one stereo frame; the still arms' estimators take it), ask each arm what next
(its task's intent, a person's target for a manual arm, the supervisor's word on the detections
it chooses from), plan every arm that wants to move together (the centralized planner; an arm
that stays, or moves, is an obstacle where it is), have the supervisor review each plan, let
the schedule say what may run and whether in step, travel at most one step, wait, and charge
the cycle's time to each arm (Table I). The pieces live beside this loop, one concept each:
``look``, ``review``, ``requests``, ``kept``, ``steps``, ``schedule``, ``accounting``, ``slots``.

Plans are made in the arms' estimated true joints and turned into encoder commands through
the estimator's inverse, so that the true jaws follow the plan despite the cable errors. A
question to a person holds only the arm it is about: the loop goes on for the other arm (and
lets sim time pass while every arm that could act waits). A stop halts the arms at the driver's
next servo tick (the latched halt of ``ArmGroup``): the wait or command under way raises
``ArmsHalted`` and the run ends there, with nothing more planned or started.

Faults are met through the ports (``vigilance``): on a stale frame the still arms hold; an arm
whose sight is doubted holds for the next look; an arm seen far from its estimate, or whose
encoders glitch, halts, gives its fragment up and stays still while the other arm goes on. An
arm whose plans keep failing gives its move up, backs off to its safe pose and is asked about
in the same way (``stuck``): it goes on only on the supervisor's word.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from autonomy.config import ExecutionConfig, PlanningConfig
from autonomy.estimation import Estimator
from autonomy.events import ArmFaulted, EventSink, FaultAnswered, JawsCommanded, NullSink, PickupChecked
from autonomy.execution.accounting import ArmAccount, CycleTimes, ExecutionSummary, PlannerBarrier, charge_cycle
from autonomy.execution.arm_task import ArmTaskMachine, Beliefs, Check, Intent, Jaws, Move
from autonomy.execution.charges import ComputeCharges
from autonomy.execution.halves import planned_with, replan_alone, wait_at_edge
from autonomy.execution.kept import keep_rest, plan_ahead, runnable, wanders
from autonomy.execution.look import Look, Looker
from autonomy.execution.requests import Joints, PlanRequests
from autonomy.execution.review import Fragments, Held, Review
from autonomy.execution.schedule import schedule_for
from autonomy.execution.slots import ArmSlot, KeptPath
from autonomy.execution.steps import cut_at, index_at_travel, step_commands, step_cuts, tip_travel
from autonomy.execution.vigilance import EncoderGuard, PoseGate
from autonomy.geometry import Array
from autonomy.kinematics import GRASP_OPEN, ArmSide
from autonomy.perception.pipeline import Perception
from autonomy.planning.collision import receptacle_walls
from autonomy.ports import (
    ArmGroup,
    ArmsHalted,
    AutoSupervisor,
    Clock,
    FaultReview,
    PlanDecision,
    StereoCamera,
    Supervisor,
)
from autonomy.scene import Receptacle

TRIPS_KEPT = 2  # plans keep at most this many safety monitor trips' worth farther from what it halted an arm near
PROBATION_LOOKS = 2  # looks after a step that must agree before an arm let go on after a fault steps as usual


# A step split in two stops and starts again: 80 mm in one step took 2.03 s, in two 2.47 s.
# A held-back arm takes a shorter step only when the other arm's step has longer than this left.
SPLIT_COST_S = 0.5


class MPCExecutor:
    """Runs the arms' task machines to completion by look-plan-step cycles."""

    def __init__(
        self,
        arms: ArmGroup,
        camera: StereoCamera,
        clock: Clock,
        perception: Perception,
        estimators: dict[ArmSide, Estimator],
        machines: dict[ArmSide, ArmTaskMachine],
        receptacle: Receptacle,
        execution: ExecutionConfig | None = None,
        planning: PlanningConfig | None = None,
        supervisor: Supervisor | None = None,
        sink: EventSink | None = None,
        camera_position: Array | None = None,
        charges: ComputeCharges | None = None,
    ) -> None:
        self.group, self.clock, self.machines = arms, clock, machines
        self.cfg = execution or ExecutionConfig()
        self.sink = sink or NullSink()
        self.slots = {
            arm: ArmSlot(
                arm,
                EncoderGuard(drv, clock, self.cfg.encoder_tol_rad),
                estimators[arm],
                machines.get(arm),
                drv.grasp() > 0.5 * GRASP_OPEN,
                gate=PoseGate(self.cfg),
            )
            for arm, drv in arms.arms.items()
        }
        for arm in machines:
            self.slots[arm].account = ArmAccount()
        position = camera_position if camera_position is not None else perception.calib.T_world_left[:3, 3]
        charges = charges or ComputeCharges(self.cfg)  # one stream for both stages: draws replay in order
        self.looker = Looker(camera, perception, clock, receptacle, self.cfg, self.sink, charges)
        walls, plan_cfg = receptacle_walls(receptacle), planning or PlanningConfig()
        self.requests = PlanRequests(self.slots, walls, self.cfg, plan_cfg, clock, self.sink, position, charges)
        self.looker.told_relief.append(lambda relief: setattr(self.requests, "relief", relief))
        self.review = Review(supervisor or AutoSupervisor(), self.sink, self.cfg)
        self.schedule = schedule_for(self.cfg, PlannerBarrier(self.sink))
        self._plans = 0  # plans reviewed, to tell the halves of one plan for both arms
        self.receptacle = receptacle

    # ---- the loop --------------------------------------------------------------------------
    def run(self, time_limit_s: float | None = None, stop: Any = None) -> ExecutionSummary:
        """Cycle until every arm's task is idle with nothing left to fetch, or the time limit.

        ``stop``: an object with an ``is_set()`` method (a threading.Event) to end early, seen
        between cycles; the halt latched in the arms' driver ends the run at once, mid-cycle. The
        questions still waiting are withdrawn however the run ends."""
        limit = self.cfg.time_limit_s if time_limit_s is None else time_limit_s
        cycles = stalled = 0
        reason = "time limit"
        try:
            while self.clock.now() < limit:
                if stop is not None and stop.is_set():
                    reason = "stopped"
                    break
                cycles += 1
                progressed, done = self.cycle()
                if done:  # every task is over; an arm a person kept halted did not finish its own
                    reason = "halted" if any(s.fault is not None for s in self.slots.values()) else "clear"
                    break
                stalled = 0 if progressed else stalled + 1
                if stalled >= self.cfg.stall_cycles and all(s.mode == "auto" for s in self.slots.values()):
                    reason = "stalled"
                    break
        except ArmsHalted:
            reason = "stopped"
        finally:
            for slot in self.slots.values():
                self.review.withdraw(slot)
                if slot.fault_question is not None:
                    slot.fault_question.withdraw()  # type: ignore[attr-defined]
                    slot.fault_question = None
        accounts = {arm: s.account for arm, s in self.slots.items() if s.account is not None}
        return ExecutionSummary(reason, cycles, accounts, self.clock.now(), self.looker.looks, self.requests.compute_s)

    def cycle(self) -> tuple[bool, bool]:
        """One look-plan-step cycle of the arms that are still. Returns (something happened, is
        under way or waits for a person; every task is done)."""
        t0 = self.clock.now()
        ready = {arm for arm, s in self.slots.items() if not s.driver.is_moving()}
        moving_at_start = set(self.slots) - ready
        again, manual = self._look_again(ready)
        look = again or self.looker.look(self.slots, ready)
        t_sensed = self.clock.now()
        self._faults(look, t_sensed)
        if look.stale is not None:  # nothing starts on old sight; a step under way runs out
            ready = set()
        ready -= look.doubted
        intents = self._intents(look, ready, t_sensed, manual)
        acted: set[ArmSide] = set()
        for arm, it in intents.items():
            if isinstance(it, Jaws):
                self._jaws(arm, it)
                acted.add(arm)
        moves = {arm: it for arm, it in intents.items() if isinstance(it, Move)}
        t_plan0 = self.clock.now()
        travel = self._plan_and_step(moves, look, ready) if moves else {}
        t_planned = self.clock.now()
        acted |= set(travel)
        self.schedule.wait(self.slots, self.clock, self.cfg, self._watch, moving_at_start)
        held = any(s.held or s.fault_question is not None for s in self.slots.values())
        busy = any(s.driver.is_moving() for s in self.slots.values())
        if held and not acted and not busy:  # every arm that could act waits for a person
            self.clock.sleep(self.cfg.review_poll_s)
        t_end = self.clock.now()
        self.schedule.settle(self.slots, acted, t_planned, t_end)
        times = CycleTimes(t0, t_sensed, t_plan0, t_planned, t_end)
        charge_cycle(self.slots, ready, intents, acted, travel, times, self.sink)
        busy = any(s.driver.is_moving() for s in self.slots.values())
        stale = look.stale is not None  # holding on a camera that will deliver again is no stall, nor the end
        return bool(acted) or busy or held or stale, not held and not stale and self._done(intents, travel, look, busy)

    def safety_tripped(self, arm: ArmSide, kind: str, wanted_m: float) -> None:
        """The safety monitor halted ``arm`` near the receptacle's walls or the other arm: for the
        rest of the stage it is in, its plans keep ``wanted_m`` (the monitor's margin and its most
        growth for predicted error) farther from them, up to ``TRIPS_KEPT`` trips' worth.
        Otherwise the same plan, from the same belief, would be made and halted again (seen: the
        paper's estimator, blind while carrying and 6 mm off, planned 30 carries that the
        monitor stopped 2 mm short of a wall)."""
        self.slots[arm].note_trip(kind, wanted_m, TRIPS_KEPT)

    def _watch(self) -> None:
        """A frame while arms move: an arm seen drifting off its path is halted at once, mid-step,
        and a person asked about it (as for a fault a look finds)."""
        moving = [arm for arm, s in self.slots.items() if s.driver.is_moving() and s.fault is None]
        if moving:
            for arm, why in self.looker.watch(self.slots, moving).items():
                self._fault(self.slots[arm], why, self.clock.now())

    def _faults(self, look: Look, t: float) -> None:
        """Halt each arm newly found faulty (seen far from its estimate, its encoders glitching):
        it stays where it is, gives its fragment up and asks a person whether it may go on.
        Until they answer it stays halted; the other arm goes on meanwhile. An arm backed off
        after failed plans (``stuck``) is asked the same, without a halt: it is still already."""
        for arm, slot in self.slots.items():
            guard = slot.driver
            glitch = guard.take_glitch() if isinstance(guard, EncoderGuard) else None  # taken either way: said once
            why = look.faults.get(arm) or glitch
            if why is not None and (slot.fault is None or slot.fault_kind == "stuck"):
                self._fault(slot, why, t)
            stuck = slot.machine.take_stuck() if slot.machine is not None and slot.fault is None else None
            if stuck is not None:
                slot.fault, slot.fault_kind = stuck, "stuck"
                slot.fault_question = self.review.supervisor.ask_fault(FaultReview(arm, stuck, t, "stuck"))
            question = slot.fault_question
            answer = None if question is None else question.decision()  # type: ignore[attr-defined]
            if answer is None:
                continue
            slot.fault_question = None
            self.sink.emit(FaultAnswered(t, arm, answer.action, answer.by, slot.fault_kind))
            if answer.action == "approve" and slot.fault_kind == "stuck":  # nothing to reset: on it goes
                slot.fault = None
                if slot.machine is not None:
                    slot.machine.resume(t)
            elif answer.action == "approve":  # looked at and let go on: from the next look, afresh
                slot.fault = None
                slot.gate = PoseGate(self.cfg)
                slot.est.reset()
                slot.probation, slot.stepped = PROBATION_LOOKS, False  # short steps until seen to go where sent
                if not slot.jaws_open:  # what it held when it halted is put back first
                    self._jaws(arm, Jaws("put back", False))
                if slot.machine is not None:
                    slot.machine.resume(t)

    def _fault(self, slot: ArmSlot, why: str, t: float) -> None:
        """Halt an arm found faulty where it is: it gives its fragment up and asks a person."""
        arm = slot.name
        if slot.fault_question is not None:  # a fault outranks the question about a back-off
            slot.fault_question.withdraw()  # type: ignore[attr-defined]
        slot.fault, slot.fault_kind = why, "fault"
        halt = getattr(self.group, "halt_arm", None)
        if halt is not None:
            halt(arm)
            slot.busy_until = min(slot.busy_until, t) if slot.busy_until is not None else None  # still from now
        slot.forget_plans()
        self.review.withdraw(slot)
        self.sink.emit(ArmFaulted(t, arm, why))
        if slot.machine is not None:
            slot.machine.fault(why, t)
        slot.fault_question = self.review.supervisor.ask_fault(FaultReview(arm, why, t))

    def _done(self, intents: dict[ArmSide, Intent], travel: dict, look: Look, busy: bool) -> bool:
        """A person driving every arm (the human baseline) is done when the arms are still (a
        manual arm at its target asks no step), nothing diseased is seen left on the surface
        (healthy tissue stays) and no jaws hold anything; otherwise autonomy is done when every
        task is."""
        manual = [arm for arm, s in self.slots.items() if s.mode == "manual"]
        if busy:
            return False
        if manual:
            return (
                bool(self.machines)
                and set(self.machines) <= set(manual)
                and not travel
                and not any(d.p_diseased >= self.cfg.tissue_min_p for d in look.surface)
                and all(self.slots[a].jaws_open for a in manual)
            )
        return all(m.finished for m in self.machines.values()) and not any(
            isinstance(it, Move) for it in intents.values()
        )

    # ---- what each arm does next -------------------------------------------------------------
    def _intents(
        self, look: Look, ready: set[ArmSide], t: float, manual: dict[ArmSide, Any] | None = None
    ) -> dict[ArmSide, Intent]:
        """Each still arm's intent: a manual arm's target, a held arm's answer (if it came), and
        for the others their task's next step, the token's holder first (so that an arm waiting
        for it can take it in the same look)."""
        fragments = look.choices()
        if manual is None:  # (read already when the last look was to be taken again)
            manual = self.review.modes(self.slots, t, self._jaws)
        intents: dict[ArmSide, Intent] = {}
        for arm, mode in manual.items():
            if arm in ready and self.slots[arm].fault is None:  # a faulty arm moves only once a person lets it
                move = self.review.manual_intent(self.slots[arm], mode, self._jaws)
                if move is not None:
                    intents[arm] = move
        reviewed = False
        for arm, machine in sorted(self.machines.items(), key=lambda kv: not kv[1].token.holds(kv[0])):
            slot = self.slots[arm]
            if arm in manual or arm not in ready or slot.fault is not None:  # a faulty arm waits for a person
                continue
            if slot.held:
                answer = self.review.answered(slot, look, t)
                if answer is None:
                    continue
                got = self._take_answer(slot, *answer)
                if got is not None:  # the detections a person answered for: this look's, for both arms
                    fragments, reviewed = got, True
            if machine.stage in ("fetch", "idle") and not reviewed:
                if self.review.asking_detections(self.slots, arm):
                    continue  # the other arm's question about the same detections: its answer serves both
                got = self.review.detections(slot, fragments, t, (look.frame.left, look.frame.right))
                if got is None:
                    continue  # held: the question waits
                fragments, reviewed = got, True
            intents[arm] = self._intent(slot, look, fragments, t)
        return intents

    def _take_answer(self, slot: ArmSlot, held: Held, answer: Fragments | PlanDecision) -> Fragments | None:
        """A held arm's answer: the detections it may choose from, or a plan decision (an
        approved plan is kept to run from where the arm stands; a rejected one is a failed move)."""
        if not isinstance(answer, PlanDecision):
            return answer
        if answer.action == "approve" and held.path is not None and held.target is not None:
            slot.kept[held.stage] = KeptPath(held.target, held.path, approved=True, plan=held.plan)
        elif answer.action != "approve":
            self._rejected(slot, answer, self.clock.now(), held.stage)
        return None

    def _intent(self, slot: ArmSlot, look: Look, fragments: Fragments, t: float) -> Intent:
        machine, drv, est = slot.machine, slot.driver, slot.est
        assert machine is not None
        q = drv.joints()
        limits = self.requests.limits(slot, est.joint_estimate(q), q)
        beliefs = Beliefs(t, est.estimate(q), q, fragments, limits, self.looker.relief)
        it = machine.intent(beliefs)
        if isinstance(it, Check):
            check = self.looker.perception.pickup_check(look.frame, beliefs.T_gripper, drv.grasp())
            self.sink.emit(PickupChecked(t, slot.name, check.holding, check.confidence))
            machine.pickup_checked(check.holding, t)
            it = machine.intent(beliefs)
        kept = slot.kept.get(it.stage) if isinstance(it, Move) else None  # approved when it was the last plan
        if isinstance(it, Move) and machine.over_budget() and not (kept is not None and kept.approved):
            jaws = machine.move_failed(f"not at the {it.stage} pose after {self.cfg.max_plans_per_move} plans", t)
            return jaws if jaws is not None else machine.intent(beliefs)
        return it

    # ---- acting ----------------------------------------------------------------------------
    def _look_again(self, ready: set[ArmSide]) -> tuple[Look | None, dict[ArmSide, Any] | None]:
        """The look before the jaws closed, again without a new frame, when every still arm with
        a task has only closed its jaws since (``execution.look_after_close`` off): nothing it
        showed of them has moved, so the lift is planned from it. Not when another look came
        between, when that frame is older than a frame may be, or when a person has taken an arm
        meanwhile (the modes are read first, and handed on). Its faults and doubts were dealt
        with when it was taken; the estimators track the encoders as a look's unseen arms do.
        Returns the look (None: take a new one) and the modes if read."""
        last, now = self.looker.last, self.clock.now()
        still = [self.slots[a] for a in ready]
        closed = [s for s in still if s.closed_on is not None]
        others = [s for s in still if s.closed_on is None]
        candidate = all(s.closed_on is last for s in closed)
        for s in closed:
            s.closed_on = None
        # An arm with no task (parked) needs no new frame either; any other still arm does.
        if last is None or not closed or not candidate or any(s.machine is not None for s in others):
            return None, None
        if now - last.frame.t > self.cfg.max_frame_age_s:
            return None, None
        manual = self.review.modes(self.slots, now, self._jaws)
        if manual or not all(s.fault is None and s.mode == "auto" and not s.held for s in still):
            return None, manual
        for slot in self.slots.values():
            slot.est.track(slot.driver.joints())
        return replace(last, t=now, doubted=frozenset(), faults={}), manual

    def _jaws(self, arm: ArmSide, it: Jaws) -> None:
        now = self.clock.now()
        self.sink.emit(JawsCommanded(now, arm, it.closed, it.stage))  # before: what the jaws held
        slot = self.slots[arm]
        slot.driver.set_grasp(it.closed)
        slot.jaws_open = not it.closed
        slot.started(now, None)
        closing = it.stage == "close" and not self.cfg.look_after_close
        slot.closed_on = self.looker.last if closing else None

    def _give_up(self, slot: ArmSlot, reason: str, t: float, back_off: bool = False) -> None:
        """The arm's move is given up (``back_off``: for its failed plans, see the task)."""
        slot.forget_plans()
        if slot.machine is not None:
            jaws = slot.machine.move_failed(reason, t, back_off=back_off)
            if jaws is not None:
                self._jaws(slot.name, jaws)

    def _failed(self, slot: ArmSlot, reason: str, t: float, count: bool = True) -> None:
        """A plan that will not run: one more failure (``count``), the move given up after too many."""
        slot.plan_failures += int(count)
        if (
            slot.plan_failures >= self.cfg.plan_failures_before_giving_up
            or slot.plan_timeouts >= self.cfg.plan_timeouts_before_giving_up
        ):
            self._give_up(slot, reason, t, back_off=True)

    def _rejected(self, slot: ArmSlot, decision: PlanDecision, t: float, stage: str) -> None:
        slot.kept.pop(stage, None)  # not offered again as it was
        if slot.machine is not None:
            why = f"plan rejected by {decision.by}" + (f": {decision.note}" if decision.note else "")
            jaws = slot.machine.move_failed(why, t, rejected=True)
            if jaws is not None:
                self._jaws(slot.name, jaws)

    # ---- planning and stepping -------------------------------------------------------------
    def _plan_and_step(self, moves: dict[ArmSide, Move], look: Look, ready: set[ArmSide]) -> dict[ArmSide, float]:
        """Plan the arms that ask together (one at a time if that fails; an arm still moving is
        an obstacle where it stands now), or run what they kept; step; return their travel [m]."""
        slots, req = self.slots, self.requests
        for slot in slots.values():
            slot.refresh_trips()
        q_enc = {arm: s.driver.joints() for arm, s in slots.items()}
        q_true = {arm: slots[arm].est.joint_estimate(q) for arm, q in q_enc.items()}
        obstacles = req.obstacles(look.surface, moves)
        reused = runnable(req, moves, q_true, q_enc, look, obstacles, self.schedule.keeps_paths)
        fixed = {arm: k.path for arm, k in reused.items()}
        to_plan = {arm: mv for arm, mv in moves.items() if arm not in reused}
        planned, coplanned, failure = req.plan_moves(to_plan, look, obstacles, q_true, q_enc, fixed)
        joint = {k.plan for k in reused.values()}
        coplanned = coplanned or (len(reused) > 1 and not to_plan and len(joint) == 1 and 0 not in joint)
        partners = planned_with(planned, reused, coplanned)
        for arm in to_plan:
            if arm not in planned:
                self._failed(slots[arm], failure, look.t, count=False)
        for arm in [a for a in planned if wanders(req, slots[a], moves[a].stage, planned[a])]:
            del planned[arm]
            self._failed(slots[arm], f"the {moves[arm].stage} plan wanders by the surface", look.t)
        fresh = set(planned)
        for arm in fresh:
            slots[arm].kept.clear()  # a new plan replaces whatever was left of the last one
        planned.update(fixed)
        edge = (self.receptacle, self.cfg.hold_back_m)
        wait_at_edge(slots, planned, moves, reused, fresh, *edge)
        lone = [a for a in planned if partners[a] - set(planned)]
        for arm in lone:  # half of a plan for both arms whose other half does not run: again, alone
            slots[arm].kept.clear()
            reused.pop(arm, None)
            fresh.add(arm)
            path = replan_alone(req, slots[arm], moves[arm], look, obstacles, q_true, q_enc)
            if path is None:
                del planned[arm]
                self._failed(slots[arm], f"the {moves[arm].stage} plan alone failed", look.t)
            else:
                planned[arm] = path
        wait_at_edge(slots, planned, moves, reused, fresh, *edge, among=set(lone))
        busy = [arm for arm in slots if arm not in ready]
        travel = self._step(planned, moves, q_enc, busy, reused, coplanned) if planned else {}
        for arm in [a for a in planned if a in fresh and a in travel]:  # in a fixed order: events replay
            then = moves[arm].then
            if then is not None and self.schedule.keeps_paths:
                plan_ahead(req, slots[arm], then, planned[arm][-1], look, obstacles, q_true, q_enc)
        return travel

    def _reviewed_commands(
        self, planned: dict[ArmSide, Array], moves: dict[ArmSide, Move], q_enc: Joints, reused: dict[ArmSide, KeptPath]
    ) -> dict[ArmSide, Array] | None:
        """Each plan reviewed (a kept path again, unless a person approved it already) and
        turned into encoder commands; None when any arm may not move (rejected, waiting for its
        answer, or its commands leave the joint limits): a plan for two is safe only as a whole."""
        now = self.clock.now()
        commands: dict[ArmSide, Array] = {}
        ok = True
        self._plans += 1
        plan_id = self._plans if len(planned) > 1 and not reused else 0  # one plan for both arms
        for arm, path in planned.items():
            slot, stage = self.slots[arm], moves[arm].stage
            if slot.extra_margin is not None and slot.extra_margin[0] != stage:
                slot.extra_margin = None  # a new move starts from the usual margin
            if arm not in reused:
                slot.count_plan()
            if arm in reused and reused[arm].approved:
                decision: PlanDecision | None = PlanDecision("approve", "kept")
            else:
                decision = self.review.plan(slot, path, moves[arm], slot.est.estimate(q_enc[arm]), now, plan_id)
            if decision is None or decision.action != "approve":
                ok = False
                if decision is not None:
                    self._rejected(slot, decision, now, stage)
                continue
            cmds = self.requests.commands(slot, path, stage, q_enc[arm])
            if cmds is None:
                ok = False
                if slot.plan_failures >= self.cfg.plan_failures_before_giving_up:
                    self._give_up(slot, "the plan's commands leave the joint limits", now, back_off=True)
                continue
            commands[arm] = cmds
        return commands if ok else None

    def _step(
        self,
        planned: dict[ArmSide, Array],
        moves: dict[ArmSide, Move],
        q_enc: Joints,
        busy: list[ArmSide],
        reused: dict[ArmSide, KeptPath],
        coplanned: bool,
    ) -> dict[ArmSide, float]:
        """Review the plans, cut them to one step and run what the schedule admits. Returns
        each arm's planned tip travel [m]. A kept path, planned before the other arm last moved,
        is checked against that arm standing where it is."""
        commands = self._reviewed_commands(planned, moves, q_enc, reused)
        if commands is None:
            return {}
        now, slots, cfg = self.clock.now(), self.slots, self.cfg
        ests = {arm: slots[arm].est for arm in planned}
        cuts = step_cuts(planned, ests, commands, moves, cfg, now, self.receptacle)
        for arm in [a for a in cuts if slots[a].probation > 0]:  # a fault may still be there: a short step, then look
            cuts[arm] = min(cuts[arm], index_at_travel(planned[arm], arm, ests[arm].T_world_rcm, cfg.min_step_m))
        settings = self.requests.settings(q_enc)
        margin = settings.arm_margin_m if settings.avoid_arms else -np.inf

        stands = {arm: slots[arm].est.joint_estimate(q_enc[arm]) for arm in slots}
        near, drop, together = self.schedule.admit(
            planned, cuts, slots, stands.__getitem__, busy, set(reused), coplanned, margin
        )
        if (
            self.schedule.keeps_paths
            and len(near) == len(planned) == 1
            and not drop
            and self._left_s(busy, now) > SPLIT_COST_S
        ):
            # Held back only by the other arm's step under way, for longer than a split costs: a
            # shorter step that keeps clear of it whatever the timing runs now (the rest kept).
            (arm,) = near
            floor = index_at_travel(planned[arm], arm, ests[arm].T_world_rcm, cfg.min_step_m)
            shorter = self.schedule.shorten(arm, planned[arm], cuts[arm], floor, slots, busy, margin)
            if shorter is not None:
                cuts[arm], near = shorter, set()
        for arm in drop:
            slots[arm].kept.pop(moves[arm].stage, None)
        for arm in near | drop:
            slots[arm].blocked = True
        if near:
            return {}
        for arm in drop:
            planned.pop(arm, None), commands.pop(arm, None), cuts.pop(arm, None)
        if not planned:
            return {}
        if together:  # one cut for all: the shortest step any arm may take, as a fraction along the plan
            s = min(cuts.values())
            cuts = {arm: s for arm in planned}
        if min(cuts.values()) <= 0.0:
            return {}
        steps = {arm: cut_at(path, cuts[arm]) for arm, path in planned.items()}
        keep_rest(slots, planned, steps, cuts, moves, reused, self.schedule.keeps_paths)
        cmds = {
            arm: step_commands(planned[arm], steps[arm], commands[arm], slots[arm].est, q_enc[arm]) for arm in planned
        }
        if not self._drive(cmds, moves, together, now):
            return {}
        travel: dict[ArmSide, float] = {}
        for arm, step in steps.items():
            slot = slots[arm]
            slot.running_plan = planned[arm]
            slot.started(now, step)
        for arm, step in steps.items():
            slot = slots[arm]
            slot.plan_failures = slot.plan_timeouts = 0
            slot.stepped = True
            if slot.machine is not None:
                slot.machine.moved()
            travel[arm] = float(tip_travel(step, arm, slot.est.T_world_rcm)[-1])
        return travel

    def _left_s(self, busy: list[ArmSide], now: float) -> float:
        """How long the soonest of the busy arms' steps under way has left [s] (0 when none is)."""
        ends = [self.slots[o].busy_until for o in busy]
        return min((now if e is None else e) - now for e in ends) if ends else 0.0

    def _drive(self, cmds: dict[ArmSide, Array], moves: dict[ArmSide, Move], together: bool, now: float) -> bool:
        """Send the steps' encoder commands to the arms (in step when ``together``, so the slowest
        speed cap holds for both); an arm that refuses them gives its move up."""
        caps = {arm: moves[arm].speed_mps for arm in cmds}
        try:
            if together:
                self.group.follow_together(cmds, min((c for c in caps.values() if c is not None), default=None))
            else:
                for arm, cmd in cmds.items():
                    self.slots[arm].driver.follow(cmd, caps[arm])
        except ValueError as e:  # the driver refuses commands outside the joint limits
            for arm in cmds:
                self._give_up(self.slots[arm], f"the arm refused the step: {e}", now)
            return False
        return True
