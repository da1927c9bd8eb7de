"""A body cavity (``sim.scene.surface=cavity``): the true relief, its distances against fcl, the
relief the cameras measure against the truth, and trials that take their heights from it."""

from dataclasses import replace

import fcl
import numpy as np
import pytest

from autonomy.config import SceneConfig, SimConfig
from autonomy.kinematics import Capsule, capsules
from autonomy.perception.relief import RELIEF, survey
from autonomy.perception.stereo import DenseStereo
from autonomy.sim.contact import ContactChecker, _fcl_capsule
from autonomy.sim.scene_gen import generate_scene
from autonomy.sim.world import SimWorld
from autonomy.surface import HeightField

CAVITY = SceneConfig(surface="cavity")


def _plane(a: float, b: float, c: float) -> HeightField:
    xs, ys = np.arange(-0.05, 0.0501, 0.002), np.arange(-0.04, 0.0401, 0.002)
    X, Y = np.meshgrid(xs, ys)
    return HeightField(float(xs[0]), float(ys[0]), 0.002, a * X + b * Y + c)


def test_a_tilted_plane_is_answered_exactly():
    """On a plane z = a x + b y + c the field's height, normal and clearance are the closed forms."""
    a, b, c = 0.2, -0.1, 0.003
    f = _plane(a, b, c)
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.04, 0.04, 50), rng.uniform(-0.03, 0.03, 50), rng.uniform(0.0, 0.03, 50)])
    assert np.allclose(f.height(p), a * p[:, 0] + b * p[:, 1] + c, atol=1e-12)
    n = np.array([-a, -b, 1.0]) / np.linalg.norm([-a, -b, 1.0])
    d, normals = f.clearance(p)
    assert np.allclose(normals, n, atol=1e-12)
    assert np.allclose(d, (p[:, 2] - a * p[:, 0] - b * p[:, 1] - c) * n[2], atol=1e-12)


def test_the_cavity_is_seeded_leaves_the_flat_scene_as_it_was_and_its_fragments_lie_on_it():
    flat, cav = generate_scene(SceneConfig(), 4), generate_scene(CAVITY, 4)
    assert flat.surface is None and cav.surface is not None
    assert np.array_equal(cav.surface.z, generate_scene(CAVITY, 4).surface.z)
    assert not np.array_equal(cav.surface.z, generate_scene(CAVITY, 5).surface.z)
    for f, g in zip(flat.fragments, cav.fragments):
        assert (f.x, f.y, f.yaw, f.height, f.z) == (g.x, g.y, g.yaw, g.height, 0.0)
        assert g.z == pytest.approx(float(cav.surface.height(np.array([g.x, g.y]))))
    # It is a cavity: the floor under the fragments is tilted, walls rise beside it; the
    # receptacle's place stays flat.
    fx0, fx1, fy0, fy1 = CAVITY.fragment_area_m
    X, Y = np.meshgrid(np.linspace(fx0, fx1, 30), np.linspace(fy0, fy1, 20))
    floor = cav.surface.height(np.stack([X, Y], -1))
    assert floor.min() == pytest.approx(0.0, abs=1e-9) and floor.max() > 0.004
    assert float(cav.surface.height(np.array([0.095, 0.02]))) > 0.015
    rx, ry = cav.receptacle.centre
    assert float(np.abs(cav.surface.height(np.array([[rx, ry], [rx - 0.05, ry], [rx + 0.05, ry]]))).max()) == 0.0


def test_the_sims_distance_to_the_cavity_is_fcls_to_its_mesh():
    """Capsules near the relief: the contact checker's distance against python-fcl's between the
    capsule and the relief as a triangle mesh (within the field's 1 mm grid's curvature)."""
    surface = generate_scene(CAVITY, 2).surface
    verts, faces = surface.triangles()
    mesh = fcl.BVHModel()
    mesh.beginModel(len(verts), len(faces))
    mesh.addSubModel(verts, faces)
    mesh.endModel()
    ground = fcl.CollisionObject(mesh, fcl.Transform())
    checker = ContactChecker([], surface)
    rng = np.random.default_rng(3)
    compared = 0
    for _ in range(40):
        xy = rng.uniform([-0.09, -0.01], [0.09, 0.07])
        a = np.r_[xy, float(surface.height(xy)) + rng.uniform(0.002, 0.01)]
        b = a + rng.normal(0.0, 1.0, 3) * np.array([0.01, 0.01, 0.005]) + np.array([0, 0, 0.01])
        cap = Capsule("left.shaft", a, b, 0.002)
        ours = checker.proximities({"left": [cap]})[0].distance
        res = fcl.DistanceResult()
        theirs = fcl.distance(_fcl_capsule(cap), ground, fcl.DistanceRequest(), res)
        if theirs > 0:
            assert ours == pytest.approx(theirs, abs=2.5e-4), (a, b)
            compared += 1
    assert compared >= 30


