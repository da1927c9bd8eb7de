"""Fragments, grippers and the pickup check, scored against the sim's truth."""

from dataclasses import replace

import numpy as np
import pytest
from conftest import rect

from autonomy.config import PerceptionConfig, SimConfig
from autonomy.geometry import make, pose_error, rot_z
from autonomy.harness.rig_calibration import park_arms
from autonomy.kinematics import ARMS
from autonomy.perception.markers import pickup_check
from autonomy.perception.pipeline import Perception
from autonomy.scene import Fragment
from autonomy.sim.oracle import drive_true, true_grasp_pose
from autonomy.sim.world import SimWorld


def detect(world, calibration):
    perception = Perception(calibration, PerceptionConfig(), world.scene.receptacle)
    return perception.detect(world.camera.capture())


def truth_tops(world):
    return np.array(
        [[f.fragment.x, f.fragment.y, f.fragment.height] for f in world.truth.fragments() if f.status == "surface"]
    )


def nearest_errors(dets, truth):
    return [float(np.min(np.linalg.norm(truth - d.centroid, axis=1))) for d in dets]


@pytest.mark.parametrize("seed", [1, 2])
def test_separated_fragments_are_all_found_within_a_millimetre(calibration, seed):
    world = SimWorld(seed=seed)
    park_arms(world)
    dets = detect(world, calibration).fragments
    truth = truth_tops(world)
    assert len(dets) == len(truth) == 6
    errs = nearest_errors(dets, truth)
    assert max(errs) < 0.001
    # Every true fragment has its own detection.
    owners = {int(np.argmin(np.linalg.norm(truth - d.centroid, axis=1))) for d in dets}
    assert owners == set(range(6))


def test_jaw_angle_closes_across_the_narrow_axis(calibration, make_world):
    world = make_world([Fragment(0, rect(0.016, 0.008), 0.005, 0.0, 0.03, 0.4)])
    park_arms(world)
    (d,) = detect(world, calibration).fragments
    narrow = (0.4 + np.pi / 2) % np.pi
    assert abs(((d.jaw_angle - narrow + np.pi / 2) % np.pi) - np.pi / 2) < np.deg2rad(5)
    assert d.size[0] == pytest.approx(0.016, abs=0.0015) and d.size[1] == pytest.approx(0.008, abs=0.0015)
    assert d.grasp_point[2] == pytest.approx(0.0025, abs=0.0005)


def test_touching_fragments_are_split(calibration):
    base = SimConfig()
    world = SimWorld(replace(base, scene=replace(base.scene, layout="packed")), seed=3)
    park_arms(world)
    dets = detect(world, calibration).fragments
    truth = truth_tops(world)
    assert len(dets) == 6
    assert sum(d.split for d in dets) >= 4
    assert max(nearest_errors(dets, truth)) < 0.0015


def test_no_fragments_no_detections(calibration, make_world):
    world = make_world([])
    assert detect(world, calibration).fragments == ()


def test_fragments_in_the_receptacle_are_ignored_and_one_on_the_rim_is_not(calibration, make_world):
    world = make_world(
        [Fragment(0, rect(0.01, 0.01), 0.004, 0.0, -0.05, 0.0), Fragment(1, rect(0.012, 0.008), 0.004, 0.02, 0.0, 0.0)]
    )
    park_arms(world)
    rim_y = -0.05 + 0.035 + 0.0015
    world.fragments[1].T_world_fragment = make(rot_z(0.0), (0.02, rim_y, 0.012))
    dets = detect(world, calibration).fragments
    assert len(dets) == 1
    assert np.linalg.norm(dets[0].centroid - [0.02, rim_y, 0.016]) < 0.001


def test_a_fragment_seen_by_one_camera_only_is_not_reported(calibration, make_world):
    # Far left: inside the left camera's view, outside the right one's.
    world = make_world(
        [Fragment(0, rect(0.01, 0.01), 0.004, -0.105, 0.0, 0.0), Fragment(1, rect(0.01, 0.01), 0.004, -0.055, 0.0, 0.0)]
    )
    park_arms(world)
    dets = detect(world, calibration).fragments
    assert len(dets) == 1 and abs(dets[0].centroid[0] + 0.055) < 0.001


def test_fragment_partly_under_a_jaw_is_flagged_and_still_located(calibration, make_world):
    world = make_world([Fragment(0, rect(0.014, 0.010), 0.005, 0.0, 0.03, 0.0)])
    park_arms(world)
    drive_true(world, "left", true_grasp_pose(world, "left", -0.006, 0.03, 0.0, 0.008))
    dets = detect(world, calibration).fragments
    assert len(dets) == 1
    d = dets[0]
    assert d.occluded
    # The paper's reference point: near the fragment, not at the jaw.
    assert np.linalg.norm(d.centroid[:2] - [0.0, 0.03]) < 0.008


