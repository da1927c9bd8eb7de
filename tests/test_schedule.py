"""Lockstep and Overlap: how long a cycle waits, the barrier, and which steps may run at once."""

from types import SimpleNamespace

import numpy as np
import pytest
from fakes import FakeArm, FakeClock, FakeEstimator

from autonomy.config import ExecutionConfig, SimConfig
from autonomy.events import ArmWaited, ListSink
from autonomy.execution.accounting import PlannerBarrier
from autonomy.execution.schedule import Lockstep, Overlap
from autonomy.execution.slots import ArmSlot
from autonomy.kinematics import reach_grasp
from autonomy.scene import nominal_mount


def q_at(arm, x, y=0.03, z=0.03):
    return reach_grasp(arm, nominal_mount(SimConfig().rig, arm), x, y, np.pi / 2, z)[1]


def two_slots(clock):
    out = {}
    for arm, x in (("left", -0.04), ("right", 0.04)):
        T = nominal_mount(SimConfig().rig, arm)
        out[arm] = ArmSlot(arm, FakeArm(arm, T, q_at(arm, x), clock), FakeEstimator(arm, T), None, True)
    return out


def start(slot, clock, waypoints):
    path = np.repeat(slot.driver.joints()[None], waypoints, 0)
    slot.driver.follow(path)
    slot.started(clock.now(), path)


@pytest.mark.parametrize(("schedule", "ends_at"), [(Lockstep(PlannerBarrier()), 2.0), (Overlap(), 1.0)])
def test_lockstep_waits_for_both_arms_and_overlap_for_the_first(schedule, ends_at):
    clock = FakeClock()
    slots = two_slots(clock)
    start(slots["left"], clock, 2)  # 1.0 s
    start(slots["right"], clock, 4)  # 2.0 s
    schedule.wait(slots, clock, ExecutionConfig())
    assert clock.now() == pytest.approx(ends_at)


@pytest.mark.parametrize(("schedule", "ends_at"), [(Lockstep(PlannerBarrier()), 2.0), (Overlap(), 0.0)])
def test_an_arm_still_since_the_cycle_began_ends_an_overlap_wait_at_once(schedule, ends_at):
    """The left arm was moving as the cycle began (so it had no look) and is still by the wait:
    Overlap ends the cycle at once so that it looks and plans, rather than standing idle
    through the right arm's 2 s step; lockstep waits for both, as the paper's arms did."""
    clock = FakeClock()
    slots = two_slots(clock)
    start(slots["right"], clock, 4)  # 2.0 s; the left arm is already still
    schedule.wait(slots, clock, ExecutionConfig(), came_still={"left"})
    assert clock.now() == pytest.approx(ends_at)
    if isinstance(schedule, Overlap):  # an arm still since before the cycle (it had its look) does not
        schedule.wait(slots, clock, ExecutionConfig(), came_still=set())
        assert clock.now() == pytest.approx(2.0)


def test_an_arm_that_runs_past_its_timing_is_waited_for_and_its_end_moved():
    clock = FakeClock()
    slots = two_slots(clock)
    start(slots["left"], clock, 2)
    slots["left"].busy_until = 0.5  # its timing said 0.5 s; the driver says 1.0 s
    Lockstep(PlannerBarrier()).wait(slots, clock, ExecutionConfig(still_poll_s=0.01))
    assert 1.0 <= clock.now() < 1.0 + 0.011 and slots["left"].busy_until == pytest.approx(1.0, abs=0.011)


def test_the_lockstep_barrier_charges_the_arm_that_finished_first():
    clock, sink = FakeClock(), ListSink()
    slots = two_slots(clock)
    schedule = Lockstep(PlannerBarrier(sink))
    start(slots["left"], clock, 2)
    start(slots["right"], clock, 4)
    schedule.wait(slots, clock, ExecutionConfig())
    schedule.settle(slots, {"left", "right"}, 0.0, clock.now())
    assert [(e.arm, e.seconds, e.reason) for e in sink.of(ArmWaited)] == [
        ("left", pytest.approx(1.0), "planner barrier")
    ]


def test_overlap_runs_steps_apart_when_their_swept_volumes_keep_the_margin():
    clock = FakeClock()
    slots = two_slots(clock)
    far = {"left": np.linspace(q_at("left", -0.04), q_at("left", -0.03), 4)}
    start(slots["right"], clock, 4)  # the right arm is moving, on its own side
    ok = Overlap().admit(far, {"left": 3.0}, slots, lambda a: slots[a].driver.joints(), ["right"], set(), False, 0.002)
    assert ok == (set(), set(), False)
    # A step that reaches over to where the right arm sweeps is held back.
    over = {"left": np.linspace(q_at("left", -0.04), q_at("left", 0.04, z=0.03), 4)}
    near, drop, _ = Overlap().admit(
        over, {"left": 3.0}, slots, lambda a: slots[a].driver.joints(), ["right"], set(), False, 0.002
    )
    assert near == {"left"} and drop == set()  # the other arm moves: the path may run once it has passed


