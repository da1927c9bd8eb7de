"""The README's cavity render (docs/cavity_scene.jpg): seed 2 with three healthy fragments, the
left camera beside the same image with the relief the cameras measured drawn as 2 mm contours.

Run from the checkout: ``python docs/render_cavity.py``.
"""

from dataclasses import replace

import cv2
import numpy as np

from autonomy.config import SceneConfig, SimConfig
from autonomy.kinematics import capsules
from autonomy.perception.calibration import StereoCalibration
from autonomy.perception.relief import RELIEF, survey
from autonomy.perception.stereo import DenseStereo
from autonomy.sim.world import SimWorld

calib = StereoCalibration.load("autonomy/data/rigs/sim-stereo-2014-1280x960.json")
world = SimWorld(replace(SimConfig(), scene=SceneConfig(surface="cavity", healthy=3)), 2)
left, right = world.render()
caps = [
    (c.a, c.b, c.radius)
    for arm in ("left", "right")
    for c in capsules(world.mounts[arm], world.true_joints(arm), arm, world._arms[arm].grasp)
]
relief = survey(DenseStereo(calib), left, right, caps, RELIEF.area_m, RELIEF, world.scene.receptacle)
assert relief is not None
img = left.copy()
cam = calib.camera("left")
xs, ys = np.linspace(-0.1, 0.1, 401), np.linspace(-0.01, 0.075, 171)
Z = relief.height(np.stack(np.meshgrid(xs, ys), -1))
for level in np.arange(0.002, 0.03, 0.002):
    contours, _ = cv2.findContours((Z >= level).astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    for c in (c.reshape(-1, 2) for c in contours if len(c) >= 10):
        uv = np.round(cam.project(np.column_stack([xs[c[:, 0]], ys[c[:, 1]], np.full(len(c), level)]))).astype(int)
        inner = (c[:, 0] > 0) & (c[:, 0] < len(xs) - 1) & (c[:, 1] > 0) & (c[:, 1] < len(ys) - 1)
        for k in np.flatnonzero(inner[:-1] & inner[1:]):
            cv2.line(img, tuple(map(int, uv[k])), tuple(map(int, uv[k + 1])), (200, 120, 40), 1, cv2.LINE_AA)
cv2.putText(img, "measured relief: contours every 2 mm", (20, 940), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (120, 60, 0), 2)
out = np.hstack([left, img])
out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
cv2.imwrite("docs/cavity_scene.jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 85])
