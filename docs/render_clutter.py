"""The README's clutter render (docs/clutter_scene.jpg): seed 0, seven fragments, three lying on
others; the left camera, each detection outlined with the height of its top as perception
placed it (parted by height: orange), beside the truth's tops.

Run from the checkout: ``python docs/render_clutter.py``.
"""

from dataclasses import replace

import cv2
import numpy as np

from autonomy.config import PerceptionConfig, SceneConfig, SimConfig
from autonomy.perception.calibration import StereoCalibration
from autonomy.perception.pipeline import Perception
from autonomy.ports import StereoFrame
from autonomy.sim.world import SimWorld

calib = StereoCalibration.load("autonomy/data/rigs/sim-stereo-2014-1280x960.json")
world = SimWorld(replace(SimConfig(), scene=SceneConfig(layout="clutter", fragments=7)), 0)
left, right = world.render()
dets = Perception(calib, PerceptionConfig(), world.scene.receptacle).detect(StereoFrame(left, right, 0.0)).fragments
cam = calib.camera("left")
seen, truth = left.copy(), left.copy()
for d in dets:
    uv = np.round(cam.project(np.column_stack([d.outline, np.full(len(d.outline), d.centroid[2])]))).astype(np.int32)
    colour = (0, 140, 255) if d.level else (255, 160, 0)
    cv2.polylines(seen, [uv], True, colour, 2, cv2.LINE_AA)
    c = np.round(cam.project(d.centroid[None])[0]).astype(int)
    cv2.putText(
        seen, f"{d.centroid[2] * 1e3:.1f}", (int(c[0]) - 22, int(c[1]) + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 2
    )
for f in world.scene.fragments:
    top = f.z + f.height
    c = np.round(cam.project(np.array([[f.x, f.y, top]]))[0]).astype(int)
    label = f"{top * 1e3:.1f}" + (" on" if f.on is not None else "")
    cv2.putText(truth, label, (int(c[0]) - 22, int(c[1]) + 6), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (0, 0, 0), 2)
cv2.putText(
    seen, "seen: top height [mm] (orange: parted by height)", (20, 60), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 0, 0), 2
)
cv2.putText(
    truth, "truth: top height [mm] (on: lies on another)", (20, 60), cv2.FONT_HERSHEY_SIMPLEX, 0.9, (0, 0, 0), 2
)
crop = slice(0, 620)
out = np.hstack([seen[crop], truth[crop]])
out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
cv2.imwrite("docs/clutter_scene.jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 85])
