"""Timing-free clearance between two arms' paths, against fcl's capsule distances."""

import fcl
import numpy as np

from autonomy.config import SimConfig
from autonomy.kinematics import GRASP_OPEN, capsules, reach_grasp
from autonomy.planning.arm_model import ArmGeometry
from autonomy.planning.separation import swept_clearance
from autonomy.scene import nominal_mount
from autonomy.sim.contact import _fcl_capsule

CFG = SimConfig()
GEOM = {arm: ArmGeometry(arm, nominal_mount(CFG.rig, arm), GRASP_OPEN) for arm in ("left", "right")}


def joints(arm, x, y, z, jaw=np.pi / 2):
    found = reach_grasp(arm, GEOM[arm].T_world_rcm, x, y, jaw, z)
    assert found is not None
    return found[1]


def fcl_clearance(q_left, q_right):
    """The smallest distance between the two arms' capsules at one configuration each, by fcl."""
    objs = {
        arm: [_fcl_capsule(c) for c in capsules(GEOM[arm].T_world_rcm, q, arm, GRASP_OPEN)]
        for arm, q in (("left", q_left), ("right", q_right))
    }
    return min(
        fcl.distance(a, b, fcl.DistanceRequest(), fcl.DistanceResult()) for a in objs["left"] for b in objs["right"]
    )


def test_for_two_standing_arms_it_is_the_capsule_distance():
    for x in (0.004, 0.01, 0.03):  # jaws from touching to far apart
        ql, qr = joints("left", -x, 0.03, 0.02), joints("right", x, 0.03, 0.02)
        got = swept_clearance(GEOM["left"], ql[None], GEOM["right"], qr[None])
        assert abs(got - fcl_clearance(ql, qr)) < 1e-6


def test_along_paths_it_never_exceeds_the_closest_approach_and_is_not_much_below_it():
    ql0, ql1 = joints("left", -0.05, 0.03, 0.03), joints("left", -0.004, 0.04, 0.02)
    qr0, qr1 = joints("right", 0.05, 0.05, 0.03), joints("right", 0.006, 0.03, 0.025)
    left = np.linspace(ql0, ql1, 4)
    right = np.linspace(qr0, qr1, 3)
    got = swept_clearance(GEOM["left"], left, GEOM["right"], right)
    # The closest any configuration of one path comes to any of the other, finely sampled by fcl.
    truth = min(fcl_clearance(a, b) for a in np.linspace(ql0, ql1, 40) for b in np.linspace(qr0, qr1, 40))
    assert truth < 0.01  # the paths do come near each other
    assert got <= truth + 1e-6
    assert got >= truth - 0.0012  # the pad for sampling: about a millimetre
