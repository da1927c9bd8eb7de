from dataclasses import replace

import numpy as np
import pytest

from autonomy.config import SceneConfig
from autonomy.scene import polygon_area, polygon_centroid, polygon_distance
from autonomy.sim.scene_gen import generate_scene


def test_same_seed_same_scene():
    a, b = generate_scene(SceneConfig(), 3), generate_scene(SceneConfig(), 3)
    assert a.describe() == b.describe()
    assert generate_scene(SceneConfig(), 4).describe() != a.describe()


@pytest.mark.parametrize("seed", range(10))
def test_random_fragments_lie_apart_inside_the_area_with_the_paper_sizes(seed):
    cfg = SceneConfig()
    scene = generate_scene(cfg, seed)
    assert len(scene.fragments) == 6
    x0, x1, y0, y1 = cfg.fragment_area_m
    outlines = [f.outline_world() for f in scene.fragments]
    for f, o in zip(scene.fragments, outlines):
        assert x0 <= o[:, 0].min() and o[:, 0].max() <= x1 and y0 <= o[:, 1].min() and o[:, 1].max() <= y1
        longest, _ = f.extent()
        assert 0.008 - 1e-9 <= longest <= 0.020 + 1e-9
        assert 0.003 <= f.height <= 0.008
        assert np.linalg.norm(polygon_centroid(f.outline)) < 1e-12  # outline centred on its centroid
        assert polygon_area(f.outline) > 0
    for i in range(len(outlines)):
        for j in range(i + 1, len(outlines)):
            assert polygon_distance(outlines[i], outlines[j]) >= cfg.min_gap_m


def test_packed_layout_has_touching_pairs():
    scene = generate_scene(replace(SceneConfig(), layout="packed"), 5)
    o = [f.outline_world() for f in scene.fragments]
    touching = [polygon_distance(o[i], o[i + 1]) for i in range(0, len(o) - 1, 2)]
    assert all(d <= 0.0005 for d in touching)


def test_edge_layout_puts_fragments_at_the_border():
    cfg = replace(SceneConfig(), layout="edge")
    x0, x1, y0, y1 = cfg.fragment_area_m
    for seed in range(3):
        scene = generate_scene(cfg, seed)
        gaps = []
        for f in scene.fragments:
            o = f.outline_world()
            gaps.append(min(o[:, 0].min() - x0, x1 - o[:, 0].max(), o[:, 1].min() - y0, y1 - o[:, 1].max()))
        assert sum(g < 0.003 for g in gaps) >= 2


def test_bad_layouts_are_refused_clearly():
    with pytest.raises(ValueError, match="layout"):
        generate_scene(replace(SceneConfig(), layout="heap"), 0)
    with pytest.raises(ValueError, match="fewer"):
        generate_scene(replace(SceneConfig(), fragments=200), 0)


def test_healthy_tissue_joins_the_diseased_fragments_and_leaves_a_scene_without_it_as_it_was():
    base = generate_scene(SceneConfig(), 4)
    mixed = generate_scene(SceneConfig(healthy=3), 4)
    assert all(f.tissue == "diseased" and f.saturation is None for f in base.fragments)
    healthy = [f for f in mixed.fragments if f.tissue == "healthy"]
    assert len(mixed.fragments) == 9 and len(healthy) == 3
    mean, spread = SceneConfig().healthy_saturation
    assert all(abs(f.saturation - mean) < 4 * spread for f in healthy)
    # The same draws place them as a nine-fragment scene of diseased tissue would be placed.
    nine = generate_scene(SceneConfig(fragments=9), 4)
    assert [(f.x, f.y, f.yaw) for f in nine.fragments] == [(f.x, f.y, f.yaw) for f in mixed.fragments]
    with pytest.raises(ValueError, match="healthy must be >= 0"):
        generate_scene(SceneConfig(healthy=-1), 4)
