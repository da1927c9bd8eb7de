"""When the arms move and look again: two strategies, chosen once per trial.

``Lockstep`` (the paper): every cycle waits until both arms are still; an arm whose step ended
first waits at the planner barrier, and that wait is recorded; steps planned together run in
step (one cut for both) unless their swept volumes keep the margin whatever the timing, when
each arm runs its own step at its own pace, as the paper's arms did. ``Overlap`` (ours): a cycle ends as soon as one arm is still, which looks, plans and
steps while the other moves on, provided the swept volumes of its step and of the other arm's
keep the arms' margin whatever their timing (``autonomy.planning.separation``); otherwise it
waits. Only ``Overlap`` keeps the rest of a cut plan and plans the next moves ahead.
"""

from __future__ import annotations

from collections.abc import Callable, Collection

from autonomy.config import ExecutionConfig
from autonomy.execution.accounting import PlannerBarrier
from autonomy.execution.slots import ArmSlot
from autonomy.execution.steps import cut_at
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide
from autonomy.planning.separation import swept_clearance
from autonomy.ports import Clock

SHORTER_SHARES = (0.5, 0.25)  # of a held-back step's cut, tried in turn


class Schedule:
    """What the two strategies share: letting time pass until arms are still, and the test a
    step must pass to run beside another arm."""

    keeps_paths = False  # keeps the rest of a cut plan, and plans the next moves ahead
    first_still = False  # a cycle ends when the first moving arm is still (else: when all are)

    def wait(
        self,
        slots: dict[ArmSide, ArmSlot],
        clock: Clock,
        cfg: ExecutionConfig,
        watch: Callable[[], None] | None = None,
        came_still: Collection[ArmSide] = (),
    ) -> None:
        """Let time pass until every arm is still (or the first, with ``first_still``). Each
        action's timing says when; the drivers confirm it. ``watch``: called meanwhile after
        each ``cfg.watch_period_s`` (a frame that checks the moving arms, which takes its own
        time too), while its frame can be in before the wait would end. ``came_still``: arms
        that were moving when the cycle began; with ``first_still``, one of them still by now
        ends the wait at once (it has had no look this cycle, and would otherwise stand idle
        through the other arm's whole step)."""
        t_start = clock.now()
        if self.first_still and any(a in slots and not slots[a].driver.is_moving() for a in came_still):
            return
        moving = [slot for slot in slots.values() if slot.driver.is_moving()]
        if not moving:
            return
        ends = [s.busy_until if s.busy_until is not None else t_start for s in moving]
        target = min(ends) if self.first_still else max(ends)
        period = cfg.watch_period_s if watch is not None else 0.0
        # A watch's frame must be in (the next exposure, its latency, its compute) before the
        # wait would end, or it would hold the next cycle back.
        while (
            period > 0
            and clock.now() + period + cfg.watch_frame_s < target
            and any(s.driver.is_moving() for s in moving)
        ):
            clock.sleep(period)
            watch()  # type: ignore[misc]
        if target > clock.now():
            clock.sleep(target - clock.now())
        done = any if self.first_still else all
        while not done([not s.driver.is_moving() for s in moving]):
            clock.sleep(cfg.still_poll_s)
            now = clock.now()
            for s in moving:  # ran longer than its timing said: it ends no earlier than now
                if s.driver.is_moving():
                    end = now + s.driver.remaining_s()
                    s.busy_until = end if s.busy_until is None else max(s.busy_until, end)
            if now - t_start > cfg.stuck_after_s:
                raise RuntimeError(f"an arm kept moving for {cfg.stuck_after_s:.0f} s: the servo is stuck")

    def settle(self, slots: dict[ArmSide, ArmSlot], acted: set[ArmSide], t_planned: float, t_end: float) -> None:
        """After the wait: record what the arms that acted waited for (nothing to do here)."""

    def admit(
        self,
        planned: dict[ArmSide, Array],
        cuts: dict[ArmSide, float],
        slots: dict[ArmSide, ArmSlot],
        standing: Callable[[ArmSide], Array],
        busy: list[ArmSide],
        stale: set[ArmSide],
        coplanned: bool,
        margin: float,
    ) -> tuple[set[ArmSide], set[ArmSide], bool]:
        """Which planned steps may run now, and whether in step.

        A step comes ``near`` another arm when their swept volumes may come within ``margin``:
        the other arm's step under way (``busy``), or, for a ``stale`` path (planned with the
        other arm moving, which it will not do now: a kept path, or half of a plan whose other
        half does not run), the other arm where it stands. Returns (arms held back, arms whose
        path must be planned again, together)."""
        own = {arm: cut_at(path, cuts[arm]) for arm, path in planned.items()}
        near: set[ArmSide] = set()
        drop: set[ArmSide] = set()
        for arm in planned:
            for other, slot in slots.items():
                if other == arm:
                    continue
                if other in busy and slot.sweeping is not None:
                    swept = slot.sweeping
                elif arm in stale and other not in planned:
                    swept = standing(other)[None]
                else:
                    continue
                if swept_clearance(slots[arm].geometry(), own[arm], slot.geometry(), swept) < margin:
                    near.add(arm)
                    if other not in busy:  # it stands in the way: plan around it at the next look
                        drop.add(arm)
        if near:
            return near, drop, False
        together = len(planned) > 1
        if together:
            together = self._in_step(own, slots, margin)
            if together and stale and not coplanned:
                # Paths not planned together cannot run in step: the kept one waits, and both
                # arms are planned together at the next look.
                return set(), set(stale), False
        return set(), set(), together

    def shorten(
        self,
        arm: ArmSide,
        path: Array,
        cut: float,
        floor: float,
        slots: dict[ArmSide, ArmSlot],
        busy: list[ArmSide],
        margin: float,
    ) -> float | None:
        """A shorter step for an arm held back only by the steps under way of the others: the
        longest of half and a quarter of its cut (no shorter than ``floor``, a fractional index)
        whose swept volume keeps ``margin`` from theirs whatever the timing; None when neither does."""
        mine = slots[arm].geometry()
        sweeps = [(slots[o].geometry(), slots[o].sweeping) for o in busy if o != arm]
        for share in SHORTER_SHARES:
            s = cut * share
            if s < floor:
                return None
            own = cut_at(path, s)
            if all(swept_clearance(mine, own, geo, swept) >= margin for geo, swept in sweeps if swept is not None):
                return s
        return None

    def _in_step(self, own: dict[ArmSide, Array], slots: dict[ArmSide, ArmSlot], margin: float) -> bool:
        """Whether two arms' steps must run in step, one cut for both: unless their swept volumes
        keep the margin whatever the timing, when each runs its own step at its own pace (the
        paper: each arm moves up to its own 2.5 cm, then waits for the other at the planner),
        and always in step while the safety monitor's halt of them near each other holds."""
        (a, pa), (b, pb) = own.items()
        if slots[a].trip_margin("arm") > 0 or slots[b].trip_margin("arm") > 0:
            return True  # the safety monitor halted them near each other: only as planned, in step
        return bool(swept_clearance(slots[a].geometry(), pa, slots[b].geometry(), pb) < margin)


