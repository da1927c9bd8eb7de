"""Diseased or healthy tissue, told apart by how a fragment's top looks to the cameras.

Diseased tissue is a saturated red; healthy tissue the same red, paler. A region's saturation is
its interior pixels' median (the anti-aliased edge left out), and the probability that it is
diseased rises as a logistic curve across ``tissue_saturation_split``: a pale diseased fragment
or a deep healthy one is misjudged, and the confidence says how near the split it was.
"""

from __future__ import annotations

import cv2
import numpy as np

from autonomy.config import PerceptionConfig
from autonomy.geometry import Array

TISSUES = ("diseased", "healthy")


def region_saturation(hsv: Array, mask: Array, x: int, y: int, q: float = 50.0) -> float:
    """The ``q``-th percentile (the median by default) of the HSV saturation (0-255) of a
    region's interior: ``mask`` (boolean) placed at (x, y) of ``hsv``; the whole region when it
    is too thin to lose its edge."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    use = inner if inner.sum() >= 4 else mask
    patch = hsv[y : y + mask.shape[0], x : x + mask.shape[1], 1]
    return float(np.median(patch[use]) if q == 50.0 else np.percentile(patch[use], q))


def p_diseased(saturation: float, cfg: PerceptionConfig) -> float:
    """Probability that a region of this saturation is diseased tissue."""
    z = (saturation - cfg.tissue_saturation_split) / cfg.tissue_saturation_width
    return float(1.0 / (1.0 + np.exp(-np.clip(z, -50.0, 50.0))))


def tissue_of(p: float) -> str:
    """The class a probability of disease names (ties: diseased, for a person to confirm)."""
    return "diseased" if p >= 0.5 else "healthy"
