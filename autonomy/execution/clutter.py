"""Fragments in clutter: which detections lie on others, and how high what is under them is.

No foam fragment alone stands taller than ``execution.single_fragment_max_m`` above the surface
under it; a detection whose top is higher lies on something. What it lies on is the highest
detection beside it (their seen outlines within ``stack_gap_m``: the upper fragment's shaded
sides part their lit tops in the images) whose top is lower by at least ``stack_step_m``. The
jaws then close that much higher (above the one underneath, not through it), and the one
underneath is not fetched while anything lies on it: the top one first. A detection that tall
with nothing seen under it is two seen as one: its jaws close ``stack_bite_m`` below its top,
on the top one's part, not from the surface (they would take both, and what is under may be
healthy).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from autonomy.config import ExecutionConfig
from autonomy.perception.fragments import FragmentDetection
from autonomy.scene import polygon_distance
from autonomy.surface import HeightField, surface_height


def _above(d: FragmentDetection, relief: HeightField | None) -> float:
    """How high the detection's top is above the surface under it [m]."""
    return float(d.centroid[2]) - surface_height(relief, float(d.centroid[0]), float(d.centroid[1]))


def supports(
    fragments: Sequence[FragmentDetection], relief: HeightField | None, cfg: ExecutionConfig
) -> dict[int, int]:
    """For each detection lying on another (by index): the index of the one under it."""
    out: dict[int, int] = {}
    for i, d in enumerate(fragments):
        if _above(d, relief) <= cfg.single_fragment_max_m:
            continue
        best = None
        for j, e in enumerate(fragments):
            if j == i or float(e.centroid[2]) > float(d.centroid[2]) - cfg.stack_step_m:
                continue
            reach = 0.5 * (d.size[0] + e.size[0]) + cfg.stack_gap_m
            if float(np.hypot(*(d.centroid[:2] - e.centroid[:2]))) > reach:
                continue
            if polygon_distance(d.outline, e.outline) <= cfg.stack_gap_m and (
                best is None or float(e.centroid[2]) > float(fragments[best].centroid[2])
            ):
                best = j
        if best is not None:
            out[i] = best
    return out


def covered(
    fragments: Sequence[FragmentDetection],
    relief: HeightField | None,
    cfg: ExecutionConfig,
    on: dict[int, int] | None = None,
) -> set[int]:
    """The detections something lies on: not to be fetched until it is gone (``on``:
    ``supports`` of these detections, when the caller has it already)."""
    return set((supports(fragments, relief, cfg) if on is None else on).values())


def grasp_base(
    index: int,
    fragments: Sequence[FragmentDetection],
    relief: HeightField | None,
    cfg: ExecutionConfig,
    on: dict[int, int] | None = None,
) -> float:
    """The height [m] the jaws close above for detection ``index``: the surface under it, the
    top of the fragment it lies on, or (on one unseen) ``stack_bite_m`` below its own top.
    ``on``: ``supports`` of these detections, when the caller has it already."""
    d = fragments[index]
    base = surface_height(relief, float(d.centroid[0]), float(d.centroid[1]))
    under = (supports(fragments, relief, cfg) if on is None else on).get(index)
    if under is not None:
        return max(base, float(fragments[under].centroid[2]))
    if _above(d, relief) > cfg.single_fragment_max_m:  # on something unseen: close on its top part only
        return float(d.centroid[2]) - cfg.stack_bite_m - cfg.grasp_tip_z_m
    return base
