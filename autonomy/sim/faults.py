"""The faults the sim injects (``faults.*``): what the camera delivers, how the arms' joints and
encoders depart from their motors, and what a grasp does to its fragment.

Every draw comes from streams of the trial's seed of their own, so that turning a fault on
changes no other draw of the world, and a trial with faults replays.
The brain never sees this module: it meets the faults only through the ports.
"""

from __future__ import annotations

import cv2
import numpy as np

from autonomy.config import FaultConfig
from autonomy.geometry import Array
from autonomy.kinematics import ArmSide
from autonomy.sim.render import COLOUR_BGR, FRAGMENT_TOP

GLARE_RADIUS_PX = (3, 9)


class SimFaults:
    """One trial's faults, asked by the camera, the encoders, the joints and the grasps."""

    def __init__(self, cfg: FaultConfig, seed: int) -> None:
        self.cfg = cfg
        self._camera = np.random.default_rng([seed, 17, 1])
        self._grasp = np.random.default_rng([seed, 17, 2])
        self._glare = np.random.default_rng([seed, 17, 3])
        self._frozen: tuple[Array, Array, float] | None = None  # the frame a frozen camera repeats
        self._stalled_at: float | None = None  # the stalled joint's true value [rad; m]
        self._glitched = False

    # ---- camera ---------------------------------------------------------------------------
    def dropped(self) -> bool:
        """Whether the frame exposed now is lost on its way (the camera delivers the next one)."""
        return self.cfg.frame_drop_rate > 0 and bool(self._camera.random() < self.cfg.frame_drop_rate)

    def extra_latency_s(self) -> float:
        """Latency added to this frame [s]."""
        c = self.cfg
        return c.frame_latency_s + (c.frame_latency_jitter_s * self._camera.random() if c.frame_latency_jitter_s else 0)

    def frozen_frame(self, t_exp: float) -> tuple[Array, Array, float] | None:
        """The frame a frozen camera still delivers at exposure time ``t_exp``, or None."""
        c = self.cfg
        if c.camera_freeze_s > 0 and c.camera_freeze_at_s <= t_exp < c.camera_freeze_at_s + c.camera_freeze_s:
            return self._frozen
        return None

    def delivered(self, left: Array, right: Array, t_exp: float) -> tuple[Array, Array]:
        """The images as the camera delivers them: glare, one camera out; remembered for a freeze."""
        c = self.cfg
        if c.glare_blobs:
            for img in (left, right):
                self._add_glare(img)
        if c.camera_out_s > 0 and c.camera_out_at_s <= t_exp < c.camera_out_at_s + c.camera_out_s:
            if c.camera_out == "left":
                left = np.zeros_like(left)
            else:
                right = np.zeros_like(right)
        if c.camera_freeze_s > 0 and t_exp < c.camera_freeze_at_s:
            self._frozen = (left, right, t_exp)
        return left, right

    def _add_glare(self, img: Array) -> None:
        """Blobs where each camera sees them (glare is view-dependent): white, or in the colour of
        what the detectors look for (a fragment's red, a jaw mark's colour, drawn per blob)."""
        h, w = img.shape[:2]
        marks = list(COLOUR_BGR.values())
        for _ in range(self.cfg.glare_blobs):
            x, y = int(self._glare.integers(0, w)), int(self._glare.integers(0, h))
            r = int(self._glare.integers(*GLARE_RADIUS_PX))
            tint = self.cfg.glare_tint
            colour = (255, 255, 255) if tint == "white" else FRAGMENT_TOP if tint == "fragment" else None
            if colour is None:
                colour = marks[int(self._glare.integers(0, len(marks)))]
            cv2.circle(img, (x, y), r, colour, -1, cv2.LINE_AA)

    def smear(self) -> tuple[ArmSide, float] | None:
        """The arm whose first jaw mark is partly under blood, and the share covered."""
        return (self.cfg.mark_smear_arm, self.cfg.mark_smear) if self.cfg.mark_smear > 0 else None  # type: ignore[return-value]

    # ---- arms -----------------------------------------------------------------------------
    def true_joints(self, arm: ArmSide, t: float, q_true: Array) -> Array:
        """The joints as they are, given what the cables make of the motors: a slipped cable's
        offset, a stalled joint held where it stopped."""
        c = self.cfg
        if c.cable_slip_m and arm == c.cable_slip_arm and t >= c.cable_slip_at_s:
            q_true = q_true.copy()
            q_true[2] += c.cable_slip_m
        if c.stall_joint >= 0 and arm == c.stall_arm and t >= c.stall_at_s:
            q_true = q_true.copy()
            if self._stalled_at is None:
                self._stalled_at = float(q_true[c.stall_joint])
            q_true[c.stall_joint] = self._stalled_at
        return q_true

    def encoder(self, arm: ArmSide, t: float, reading: Array, moving: bool) -> Array:
        """An encoder reading as it arrives: the one glitched reading far off (the first one
        taken at rest from ``encoder_glitch_at_s``)."""
        c = self.cfg
        due = t >= c.encoder_glitch_at_s and not moving
        if c.encoder_glitch_rad and not self._glitched and arm == c.encoder_glitch_arm and due:
            self._glitched = True
            reading = reading.copy()
            reading[0] += c.encoder_glitch_rad
        return reading

    # ---- fragments ------------------------------------------------------------------------
    def slips_on_lift(self) -> bool:
        """Whether a fragment just grasped slips from the jaws as they lift."""
        return self.cfg.fragment_slip_rate > 0 and bool(self._grasp.random() < self.cfg.fragment_slip_rate)

    def push(self) -> Array | None:
        """The (x, y) a closing grasp pushes its fragment by instead of taking it [m], or None."""
        c = self.cfg
        if c.fragment_push_rate > 0 and self._grasp.random() < c.fragment_push_rate:
            a = self._grasp.uniform(0, 2 * np.pi)
            return np.array([np.cos(a), np.sin(a)]) * c.fragment_push_m
        return None
