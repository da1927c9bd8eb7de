"""Small line charts drawn with OpenCV (no plotting library in the stack), written as PNG."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

W, H = 720, 440
LEFT, RIGHT, TOP, BOTTOM = 80, 30, 50, 60
COLOURS = [(180, 90, 20), (30, 30, 200), (40, 150, 40), (150, 60, 150)]


def line_chart(
    path: str,
    title: str,
    x_label: str,
    y_label: str,
    series: Sequence[tuple[str, Sequence[float], Sequence[float]]],
    band: tuple[float, float] | None = None,
) -> None:
    """Write a chart of named (x, y) series to path; ``band`` shades a y range (e.g. a target)."""
    img = np.full((H, W, 3), 255, np.uint8)
    xs = np.concatenate([np.asarray(s[1], float) for s in series])
    ys = np.concatenate([np.asarray(s[2], float) for s in series])
    x0, x1 = 0.0, float(xs.max()) or 1.0
    y0, y1 = 0.0, float(max(ys.max(), band[1] if band else 0.0)) * 1.1 or 1.0

    def px(x: float, y: float) -> tuple[int, int]:
        u = LEFT + (x - x0) / (x1 - x0) * (W - LEFT - RIGHT)
        v = H - BOTTOM - (y - y0) / (y1 - y0) * (H - TOP - BOTTOM)
        return int(round(u)), int(round(v))

    if band:
        cv2.rectangle(img, px(x0, band[1]), px(x1, band[0]), (225, 240, 225), -1)
    font = cv2.FONT_HERSHEY_SIMPLEX
    for k in range(6):
        y = y0 + (y1 - y0) * k / 5
        cv2.line(img, px(x0, y), px(x1, y), (225, 225, 225), 1)
        cv2.putText(img, f"{y:.1f}", (8, px(x0, y)[1] + 5), font, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    for x in np.unique(xs):
        cv2.putText(img, f"{x:g}", (px(x, y0)[0] - 10, H - BOTTOM + 20), font, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.line(img, px(x0, y0), px(x1, y0), (0, 0, 0), 1)
    cv2.line(img, px(x0, y0), px(x0, y1), (0, 0, 0), 1)
    for i, (name, sx, sy) in enumerate(series):
        colour = COLOURS[i % len(COLOURS)]
        pts = np.array([px(x, y) for x, y in zip(sx, sy)], np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(v) for v in p), 4, colour, -1, cv2.LINE_AA)
        cv2.putText(img, name, (LEFT + 10, TOP + 18 + 20 * i), font, 0.5, colour, 1, cv2.LINE_AA)
    cv2.putText(img, title, (LEFT, 30), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, x_label, (W // 2 - 60, H - 15), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, y_label, (8, TOP - 12), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    if not cv2.imwrite(path, img):
        raise ValueError(f"could not write the chart to {path}")
