import fcl
import numpy as np

from autonomy.kinematics import Capsule
from autonomy.sim.contact import ContactChecker, _fcl_capsule, segment_distance


def test_segment_distance_matches_fcl_capsules():
    rng = np.random.default_rng(0)
    for _ in range(300):
        a0, a1, b0, b1 = (rng.normal(0, 0.02, 3) for _ in range(4))
        ca, cb = Capsule("a", a0, a1, 0.001), Capsule("b", b0, b1, 0.001)
        ours = segment_distance(a0, a1, b0, b1) - 0.002
        if ours <= 1e-4:
            continue  # fcl's distance is 0 (or unsigned) in contact
        ref = fcl.distance(_fcl_capsule(ca), _fcl_capsule(cb), fcl.DistanceRequest(), fcl.DistanceResult())
        assert abs(ours - ref) < 2e-6


def test_parallel_and_degenerate_segments():
    a0, a1 = np.zeros(3), np.array([1.0, 0, 0])
    assert segment_distance(a0, a1, a0 + [0, 1, 0], a1 + [0, 1, 0]) == 1.0
    assert segment_distance(a0, a0, np.array([0, 0, 2.0]), np.array([0, 0, 2.0])) == 2.0
    assert segment_distance(a0, a1, np.array([2.0, 0, 0]), np.array([3.0, 0, 0])) == 1.0


def test_capsule_against_a_wall_box():
    wall = (np.array([0.0, 0.0, 0.005]), np.array([0.1, 0.003, 0.01]))
    checker = ContactChecker([wall])
    above = Capsule("x.shaft", np.array([0, 0, 0.018]), np.array([0, 0, 0.05]), 0.004)
    (p,) = [p for p in checker.proximities({"x": [above]}) if p.kind == "receptacle"]
    assert abs(p.distance - (0.018 - 0.004 - 0.01)) < 5e-6  # fcl GJK tolerance
    far = Capsule("x.shaft", np.array([0, 0, 0.04]), np.array([0, 0, 0.05]), 0.004)
    assert not [p for p in checker.proximities({"x": [far]}) if p.kind == "receptacle"]  # beyond 1 cm: skipped
    into = Capsule("x.shaft", np.array([0, 0, 0.008]), np.array([0, 0, 0.05]), 0.004)
    (p,) = [p for p in checker.proximities({"x": [into]}) if p.kind == "receptacle"]
    assert p.distance < 0