def test_lockstep_runs_two_fresh_plans_in_step_when_they_come_near_and_a_kept_one_only_with_a_plan_made_around_it():
    """Two arms' steps planned together run in step (one cut for both) when their swept volumes
    come within the margin; apart (each its own cut and pace, as the paper's arms) when not."""
    clock = FakeClock()
    slots = two_slots(clock)
    stand = lambda a: slots[a].driver.joints()  # noqa: E731
    apart = {  # each on its own side
        "left": np.linspace(q_at("left", -0.04), q_at("left", -0.03), 4),
        "right": np.linspace(q_at("right", 0.04), q_at("right", 0.03), 4),
    }
    meet = {  # both towards the middle, 4 mm apart at the end
        "left": np.linspace(q_at("left", -0.04), q_at("left", -0.002), 4),
        "right": np.linspace(q_at("right", 0.04), q_at("right", 0.002), 4),
    }
    cuts = {a: 3.0 for a in slots}
    lockstep = Lockstep(PlannerBarrier())
    assert lockstep.admit(dict(apart), cuts, slots, stand, [], set(), False, 0.002) == (set(), set(), False)
    assert lockstep.admit(dict(meet), cuts, slots, stand, [], set(), False, 0.002) == (set(), set(), True)
    near, drop, together = lockstep.admit(dict(meet), cuts, slots, stand, [], {"left"}, False, 0.002)
    assert (near, drop, together) == (set(), {"left"}, False)
    assert lockstep.admit(dict(meet), cuts, slots, stand, [], {"left"}, True, 0.002)[2] is True
    # Apart by 4 cm: in step all the same with a wider margin for running apart, or after the
    # safety monitor halted them near each other in this stage.
    assert Lockstep(PlannerBarrier(), apart_extra_m=0.1).admit(
        dict(apart), cuts, slots, stand, [], set(), False, 0.002
    )[2]
    slots["right"].machine = SimpleNamespace(stage="carry")  # type: ignore[assignment]
    slots["right"].note_trip("arm", 0.0036, most=2)
    assert lockstep.admit(dict(apart), cuts, slots, stand, [], set(), False, 0.002) == (set(), set(), True)


def test_a_stale_path_is_checked_against_the_other_arm_standing_where_it_is():
    """A path planned with the other arm moving, which it will not do now (a kept path; for
    issue 24, half of a two-arm plan whose other half does not run), may pass where the other
    arm still stands: ``admit`` holds it back unless it keeps clear of that arm as it stands."""
    clock = FakeClock()
    slots = two_slots(clock)
    left_at = slots["left"].driver.joints()
    # The right arm's half crosses over to where the left arm stands (its own half, not run,
    # would have taken it out of the way).
    over = {"right": np.linspace(q_at("right", 0.04), q_at("right", -0.04, z=0.03), 6)}
    stand = lambda a: left_at if a == "left" else slots[a].driver.joints()  # noqa: E731
    run = Overlap().admit(over, {"right": 5.0}, slots, stand, [], set(), False, 0.002)
    assert run == (set(), set(), False)  # unchecked: it would run
    near, drop, _ = Overlap().admit(over, {"right": 5.0}, slots, stand, [], {"right"}, False, 0.002)
    assert near == {"right"} and drop == {"right"}  # checked: held back, planned again next look
    # A half that keeps clear of the standing arm still runs.
    own = {"right": np.linspace(q_at("right", 0.04), q_at("right", 0.03), 4)}
    assert Lockstep(PlannerBarrier()).admit(own, {"right": 3.0}, slots, stand, [], {"right"}, False, 0.002)[0] == set()


def test_an_arm_held_back_by_the_other_arms_step_takes_the_longest_shorter_step_that_keeps_clear():
    """``Overlap.shorten``: a step reaching over to where the moving right arm is gets cut to half
    or a quarter of its length, the longer that keeps the margin whatever the timing, checked
    here by python-fcl along the shortened step; none when both would be shorter than the floor."""
    import fcl

    from autonomy.kinematics import Capsule, capsules
    from autonomy.sim.contact import _fcl_capsule

    clock = FakeClock()
    slots = two_slots(clock)
    start(slots["right"], clock, 4)  # the right arm's step under way (where it stands)
    path = np.linspace(q_at("left", -0.04), q_at("left", 0.04, z=0.03), 7)
    stand = lambda a: slots[a].driver.joints()  # noqa: E731
    margin = 0.002
    near, _, _ = Overlap().admit({"left": path}, {"left": 6.0}, slots, stand, ["right"], set(), False, margin)
    assert near == {"left"}  # the whole step is held back
    cut = Overlap().shorten("left", path, 6.0, 0.5, slots, ["right"], margin)
    assert cut in (3.0, 1.5)

    def fcl_clearance(s: float) -> float:
        geo = {a: (slots[a].driver.T_world_rcm, slots[a].geometry().grasp) for a in slots}
        right = [_fcl_capsule(c) for c in capsules(geo["right"][0], stand("right"), "right", geo["right"][1])]
        best = np.inf
        for f in np.linspace(0.0, s, 121):
            k = min(int(f), len(path) - 2)
            q = path[k] + (f - k) * (path[k + 1] - path[k])
            for c in capsules(geo["left"][0], q, "left", geo["left"][1]):
                left = _fcl_capsule(Capsule(c.name, c.a, c.b, c.radius))
                for r in right:
                    best = min(best, fcl.distance(left, r, fcl.DistanceRequest(), fcl.DistanceResult()))
        return best

    assert fcl_clearance(cut) >= margin
    if cut == 1.5:  # the quarter only when half comes too near
        assert fcl_clearance(3.0) < margin + 0.01
    assert Overlap().shorten("left", path, 6.0, 3.5, slots, ["right"], margin) is None  # below the floor
