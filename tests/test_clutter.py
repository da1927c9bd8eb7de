"""Fragments in clutter (``sim.scene.layout=clutter``): the scene, the sim's physics of a fragment
lying on another, and the brain's rule (the top one first, its jaws closing above the one under)."""

from dataclasses import replace

import numpy as np
import pytest

from autonomy.config import ExecutionConfig, SceneConfig, SimConfig
from autonomy.execution.clutter import covered, grasp_base, supports
from autonomy.perception.fragments import FragmentDetection
from autonomy.scene import points_in_polygon
from autonomy.sim.scene_gen import generate_scene
from autonomy.sim.world import SimWorld

CLUTTER = SceneConfig(layout="clutter", healthy=3)


@pytest.mark.parametrize("seed", [0, 10001])
def test_every_second_fragment_lies_partly_on_the_one_before_it(seed):
    scene = generate_scene(CLUTTER, seed)
    ups = [f for f in scene.fragments if f.on is not None]
    assert len(ups) >= 3
    for f in ups:
        under = scene.fragments[f.on]
        assert under.on is None and f.z == pytest.approx(under.z + under.height)
        assert f.tissue == "diseased"  # healthy tissue never lies on another: what is under it could not be taken
        # 30-50% of its area over the one under it, by a grid of its own area.
        xs = np.linspace(-0.015, 0.015, 121)
        pts = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
        inside = pts[points_in_polygon(pts, f.outline)]
        c, s = np.cos(f.yaw), np.sin(f.yaw)
        world = inside @ np.array([[c, -s], [s, c]]).T + [f.x, f.y]
        share = points_in_polygon(world, under.outline_world()).mean()
        assert 0.28 <= share <= 0.52
        assert f.z + f.height > ExecutionConfig().single_fragment_max_m  # taller than any fragment alone
    assert all(f.z + f.height <= ExecutionConfig().single_fragment_max_m for f in scene.fragments if f.on is None)
    assert sum(f.tissue == "healthy" for f in scene.fragments) == 3


def test_taking_the_one_underneath_drops_the_one_on_it_to_the_surface():
    w = SimWorld(replace(SimConfig(), scene=replace(CLUTTER, healthy=0)), 0)
    up = next(f for f in w.scene.fragments if f.on is not None)
    before = w.fragments[up.id].T_world_fragment.copy()
    w._capture("left", {up.on: 0.9})
    after = w.fragments[up.id]
    assert after.on is None and after.T_world_fragment[2, 3] == 0.0
    np.testing.assert_array_equal(after.T_world_fragment[:2, 3], before[:2, 3])
    assert "taken from under it" in after.history[-1][1]


def _seen(f) -> FragmentDetection:
    """A detection where the fragment's lit top truly is, as perception reports one."""
    top = np.array([f.x, f.y, f.z + f.height])
    long_, short = f.extent()
    return FragmentDetection(top, top * [1, 1, 0.5], 0.0, f.outline_world(), (long_, short), np.zeros(2), np.zeros(2))


def test_the_top_one_is_fetched_first_and_grasped_above_the_one_under_it():
    """On true geometry (one detection per fragment at its top): each fragment on another is
    known to lie on it, the one under waits, and the jaws close above its top; a fragment alone
    is grasped from the surface. Side by side (packed) nothing is taken for lying on another."""
    cfg = ExecutionConfig()
    scene = generate_scene(CLUTTER, 2)
    dets = [_seen(f) for f in scene.fragments]
    assert supports(dets, None, cfg) == {f.id: f.on for f in scene.fragments if f.on is not None}
    assert covered(dets, None, cfg) == {f.on for f in scene.fragments if f.on is not None}
    for f in scene.fragments:
        expected = 0.0 if f.on is None else f.z
        assert grasp_base(f.id, dets, None, cfg) == pytest.approx(expected)
    packed = generate_scene(SceneConfig(layout="packed", fragments=8), 2)
    assert supports([_seen(f) for f in packed.fragments], None, cfg) == {}