class Lockstep(Schedule):
    """The paper's schedule: both arms still at every look; early arms wait at the barrier.
    Steps run apart only when their swept volumes keep ``apart_extra_m`` more than the margin
    (its estimator, millimetres off after a step, is not grown for its error in the margin)."""

    def __init__(self, barrier: PlannerBarrier, apart_extra_m: float = 0.0) -> None:
        self.barrier = barrier
        self.apart_extra_m = apart_extra_m

    def _in_step(self, own: dict[ArmSide, Array], slots: dict[ArmSide, ArmSlot], margin: float) -> bool:
        return super()._in_step(own, slots, margin + self.apart_extra_m)

    def settle(self, slots: dict[ArmSide, ArmSlot], acted: set[ArmSide], t_planned: float, t_end: float) -> None:
        """Each arm that acted arrived at the barrier when its action ended; all go on now."""
        for arm in [a for a in slots if a in acted]:
            end = slots[arm].busy_until
            self.barrier.arrive(arm, min(end if end is not None else t_planned, t_end))
        if acted:
            self.barrier.release(t_end)


class Overlap(Schedule):
    """Ours: an arm looks, plans and steps again as soon as it is still, when that is safe."""

    keeps_paths = True
    first_still = True


def schedule_for(cfg: ExecutionConfig, barrier: PlannerBarrier) -> Schedule:
    """The configured schedule: ``Overlap`` with ``execution.overlap``, else ``Lockstep``."""
    return Overlap() if cfg.overlap else Lockstep(barrier, cfg.max_margin_growth_m)
