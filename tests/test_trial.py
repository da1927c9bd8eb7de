"""Trials end to end, failure labelling against the sim's truth, the motion bound, Table I."""

import csv
import io
import json
from dataclasses import replace

import numpy as np
import pytest

from autonomy.events import DetectionsReviewed, FragmentAllocated, JawsCommanded, PickupChecked
from autonomy.harness.labelling import FAILURE_MODES, TruthLabeller
from autonomy.harness.lower_bound import motion_lower_bound
from autonomy.harness.report import aggregate, format_table1, table1, table1_csv
from autonomy.harness.rig_calibration import KNOWN_RIGS
from autonomy.harness.trial import TrialSpec, park, run_trial

RIG_2014 = KNOWN_RIGS / "sim-stereo-2014-1280x960.json"  # the default rig's calibration, as a paper trial makes it

METRIC_KEYS = {
    "seed", "profile", "arms", "fragments_total", "fragments_removed", "sim_seconds", "per_fragment_s",
    "breakdown", "replans_per_fragment", "failures", "collisions", "min_clearance_m", "motion_lower_bound_s",
}  # fmt: skip


def fixed(spec: TrialSpec):
    """The spec's config with constant compute charges, for exact replay."""
    cfg = spec.config()
    return replace(cfg, execution=replace(cfg.execution, compute_charge="fixed"))


@pytest.mark.slow
def test_a_two_arm_trial_clears_the_surface_with_no_collision(calibrated_rig):
    spec = TrialSpec(arms=2, fragments=4, seed=3, profile="fast")
    r = run_trial(spec, calibrated_rig, config=fixed(spec))
    m = r.metrics()
    assert METRIC_KEYS <= set(m) and set(m["failures"]) == set(FAILURE_MODES)
    assert m["fragments_removed"] == 4 and m["stop_reason"] == "clear"
    assert m["collisions"] == 0 and m["min_clearance_m"] > 0
    assert sum(m["breakdown"].values()) == pytest.approx(1.0, abs=1e-4)
    # Each arm's time is split without gaps or overlaps into the four kinds.
    for acc in r.summary.accounts.values():
        assert acc.perception + acc.planning + acc.movement + acc.waiting == pytest.approx(r.sim_seconds, abs=1e-6)
    # Both arms worked, each its own side first (greedy allocation).
    firsts = {}
    for e in r.events:
        if isinstance(e, FragmentAllocated):
            firsts.setdefault(e.arm, e.x)
    assert firsts["left"] < firsts["right"]
    assert 0 < m["motion_lower_bound_s"] < m["sim_seconds"]
    json.dumps(m)  # plain JSON


def _replayable(events):
    """The events as text, less the planner's measured compute (reported, never charged)."""
    from autonomy.events import PlanComputed

    return [repr(replace(e, compute_s=0.0) if isinstance(e, PlanComputed) else e) for e in events]


# A 6 mm slip: one the estimator must notice (a 4 mm one at 4 s is now taken up by the looks as the
# arms go, with no doubt raised, since a still arm looks at once)
_FAULTS = ("faults.frame_drop_rate=0.2", "faults.cable_slip_m=0.006", "faults.cable_slip_at_s=4")
REPLAYED = {
    "fast-one-arm": TrialSpec(arms=1, fragments=2, seed=5, profile="fast"),
    "fast-two-arms-faults": TrialSpec(2, 3, 3, "fast", (*_FAULTS, "faults.fragment_push_rate=0.3")),
    "paper-two-arms": TrialSpec(arms=2, fragments=2, seed=2, profile="paper"),
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(REPLAYED))
def test_same_seed_and_fixed_compute_charges_give_the_same_trial(calibrated_rig, name):
    """One- and two-arm trials of both profiles (one under faults), each run twice with another
    trial in between: the same metrics to the last digit, and the same events in the same order."""
    spec = REPLAYED[name]
    between = TrialSpec(arms=1, fragments=1, seed=9, profile="fast")  # nothing one trial leaves may change the next
    first = run_trial(spec, calibrated_rig, config=fixed(spec))
    run_trial(between, calibrated_rig, config=fixed(between))
    again = run_trial(spec, calibrated_rig, config=fixed(spec))
    a, b = first.metrics(), again.metrics()
    a.pop("wall_seconds"), b.pop("wall_seconds")
    assert a == b and a["fragments_removed"] >= 1
    assert _replayable(first.events) == _replayable(again.events)
    if spec.overrides:
        assert sum(a["fault_labels"].values()) >= 1  # the faults were met