def test_gripper_poses_match_the_truth(calibration):
    world = SimWorld(seed=4)
    rng = np.random.default_rng(1)
    for arm, x in (("left", -0.03), ("right", 0.03)):
        drive_true(world, arm, true_grasp_pose(world, arm, x, 0.01, rng.uniform(0, np.pi), 0.03))
    dets = detect(world, calibration)
    for arm in ARMS:
        g = dets.grippers[arm]
        assert g.seen, g.reason
        dp, dr = pose_error(g.T_world_gripper, world.truth.T_world_gripper(arm))
        assert dp < 0.0005 and np.degrees(dr) < 1.0
        assert g.opening == pytest.approx(world.truth.grasp(arm), abs=np.deg2rad(3))


def test_marks_hidden_in_one_view_give_a_reason_not_a_pose(calibration, make_world):
    world = make_world([])
    drive_true(world, "left", true_grasp_pose(world, "left", -0.1, 0.0, 0.0, 0.03))
    g = detect(world, calibration).grippers["left"]
    assert not g.seen and "right view" in g.reason


def test_marks_turned_away_give_a_reason(calibration, make_world):
    from autonomy.kinematics import grasp_pose

    world = make_world([])
    drive_true(world, "left", grasp_pose(-0.02, 0.03, 0.3, 0.02, tilt=-0.6))
    g = detect(world, calibration).grippers["left"]
    assert not g.seen and "not seen" in g.reason


def test_pickup_check_tells_a_held_fragment_from_an_empty_grasp(calibration, make_world):
    cfg = PerceptionConfig()
    results = {}
    for name, dy in (("held", 0.0), ("empty", 0.02)):
        world = make_world([Fragment(0, rect(0.012, 0.008), 0.005, 0.02, 0.03, 0.0)])
        arm = "right"
        drive_true(world, arm, true_grasp_pose(world, arm, 0.02, 0.03 + dy, np.pi / 2, 0.02))
        drive_true(world, arm, true_grasp_pose(world, arm, 0.02, 0.03 + dy, np.pi / 2, 0.0015))
        world.arms[arm].set_grasp(True)
        world.clock.wait_until_still()
        T = world.truth.T_world_gripper(arm)
        T[2, 3] += 0.02
        drive_true(world, arm, T)
        frame = world.camera.capture()
        check = pickup_check(
            frame.left, frame.right, calibration, world.truth.T_world_gripper(arm), world.truth.grasp(arm), cfg
        )
        results[name] = (check, any(f.carried_by == arm for f in world.truth.fragments()))
    assert results["held"][1] and results["held"][0].holding and results["held"][0].confidence > 0.5
    assert not results["empty"][1] and not results["empty"][0].holding


def test_dense_point_cloud_finds_the_worksurface(calibration):
    from autonomy.perception.stereo import DenseStereo

    world = SimWorld(seed=5)
    park_arms(world)
    frame = world.camera.capture()
    stereo = DenseStereo(calibration)
    cloud = stereo.point_cloud(frame.left, frame.right)
    assert len(cloud.points) > 20000
    assert abs(stereo.surface_height(cloud, (-0.06, 0.06, 0.0, 0.06))) < 0.0015
    # The cloud spans the workspace in view, and it is where the cameras look.
    P = cloud.points
    assert P[:, 0].min() < -0.07 and P[:, 0].max() > 0.07 and P[:, 1].min() < -0.07 and P[:, 1].max() > 0.05


def test_searching_boxes_finds_what_the_whole_image_shows(calibration):
    """The boxed search (coarse boxes on the left, epipolar boxes on the right) reports the
    same fragments and gripper poses as converting both images whole."""
    from autonomy.perception.colour import ColourImage
    from autonomy.perception.fragments import detect_fragments
    from autonomy.perception.markers import detect_gripper

    world = SimWorld(seed=4)
    rng = np.random.default_rng(2)
    for arm, x in (("left", -0.03), ("right", 0.03)):
        drive_true(world, arm, true_grasp_pose(world, arm, x, 0.01, rng.uniform(0, np.pi), 0.03))
    frame = world.camera.capture()
    cfg = PerceptionConfig()
    boxed = Perception(calibration, cfg).detect(frame)
    left, right = ColourImage(frame.left, cfg.downscale), ColourImage(frame.right, cfg.downscale)
    whole = detect_fragments(left, right, calibration, cfg)
    assert len(boxed.fragments) == len(whole) == len(world.scene.fragments)
    for a, b in zip(sorted(boxed.fragments, key=lambda d: d.centroid[0]), sorted(whole, key=lambda d: d.centroid[0])):
        np.testing.assert_allclose(a.centroid, b.centroid, atol=1e-9)
    for arm in ARMS:
        g = detect_gripper(left, right, calibration, arm, cfg)
        assert boxed.grippers[arm].seen and g.seen
        np.testing.assert_allclose(boxed.grippers[arm].T_world_gripper, g.T_world_gripper, atol=1e-9)


