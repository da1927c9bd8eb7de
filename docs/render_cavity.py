"""The README's cavity render (docs/cavity_scene.jpg): seed 2, the left camera beside the relief measured. Run from the checkout."""

import sys, numpy as np, cv2

sys.path.insert(0, "tests")
from autonomy.config import SceneConfig
from autonomy.perception.calibration import StereoCalibration
from test_cavity import _measured

calib = StereoCalibration.load("autonomy/data/rigs/sim-stereo-2014-1280x960.json")
w, rel = _measured(2, calib, SceneConfig(surface="cavity", healthy=3))
L, _ = w.render()
img = L.copy()
cam = calib.camera("left")
# Contours of the measured relief every 2 mm, drawn where the camera sees them.
xs, ys = np.linspace(-0.1, 0.1, 401), np.linspace(-0.01, 0.075, 171)
X, Y = np.meshgrid(xs, ys)
Z = rel.height(np.stack([X, Y], -1))
for level in np.arange(0.002, 0.03, 0.002):
    mask = (Z >= level).astype(np.uint8)
    cs, _ = cv2.findContours(mask, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    for c in cs:
        c = c.reshape(-1, 2)
        if len(c) < 10:
            continue
        P = np.column_stack([xs[c[:, 0]], ys[c[:, 1]], np.full(len(c), level)])
        uv = np.round(cam.project(P)).astype(np.int32)
        inner = (c[:, 0] > 0) & (c[:, 0] < len(xs) - 1) & (c[:, 1] > 0) & (c[:, 1] < len(ys) - 1)
        for k in range(len(c) - 1):
            if inner[k] and inner[k + 1]:
                cv2.line(
                    img, tuple(int(v) for v in uv[k]), tuple(int(v) for v in uv[k + 1]), (200, 120, 40), 1, cv2.LINE_AA
                )
cv2.putText(
    img, "measured relief: contours every 2 mm", (20, 940), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (120, 60, 0), 2, cv2.LINE_AA
)
out = np.hstack([L, img])
out = cv2.resize(out, (out.shape[1] // 2, out.shape[0] // 2), interpolation=cv2.INTER_AREA)
cv2.imwrite("docs/cavity_scene.jpg", out, [cv2.IMWRITE_JPEG_QUALITY, 85])
print(out.shape)