@pytest.mark.slow
def test_jittered_compute_replays_exactly_and_another_jitter_seed_orders_the_events_anew(calibrated_rig):
    """``compute_charge=jitter`` with camera latency jitter: the same seeds give the same trial
    to the last digit; another ``jitter_seed`` gives the same scene other timings."""
    jitter = ("execution.compute_charge=jitter", "sim.camera.latency_jitter_s=0.01")
    specs = [TrialSpec(2, 2, 3, "fast", jitter), TrialSpec(2, 2, 3, "fast", (*jitter, "execution.jitter_seed=1"))]
    runs = [run_trial(spec, calibrated_rig) for spec in (*specs, specs[0])]
    a, other, again = (r.metrics() for r in runs)
    for m in (a, other, again):
        m.pop("wall_seconds"), m.pop("overrides")
    assert a == again and _replayable(runs[0].events) == _replayable(runs[2].events)
    assert a["sim_seconds"] != other["sim_seconds"] and a["fragments_removed"] == other["fragments_removed"] == 2


def test_the_motion_bound_shares_fragments_and_two_arms_need_less(make_world):
    from conftest import rect

    from autonomy.config import ExecutionConfig
    from autonomy.scene import Fragment

    frags = [Fragment(i, rect(0.01, 0.008), 0.004, x, 0.03, 0.3) for i, x in enumerate((-0.04, -0.02, 0.02, 0.04))]
    world = make_world(frags)
    one = motion_lower_bound(world, ("left",), ExecutionConfig())
    two = motion_lower_bound(world, ("left", "right"), ExecutionConfig())
    assert 0 < two < one
    # Two symmetric halves: each arm does two fragments, so about half the one-arm time.
    assert two == pytest.approx(one / 2, rel=0.35)


def test_the_labeller_reads_the_truth_for_false_detections_misses_and_empty_grasps(make_world):
    from conftest import rect

    from autonomy.scene import Fragment

    world = make_world([Fragment(0, rect(0.01, 0.008), 0.004, 0.0, 0.03, 0.3)])
    lab = TruthLabeller(world)
    lab.emit(DetectionsReviewed(1.0, "left", (), "approve", "auto"))  # the fragment, in plain view, missed
    lab.emit(DetectionsReviewed(2.0, "left", (), "approve", "auto"))  # counted once per fragment
    lab.emit(FragmentAllocated(3.0, "left", 0, 0.0005, 0.0305))  # the real one
    lab.emit(FragmentAllocated(4.0, "left", 1, -0.05, 0.05))  # nothing there
    lab.emit(JawsCommanded(5.0, "left", True, "close"))
    lab.emit(PickupChecked(6.0, "left", True, 0.9))  # closed on nothing, but the check says held
    modes = [f.mode for f in lab.finish()]
    assert modes == ["fragment_false_negative", "fragment_false_positive", "grasp_failure", "pickup_false_positive"]


def test_table1_averages_as_the_paper_does():
    def trial(arms, seconds, removed, plans, share_wait, grasp_failures):
        return {
            "seed": 0, "profile": "paper", "arms": arms, "overrides": [], "fragments_total": 6,
            "fragments_removed": removed, "sim_seconds": seconds, "per_fragment_s": seconds / removed,
            "breakdown": {"perception": 0.1, "planning": 0.1, "movement": 0.8 - share_wait, "waiting": share_wait},
            "compute_share": 0.01, "replans_per_fragment": plans,
            "failures": {k: (grasp_failures if k == "grasp_failure" else 0) for k in FAILURE_MODES},
            "collisions": 0, "min_clearance_m": 0.001, "motion_lower_bound_s": seconds / 2,
        }  # fmt: skip

    g = aggregate([trial(2, 100.0, 5, 10.0, 0.1, 1), trial(2, 300.0, 6, 12.0, 0.3, 0)])
    assert g["per_fragment_s"] == pytest.approx(400.0 / 11)  # total time over fragments removed
    assert g["waiting"] == pytest.approx(100 * (0.1 * 100 + 0.3 * 300) / 400)  # weighted by time
    assert g["replans_per_fragment"] == pytest.approx((10 * 5 + 12 * 6) / 11)
    assert g["failures"]["grasp_failure"] == pytest.approx(100 / 12)
    groups = table1([trial(1, 600.0, 6, 11.0, 0.0, 0), trial(2, 400.0, 6, 10.0, 0.1, 0)])
    text = format_table1(groups)
    assert "two arms over one arm, paper: 1.50x" in text and "91.8" in text and "60.3" in text
    # The tidy CSV is the same object: one row per group and figure, shares and rates as fractions.
    rows = list(csv.DictReader(io.StringIO(table1_csv({"paper, two arms [x=1, y=2]": g}))))
    value = {r["figure"]: float(r["value"]) for r in rows}
    assert {(r["group"], r["profile"], r["arms"], r["overrides"]) for r in rows} == {
        ("paper, two arms [x=1, y=2]", "paper", "2", "x=1;y=2")
    }
    assert value["per_fragment_s"] == pytest.approx(g["per_fragment_s"])
    assert value["share_waiting"] == pytest.approx(g["waiting"] / 100) and value["grasp_failure_rate"] == pytest.approx(
        1 / 12
    )
    assert (
        value["replans_per_fragment"] == pytest.approx(g["replans_per_fragment"]) and value["fragments_removed"] == 11
    )


