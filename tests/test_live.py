"""A trial followed live: the pacer holds sim time to the wall clock, the feed shows belief
beside truth, and watching changes nothing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from autonomy.harness.live import RESYNC_S, Pacer, shrink


class FakeWall:
    """A wall clock that moves only when slept on (or told to), so pacing is tested exactly."""

    def __init__(self) -> None:
        self.t = 100.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.slept.append(s)
        self.t += s


def test_the_pacer_holds_sim_time_to_a_multiple_of_the_wall_clock():
    wall = FakeWall()
    pace = Pacer(2.0, wall, wall.sleep)
    for t in np.arange(0.0, 3.0 + 1e-9, 0.1):
        pace(float(t))
    assert wall.t - 100.0 == pytest.approx(1.5)  # 3 s of sim at twice real time
    wall.t += 10.0  # a person took ten seconds over a decision
    pace(3.1)
    assert wall.slept[-1] == pytest.approx(0.05)  # no race to catch up...
    pace(3.2)
    assert wall.slept[-1] == pytest.approx(0.05)  # ...the pace is taken up from there
    with pytest.raises(ValueError, match="positive"):
        Pacer(0.0)


def test_a_late_pacer_resyncs_only_beyond_its_slack():
    wall = FakeWall()
    pace = Pacer(1.0, wall, wall.sleep)
    pace(0.0)
    wall.t += RESYNC_S / 2  # a little late: caught up at the next tick
    pace(0.1)
    pace(0.2)
    assert wall.slept == [pytest.approx(0.2 - RESYNC_S / 2)]


def test_the_world_calls_its_watcher_as_time_passes_even_when_nothing_moves():
    from autonomy.config import SimConfig
    from autonomy.sim.world import SimWorld

    world = SimWorld(SimConfig(), seed=2)
    seen: list[float] = []
    world.watch(seen.append, 0.1)
    world.advance(1.0)  # still arms: skipped ahead, but the watcher sees every tenth of a second
    world.arms["left"].follow((world.truth.motor_joints("left") + 0.05)[None])
    world.advance(0.5)
    gaps = np.diff(seen)
    assert len(seen) >= 15 and np.all(gaps > 0.1 - 1e-9) and np.all(gaps < 0.1 + world.config.servo.step_s + 1e-9)
    with pytest.raises(ValueError, match="positive"):
        world.watch(seen.append, 0.0)


@pytest.mark.slow
def test_a_watched_trial_shows_belief_beside_truth_and_runs_exactly_as_an_unwatched_one(calibrated_rig):
    from autonomy.harness.trial import TrialSpec, run_trial

    spec = TrialSpec(2, 2, 3, "fast", ("execution.compute_charge=fixed",))
    plain = run_trial(spec, calibrated_rig)
    snaps: list = []
    watched = run_trial(spec, calibrated_rig, live=snaps.append)
    a, b = _sim_only(watched.events), _sim_only(plain.events)
    assert [type(e) for e in a] == [type(e) for e in b]  # watching changed nothing...
    for x, y in zip(a, b):
        nums = [(u, v) for u, v in zip(x, y) if isinstance(u, float)]
        assert [u for u in x if not isinstance(u, float)] == [v for v in y if not isinstance(v, float)]
        assert [u for u, _ in nums] == pytest.approx(
            [v for _, v in nums], rel=1e-9, abs=1e-12, nan_ok=True
        )  # float sums
    assert watched.sim_seconds == pytest.approx(plain.sim_seconds, rel=1e-9)
    from autonomy.harness.snapshots import Snapshot, StaticScene

    assert isinstance(snaps[0], StaticScene) and snaps[0].arms == ("left", "right")
    poses = snaps[1:]
    assert len(poses) >= 10 and all(isinstance(s, Snapshot) for s in poses)
    assert any(s.images is not None for s in poses) and any(s.arms["left"].plan is not None for s in poses)
    gaps = []
    for s in poses:
        for arm in ("left", "right"):
            est, true = np.asarray(s.arms[arm].est), np.asarray(s.arms[arm].true)
            assert est.shape == true.shape == (4, 2, 3)
            gaps.append(float(np.linalg.norm(est[1, 1] - true[1, 1])))  # jaw origins
    # Belief beside truth: the estimated jaws within a few millimetres of the true ones all along
    # (raw kinematics is off by about 13 mm), so the ghost is not the belief drawn twice.
    assert 0.0 < max(gaps) < 0.006
    assert {len(s.fragments_true) for s in poses} == {2}
    removed = {f.id for f in poses[-1].fragments_true if f.status == "receptacle"}
    assert len(removed) == watched.fragments_removed


def _sim_only(events: list) -> list:
    """Events as flat tuples, without what the computer measured (compute times vary by run)."""
    import dataclasses

    def flat(v):
        if isinstance(v, (tuple, list)):
            return tuple(x for item in v for x in flat(item))
        return (float(v),) if isinstance(v, (int, float, np.floating)) and not isinstance(v, bool) else (v,)

    return [
        tuple(x for f in dataclasses.fields(e) if f.name != "compute_s" for x in flat(getattr(e, f.name)))
        for e in events
    ]


@pytest.mark.parametrize("shape", [(960, 1280, 3), (720, 1280, 3), (480, 640, 3), (600, 900, 3)])
def test_a_snapshots_image_is_shrunk_as_opencvs_area_filter_shrinks_it(shape):
    rng = np.random.default_rng(3)
    image = rng.integers(0, 256, shape, dtype=np.uint8)
    width = 320
    ours = shrink(image, width)
    theirs = cv2.resize(image, (width, int(round(shape[0] * width / shape[1]))), interpolation=cv2.INTER_AREA)
    assert ours.shape == theirs.shape
    assert np.abs(ours.astype(int) - theirs).max() <= 1  # rounding of the halvings, no more