def test_a_region_cut_by_a_box_edge_is_dropped_not_cut(calibration, make_world):
    from autonomy.perception.colour import ColourImage
    from autonomy.perception.fragments import fragment_regions

    world = make_world([Fragment(0, rect(0.012, 0.008), 0.003, 0.0, 0.02, 0.0)])
    park_arms(world)
    frame = world.camera.capture()
    cfg = PerceptionConfig()
    (whole,) = fragment_regions(ColourImage(frame.left, cfg.downscale), cfg)
    x, y, w, h = whole.bbox
    around = ColourImage(frame.left, cfg.downscale, [(x - 3, y - 3, x + w + 3, y + h + 3)])
    half = ColourImage(frame.left, cfg.downscale, [(x - 3, y - 3, x + w // 2, y + h + 3)])
    assert len(fragment_regions(around, cfg)) == 1
    np.testing.assert_allclose(fragment_regions(around, cfg)[0].centroid, whole.centroid)
    assert fragment_regions(half, cfg) == []


def test_pixel_refinement_recovers_a_pose_from_exact_mark_pixels(calibration):
    """Marks projected from a known pose and opening; the refinement, started 2 deg, 1 mm and
    3 deg of opening off, returns the pose and opening that projected them."""
    from autonomy.geometry import exp_so3, make, transform_points
    from autonomy.perception.markers import _mark_model, _refine

    T_true = make(exp_so3(np.array([2.4, 0.3, -0.2])), np.array([0.01, 0.02, 0.015]))
    g_true = np.deg2rad(60.0)
    P = transform_points(T_true, _mark_model(g_true))
    left, right = calibration.camera("left").project(P), calibration.camera("right").project(P)
    seen = {k: (left[i], right[i]) for i, k in enumerate([(0, 0), (0, 1), (1, 0), (1, 1)])}
    T0 = T_true @ make(exp_so3(np.deg2rad([1.5, -1.0, 0.8])), np.array([0.0007, -0.0005, 0.0004]))
    T, g = _refine(calibration, T0, g_true + np.deg2rad(3.0), seen)
    dp, dr = pose_error(T, T_true)
    assert dp < 1e-6 and np.degrees(dr) < 1e-4
    assert g == pytest.approx(g_true, abs=1e-6)


def test_closed_jaws_give_no_pose_but_their_marks_place_the_gripper(calibration, make_world):
    """Jaws closed (carrying) have no orientation from their marks, yet the marks tell where the
    gripper is to a few millimetres, whatever the belief was: a stall shows while it carries."""
    from autonomy.perception.markers import placed_by_marks

    world = make_world([])
    drive_true(world, "left", true_grasp_pose(world, "left", -0.02, 0.02, 0.4, 0.03))
    world.arms["left"].set_grasp(True)
    world.clock.wait_until_still()
    g = detect(world, calibration).grippers["left"]
    truth = world.truth.T_world_gripper("left")
    assert not g.seen and len(g.marks) >= 2, g.reason
    believed = truth.copy()
    believed[:3, 3] += [0.012, -0.008, 0.004]  # a belief 15 mm off, as after a stall
    placed = placed_by_marks(g, believed)
    assert np.linalg.norm(placed[:3, 3] - truth[:3, 3]) < 0.002
    assert np.allclose(placed[:3, :3], believed[:3, :3])  # the orientation is the belief's


def test_each_fragment_is_told_diseased_or_healthy_by_its_colour_as_the_truth_has_it(calibration):
    """Scenes of six diseased and three healthy fragments (seeded saturations): each detection's
    class is its true fragment's, the confidence lies in [0.5, 1], and a healthy fragment whose
    red comes nearer the diseased one's is judged with less confidence."""
    cfg = SimConfig()
    cfg = replace(cfg, scene=replace(cfg.scene, healthy=3))
    judged = []
    for seed in (5, 6, 7):
        world = SimWorld(cfg, seed=seed)
        park_arms(world)
        frags = [fs.fragment for fs in world.truth.fragments()]
        for d in detect(world, calibration).fragments:
            f = min(frags, key=lambda f: np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]))
            assert np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]) < 0.004
            assert d.tissue == f.tissue and 0.5 <= d.tissue_confidence <= 1.0
            if f.tissue == "healthy":
                judged.append((f.saturation, d.tissue_confidence))
    assert len(judged) == 9
    by_colour = sorted(judged)
    assert by_colour[-1][1] < by_colour[0][1]  # the deepest healthy red: the least sure