def test_a_fragment_a_tool_hides_from_a_camera_is_no_false_negative(make_world):
    from conftest import rect

    from autonomy.harness.labelling import OCCLUDED_M
    from autonomy.kinematics import capsules, reach_grasp
    from autonomy.planning.collision import segment_segment
    from autonomy.scene import Fragment

    frag = Fragment(0, rect(0.01, 0.008), 0.004, 0.03, 0.03, 0.3)
    world = make_world([frag])
    top = np.array([0.03, 0.03, 0.004])
    cams = [world.truth.rig.left.centre, world.truth.rig.right.centre]
    drv = world.arms["right"]

    def blocks(q):
        caps = capsules(
            drv.T_world_rcm, q, "right", world.truth.grasp("right")
        )  # nominal mount: close enough to search
        return any(
            segment_segment(np.asarray(o)[None], top[None], c.a[None], c.b[None])[0][0] < c.radius * 0.5
            for o in cams
            for c in caps
        )

    # Some pose of the right arm whose shaft (not its jaws) lies on a sight line to the fragment.
    found = None
    for x in np.linspace(-0.03, 0.09, 25):
        for y in np.linspace(-0.01, 0.08, 19):
            if np.hypot(x - 0.03, y - 0.03) <= OCCLUDED_M + 0.02:  # beyond the jaw rule, whatever the arm error
                continue
            r = reach_grasp("right", drv.T_world_rcm, x, y, np.pi / 2, 0.03, drv.joints())
            if r is not None and blocks(r[1]):
                found = r[1]
                break
        if found is not None:
            break
    assert found is not None
    drv.move(found)
    world.clock.wait_until_still()
    lab = TruthLabeller(world)
    (fs,) = world.truth.fragments()
    jaws = world.truth.T_world_gripper("right")[:2, 3]
    assert lab._hidden(fs) and np.linalg.norm(jaws - top[:2]) > OCCLUDED_M  # the sight line, not the jaw rule
    lab.emit(DetectionsReviewed(1.0, "left", (), "approve", "auto"))
    assert lab.finish() == []  # hidden: the frame could not show it
    park(world, "right")
    lab.emit(DetectionsReviewed(2.0, "left", (), "approve", "auto"))
    assert [f.mode for f in lab.finish()] == ["fragment_false_negative"]  # in plain view: missed


@pytest.mark.slow
@pytest.mark.parametrize("charge", ["fixed", "measured"])
def test_the_arms_do_not_meet_where_half_of_a_two_arm_plan_ran_alone(charge):
    """Issue 24's regression: fast, two arms, six fragments, seed 1, with the calibration a paper
    trial makes on first use (shipped for the default rig, made by ``load_or_calibrate(path, profile('paper'))``).
    The left arm's half of a plan for both arms was dropped (it wound by the surface) and the
    right arm ran its half alone into the left wrist, 3.8 mm deep; a lone half is now planned
    again around the standing arm."""

    from autonomy.config import SimConfig
    from autonomy.perception.calibration import StereoCalibration

    sim = SimConfig()
    path = RIG_2014
    calib = StereoCalibration.load(path, f"sim-stereo-{sim.rig.seed}", (sim.camera.width, sim.camera.height))
    spec = TrialSpec(
        2, 6, 1, "fast", (f"execution.compute_charge={charge}", "safety.monitor=false")
    )  # the planner alone
    r = run_trial(spec, calib)
    assert [c for c in r.contacts if c["kind"] in ("arm", "receptacle")] == [] and r.fragments_removed == 6


def test_two_arms_keep_apart_on_the_seed_the_suite_calibration_met_them(calibrated_rig):
    """The same mechanism with the suite's own small calibration: fast, two arms, two fragments,
    seed 3 met arm on arm, 5.3 mm deep, before lone halves were planned again."""
    spec = TrialSpec(2, 2, 3, "fast", ("execution.compute_charge=fixed", "safety.monitor=false"))  # the planner alone
    r = run_trial(spec, calibrated_rig)
    assert [c for c in r.contacts if c["kind"] in ("arm", "receptacle")] == [] and r.fragments_removed == 2