def _measured(seed: int, calibration, cfg: SceneConfig = CAVITY):
    sim = replace(SimConfig(), scene=cfg)
    w = SimWorld(sim, seed)
    left, right = w.render()
    caps = [
        (c.a, c.b, c.radius)
        for arm in ("left", "right")
        for c in capsules(w.mounts[arm], w.true_joints(arm), arm, w._arms[arm].grasp)
    ]
    return w, survey(
        DenseStereo(calibration, scale=RELIEF.scale), left, right, caps, RELIEF.area_m, RELIEF, w.scene.receptacle
    )


@pytest.fixture(scope="module")
def levelled(calibration):
    """The rig's calibration with dense stereo levelled on the bare worksurface, as
    ``load_or_calibrate`` makes it."""
    from autonomy.harness.rig_calibration import level_dense_stereo

    calib = replace(calibration)
    level_dense_stereo(SimWorld(SimConfig(scene=SceneConfig(fragments=0)), 0), calib)
    return calib


def test_levelling_finds_the_dense_matchs_own_bias_on_the_flat_surface(calibration, levelled):
    """Levelled, a survey of another flat scene puts it at z = 0 within 0.2 mm (unlevelled,
    the half-resolution match puts it about 0.7 mm high)."""
    assert calibration.dense_offset_m is None and 0.0003 < abs(levelled.dense_offset_m) < 0.002
    points = _cloud_heights(5, levelled)
    assert abs(np.median(points)) < 0.0002
    assert abs(np.median(_cloud_heights(5, calibration))) > 0.0003


def _cloud_heights(seed, calib):
    from autonomy.perception.relief import surface_points

    w = SimWorld(SimConfig(), seed)
    left, right = w.render()
    P = surface_points(DenseStereo(calib).point_cloud(left, right, 2), [], 0.003)
    inside = (np.abs(P[:, 0]) < 0.05) & (P[:, 1] > 0.01) & (P[:, 1] < 0.055)
    return P[inside, 2] - (calib.dense_offset_m or 0.0)


@pytest.mark.parametrize("seed", [1, 10003])  # a tuning seed and a held-out one
def test_the_relief_the_cameras_measure_is_the_cavitys_within_a_millimetre_under_the_fragments(seed, levelled):
    w, relief = _measured(seed, levelled)
    assert relief is not None
    fx0, fx1, fy0, fy1 = CAVITY.fragment_area_m
    X, Y = np.meshgrid(np.linspace(fx0, fx1, 60), np.linspace(fy0, fy1, 30))
    P = np.stack([X, Y], -1)
    err = relief.height(P) - w.scene.surface.height(P)
    # Mostly within what keeps closing jaws off the surface (they close 2.2 mm above it). On
    # slopes the levelled match sits 0.3-0.5 mm low (its bias depends on the slope).
    assert np.percentile(np.abs(err), 95) < 0.0012 and np.abs(err).max() < 0.0025 and abs(np.mean(err)) < 0.0006
    # The walls beside the fragments, as far as both cameras see them, are measured too.
    walls = np.array([[-0.08, 0.03], [0.08, 0.03]])
    assert np.abs(relief.height(walls) - w.scene.surface.height(walls)).max() < 0.002


def test_a_flat_worksurface_is_measured_flat(levelled):
    assert _measured(3, levelled, SceneConfig())[1] is None


@pytest.mark.slow
def test_a_trial_in_a_cavity_grasps_on_the_relief_it_measured_and_clears_it(calibrated_rig):
    """Two arms, three fragments on a cavity's floor: the first look measures the relief (a
    ``SurfaceSurveyed`` event, its heights the floor's), every fragment is removed, no collision,
    and every grasp's jaws stay above the true floor (its touches within the 1 mm of a touch)."""
    from autonomy.events import SurfaceSurveyed
    from autonomy.harness.trial import TrialSpec, run_trial

    spec = TrialSpec(2, 3, 4, "fast", ("sim.scene.surface=cavity", "execution.compute_charge=fixed"))
    r = run_trial(spec, calibrated_rig)
    m = r.metrics()
    surveyed = [e for e in r.events if isinstance(e, SurfaceSurveyed)]
    assert len(surveyed) == 1 and surveyed[0].outcome == "measured" and surveyed[0].t < 1.0
    truth = generate_scene(CAVITY, 4).surface
    fx0, fx1, fy0, fy1 = CAVITY.fragment_area_m
    floor = truth.height(np.stack(np.meshgrid(np.linspace(fx0, fx1, 20), np.linspace(fy0, fy1, 10)), -1))
    assert surveyed[0].high_m > floor.max() - 0.002
    assert m["fragments_removed"] == 3 and m["collisions"] == 0
    assert m["min_clearance_by_kind_m"]["surface"] > -0.001
