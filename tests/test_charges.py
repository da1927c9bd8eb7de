"""Compute charges: measured, fixed, or jittered from the trial's seed around each stage's
measured distribution, replaying exactly."""

from dataclasses import replace

import numpy as np
import pytest

from autonomy.config import ExecutionConfig
from autonomy.execution.charges import ComputeCharges


def test_fixed_and_measured_charges_are_the_constant_and_the_measurement():
    fixed = ComputeCharges(ExecutionConfig(compute_charge="fixed"))
    assert fixed.charge("planning", 0.5) == ExecutionConfig().fixed_planning_s
    assert fixed.charge("perception", 0.5) == ExecutionConfig().fixed_perception_s
    assert ComputeCharges(ExecutionConfig()).charge("planning", 0.123) == 0.123


def test_jittered_charges_have_each_stage_s_median_and_95th_percentile_and_replay():
    cfg = ExecutionConfig(compute_charge="jitter")
    draws = np.array([ComputeCharges(cfg, seed=4).charge("planning", 9.0) for _ in range(1)])
    charges = ComputeCharges(cfg, seed=4)
    plan = np.array([charges.charge("planning", 9.0) for _ in range(40000)])
    look = np.array([charges.charge("perception", 9.0) for _ in range(40000)])
    assert np.median(plan) == pytest.approx(cfg.jitter_planning_s[0], rel=0.03)
    assert np.quantile(plan, 0.95) == pytest.approx(cfg.jitter_planning_s[1], rel=0.04)
    assert np.median(look) == pytest.approx(cfg.jitter_perception_s[0], rel=0.03)
    assert np.quantile(look, 0.95) == pytest.approx(cfg.jitter_perception_s[1], rel=0.04)
    assert plan[0] == draws[0]  # the same seed draws the same charges
    other = ComputeCharges(replace(cfg, jitter_seed=1), seed=4).charge("planning", 9.0)
    assert other != plan[0]  # another jitter seed, another order of events for the same scene


def test_a_jitter_distribution_must_be_a_median_below_its_95th_percentile():
    with pytest.raises(ValueError, match="jitter_planning_s"):
        ExecutionConfig(compute_charge="jitter", jitter_planning_s=(0.05, 0.02))
    with pytest.raises(ValueError, match="compute_charge"):
        ExecutionConfig(compute_charge="random")
