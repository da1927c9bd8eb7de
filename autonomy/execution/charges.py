"""What compute time a trial charges to its sim clock, per stage (``execution.compute_charge``).

``measured``: what the work took on this machine (a trial's event order then depends on the
machine's load). ``fixed``: constants, so that a trial replays exactly. ``jitter``: drawn from
the trial's seed around each stage's measured distribution (log-normal through its median and
95th percentile), so that seeds explore many event orders and each one replays exactly
(issue 24: a collision hid in one order of the two arms' steps)."""

from __future__ import annotations

from typing import Literal

import numpy as np

from autonomy.config import ExecutionConfig

Stage = Literal["perception", "planning"]
Z95 = 1.6448536269514722  # the standard normal's 95th percentile


class ComputeCharges:
    """The compute time [s] to charge for one piece of work, as the config says."""

    def __init__(self, cfg: ExecutionConfig, seed: int = 0) -> None:
        self.cfg = cfg
        # A stream of its own (the world's draws stay as they were); ``jitter_seed`` varies the
        # event order of one scene.
        self._rng = np.random.default_rng([seed, 24, cfg.jitter_seed])

    def charge(self, stage: Stage, measured_s: float) -> float:
        """The seconds to charge for work of ``stage`` that took ``measured_s`` here."""
        mode = self.cfg.compute_charge
        if mode == "measured":
            return measured_s
        if mode == "fixed":
            return self.cfg.fixed_perception_s if stage == "perception" else self.cfg.fixed_planning_s
        median, p95 = self.cfg.jitter_perception_s if stage == "perception" else self.cfg.jitter_planning_s
        sigma = np.log(p95 / median) / Z95
        return float(median * np.exp(sigma * self._rng.standard_normal()))
