"""Halves of a plan for both arms: which arms a path was planned beside, an arm that waits at
the receptacle's edge, and a lone half planned again around the other arm standing."""

import numpy as np
from fakes import FakeArm, FakeClock, FakeEstimator

from autonomy.config import ExecutionConfig, PlanningConfig, SimConfig
from autonomy.events import ListSink
from autonomy.execution.arm_task import Move
from autonomy.execution.halves import at_edge, planned_with, replan_alone
from autonomy.execution.look import Look
from autonomy.execution.requests import PlanRequests
from autonomy.execution.slots import ArmSlot, KeptPath
from autonomy.kinematics import fk, reach_grasp
from autonomy.perception.pipeline import Detections
from autonomy.planning.collision import receptacle_walls
from autonomy.planning.separation import swept_clearance
from autonomy.ports import StereoFrame
from autonomy.scene import nominal_mount, nominal_receptacle

CFG = ExecutionConfig()
P = np.zeros((3, 6))


def q_at(arm, x, y=0.03, z=0.03):
    return reach_grasp(arm, nominal_mount(SimConfig().rig, arm), x, y, np.pi / 2, z)[1]


def test_a_path_was_planned_beside_the_arms_planned_with_it_and_the_kept_halves_of_its_plan():
    assert planned_with({"left": P, "right": P}, {}, False) == {"left": {"right"}, "right": {"left"}}
    assert planned_with({"left": P}, {}, False) == {"left": set()}  # alone: the other arm stood
    kept = {"right": KeptPath(np.eye(4), P)}
    assert planned_with({"left": P}, kept, True) == {"left": {"right"}, "right": set()}  # around the kept path
    assert planned_with({"left": P}, kept, False) == {"left": set(), "right": set()}  # it stood
    halves = {arm: KeptPath(np.eye(4), P, plan=7) for arm in ("left", "right")}
    assert planned_with({}, halves, True) == {"left": {"right"}, "right": {"left"}}
    halves["right"] = KeptPath(np.eye(4), P, plan=8)
    assert planned_with({}, halves, False) == {"left": set(), "right": set()}


def test_an_arm_at_the_receptacle_edge_waits_there_only_when_it_must_stop_short():
    scene = SimConfig().scene
    receptacle = nominal_receptacle(scene)
    T = nominal_mount(SimConfig().rig, "left")
    slot = ArmSlot("left", FakeArm("left", T, q_at("left", -0.04), FakeClock()), FakeEstimator("left", T), None, True)
    cx, cy = receptacle.centre
    # From beside the receptacle's outline (within the hold-back) into it: no step at all.
    edge = cx - receptacle.size[0] / 2 - receptacle.wall_thickness - 0.5 * CFG.hold_back_m
    path = np.array([q_at("left", edge, cy, 0.05), q_at("left", cx, cy, 0.05)])
    carry = Move("carry", T @ fk(path[-1], "left"), 0.005, 0.2, None, short_of_receptacle=True)
    assert at_edge(slot, carry, path, receptacle, CFG.hold_back_m)
    assert not at_edge(slot, Move("carry", carry.target, 0.005, 0.2, None), path, receptacle, CFG.hold_back_m)
    far = np.linspace(q_at("left", -0.04), q_at("left", cx, cy, 0.05), 12)  # from far away: on to the edge
    assert not at_edge(slot, carry, far, receptacle, CFG.hold_back_m)


def test_a_lone_half_planned_again_keeps_clear_of_the_other_arm_standing():
    """The right arm's move past the left arm, planned alone, goes around it."""
    clock = FakeClock()
    slots = {}
    for arm, x in (("left", -0.02), ("right", 0.04)):
        T = nominal_mount(SimConfig().rig, arm)
        slots[arm] = ArmSlot(arm, FakeArm(arm, T, q_at(arm, x), clock), FakeEstimator(arm, T), None, True)
    walls = receptacle_walls(nominal_receptacle(SimConfig().scene))
    req = PlanRequests(slots, walls, CFG, PlanningConfig(), clock, ListSink(), np.array([0.0, 0.0, 0.3]))
    blank = np.zeros((4, 4, 3), np.uint8)
    look = Look(StereoFrame(blank, blank, 0.0), Detections(0.0, (), {}), 0.0, (), {}, CFG.under_jaws_m)
    q = {arm: s.driver.joints() for arm, s in slots.items()}
    T_right = nominal_mount(SimConfig().rig, "right")
    q_goal = q_at("right", -0.035, 0.02, 0.04)  # beyond the left arm: straight there would hit it
    goal = T_right @ fk(q_goal, "right")
    straight = np.linspace(q["right"], q_goal, 10)  # the way a plan that thought the left arm gone would go
    margin = PlanningConfig().arm_margin_m
    assert swept_clearance(slots["right"].geometry(), straight, slots["left"].geometry(), q["left"][None]) < margin
    path = replan_alone(req, slots["right"], Move("approach", goal, 0.002, 0.05, None), look, [], q, q)
    assert path is not None and np.allclose(path[0], q["right"])
    clearance = swept_clearance(slots["right"].geometry(), path, slots["left"].geometry(), q["left"][None])
    assert clearance >= margin - 1e-4