@pytest.mark.slow
def test_jaws_that_close_into_the_other_arm_are_halted_by_the_monitor():
    """Found by the 1,000-trial safety campaign: paper, two arms, packed, seed 10. The left jaws
    closed on a fragment into the right jaws, 0.23 mm deep, while the monitor halted the left
    arm at every tick in vain (a halt stopped only opening jaws); jaws that close into the other
    arm now stop too."""

    from autonomy.config import SimConfig
    from autonomy.perception.calibration import StereoCalibration

    sim = SimConfig()
    path = RIG_2014
    calib = StereoCalibration.load(path, f"sim-stereo-{sim.rig.seed}", (sim.camera.width, sim.camera.height))
    r = run_trial(TrialSpec(2, 2, 10, "paper", ("sim.scene.layout=packed", "execution.compute_charge=fixed")), calib)
    assert [c for c in r.contacts if c["kind"] == "arm"] == [] and r.min_clearances["arm"] > 0
    assert any(type(e).__name__ == "SafetyTripped" and e.kind == "arm" for e in r.events)  # it was the monitor


def test_the_planned_bound_is_the_best_split_and_order_and_a_planned_trial_reports_it(calibrated_rig):
    """The planned bound against brute force: every assignment of the fragments to the arms and
    every order of each share, timed with the bound's own table; with any split it is at most
    the non-crossing one; a trial with ``execution.allocation=planned`` reports that bound."""
    import itertools

    from autonomy.harness.lower_bound import _cycles, planned_lower_bound
    from autonomy.kinematics import ARMS
    from autonomy.sim.world import SimWorld

    spec = TrialSpec(2, 4, 7, "fast", ("execution.allocation=planned", "execution.compute_charge=fixed"))
    cfg = spec.config()
    world = SimWorld(cfg.sim, seed=spec.seed, faults=cfg.faults)
    frags, cost, home_s = _cycles(world, ARMS, cfg.execution)

    def share(arm, order):
        if not order:
            return home_s[(arm, -1)]
        t, prev = 0.0, -1
        for k in order:
            t, prev = t + cost[(arm, prev, k)], k
        return t + home_s[(arm, prev)]

    brute = min(
        max(
            min(share("left", p) for p in itertools.permutations(a)),
            min(share("right", p) for p in itertools.permutations(b)),
        )
        for side in itertools.product((0, 1), repeat=len(frags))
        for a, b in [(tuple(k for k, s in zip(frags, side) if s == 0), tuple(k for k, s in zip(frags, side) if s == 1))]
    )
    anyway = planned_lower_bound(world, ARMS, cfg.execution, crossing=True)
    assert anyway == pytest.approx(brute, abs=1e-9)
    uncrossed = planned_lower_bound(world, ARMS, cfg.execution)
    assert anyway <= uncrossed + 1e-12
    m = run_trial(spec, calibrated_rig).metrics()
    assert m["motion_lower_bound_s"] == pytest.approx(uncrossed, abs=1e-4)
    assert m["fragments_removed"] == 4 and m["collisions"] == 0


@pytest.mark.slow
def test_a_trial_among_healthy_tissue_takes_only_the_diseased_fragments(calibrated_rig):
    """Three healthy fragments among four diseased ones: the arms take the four (counted as the
    trial's fragments) and leave the three where they lay; a healthy fragment moved by hand
    counts as taken, the worst outcome."""
    from autonomy.harness.trial import tissue_outcomes
    from autonomy.sim.world import SimWorld

    spec = TrialSpec(2, 4, 3, "fast", ("sim.scene.healthy=3",))
    r = run_trial(spec, calibrated_rig, config=fixed(spec))
    m = r.metrics()
    assert m["fragments_total"] == m["fragments_removed"] == 4 and m["stop_reason"] == "clear"
    assert m["tissue"] == {"healthy_total": 3, "healthy_removed": 0, "diseased_left": 0} and m["collisions"] == 0
    allocated = [e for e in r.events if isinstance(e, FragmentAllocated)]
    healthy = [f for f in SimWorld(spec.config().sim, seed=3).scene.fragments if f.tissue == "healthy"]
    assert all(min(np.hypot(e.x - f.x, e.y - f.y) for f in healthy) > 0.004 for e in allocated)
    world = SimWorld(spec.config().sim, seed=3)
    fs = next(fs for fs in world.truth.fragments() if fs.fragment.tissue == "healthy")
    fs.T_world_fragment = fs.T_world_fragment.copy()
    fs.T_world_fragment[0, 3] += 0.002
    assert tissue_outcomes(world) == {"healthy_total": 3, "healthy_removed": 1, "diseased_left": 4}
