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
    assert "went from under it" in after.history[-1][1]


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
    # With the one under it not seen, a fragment that tall is two seen as one: the jaws close
    # on its top part only, above the one under it.
    up = next(f for f in scene.fragments if f.on is not None)
    unseen = [d for f, d in zip(scene.fragments, dets) if f.id != up.on]
    tall = next(i for i, f in enumerate(f for f in scene.fragments if f.id != up.on) if f.id == up.id)
    assert tall not in supports(unseen, None, cfg)
    base = grasp_base(tall, unseen, None, cfg)
    assert base + cfg.grasp_tip_z_m == pytest.approx(up.z + up.height - cfg.stack_bite_m)
    assert base + cfg.grasp_tip_z_m > up.z  # the jaws' tips above the one under it
    packed = generate_scene(SceneConfig(layout="packed", fragments=8), 2)
    assert supports([_seen(f) for f in packed.fragments], None, cfg) == {}


def test_outline_levels_part_two_tops_and_not_one():
    """Otsu's split of outline heights: two groups apart by more than the gap are two tops, and
    only when each level makes one run along the outline (not interleaved noise)."""
    from autonomy.perception.stacks import arcs, two_levels

    rng = np.random.default_rng(1)
    low, high = rng.normal(0.005, 0.0006, 60), rng.normal(0.011, 0.0006, 40)
    z = np.r_[low, high, [0.05, -0.04]]  # and two wild row ends
    part = two_levels(z, 0.0025)
    assert part is not None and 0.0065 < part < 0.0095
    assert two_levels(rng.normal(0.006, 0.0008, 100), 0.0025) is None
    place = np.r_[np.linspace(0, 0.6, 60), np.linspace(0.6, 1.0, 40), [0.3, 0.7]]
    assert arcs(place, z > part) <= 2
    assert arcs(rng.permutation(place), z > part) > 2


@pytest.mark.parametrize("seed", [0, 10002])
def test_a_fragment_lying_on_another_is_placed_at_its_top_where_a_lump_is_parted_by_height(seed, calibration):
    """A rendered clutter scene: each fragment alone in it is seen where it is, as before; on the
    tuning seed the lumps parted by height give tops within 4 mm (x-y) of a true fragment's
    centre and 1.5 mm of its top. (On held-out seeds they are often missed, or, once in four
    scenes, placed wrong: ``debride bench perception`` reports how often.)"""
    from autonomy.config import PerceptionConfig
    from autonomy.perception.pipeline import Perception
    from autonomy.ports import StereoFrame

    w = SimWorld(replace(SimConfig(), scene=replace(CLUTTER, healthy=0, fragments=7)), seed)
    left, right = w.render()
    dets = (
        Perception(calibration, PerceptionConfig(), w.scene.receptacle).detect(StereoFrame(left, right, 0.0)).fragments
    )
    frags = w.scene.fragments
    levels = [d for d in dets if d.level]
    assert len(levels) >= (2 if seed == 0 else 0)
    for d in levels if seed == 0 else []:
        f = min(frags, key=lambda f: np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]))
        assert np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]) < 0.004
        assert abs(d.centroid[2] - (f.z + f.height)) < 0.0015, (d.centroid, f)
    alone = [f for f in frags if f.on is None and not any(g.on == f.id for g in frags)]
    for f in alone:
        assert any(np.hypot(f.x - d.centroid[0], f.y - d.centroid[1]) < 0.002 for d in dets)
