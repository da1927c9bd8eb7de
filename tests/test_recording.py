"""Every trial recorded: an MCAP with Foxglove's schemas that any MCAP reader opens, holding what
the trial did (its events, the arms where the sim's truth had them), and readable after a crash."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from autonomy.harness.trial import TrialSpec, run_trial
from autonomy.kinematics import ARMS, capsules
from server.recording import CHANNELS, TrialRecorder

ROOT = Path(__file__).resolve().parent.parent
SCHEMAS = {
    "/camera/left": "foxglove.CompressedImage",
    "/camera/right": "foxglove.CompressedImage",
    "/tf": "foxglove.FrameTransforms",
    "/scene/static": "foxglove.SceneUpdate",
    "/scene/arms": "foxglove.SceneUpdate",
    "/scene/plans": "foxglove.SceneUpdate",
    "/scene/fragments": "foxglove.SceneUpdate",
    "/stereo_points": "foxglove.PointCloud",
    "/events": "foxglove.Log",
    "/questions": "foxglove.Log",
    "/debride/view": "debride.View",
}
SPEC = TrialSpec(2, 2, 4, "fast", ("execution.compute_charge=fixed",))


def _read(path):
    """The channels' schema names, and every Foxglove (protobuf) message decoded."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        foxglove = [t for t in topics if t != "/debride/view"]
        return topics, [(ch.topic, m.log_time, p) for _, ch, m, p in reader.iter_decoded_messages(topics=foxglove)]


def test_a_recording_holds_the_trials_events_and_its_arms_where_the_truth_had_them(calibrated_rig, tmp_path):
    truth = {}  # trial time -> each arm's true jaw base [m], read off the sim at every servo tick

    def tap(world, t):
        truth[round(t, 6)] = {
            a: np.asarray(capsules(world.truth.T_world_rcm(a), world.truth.joints(a), a, world.truth.grasp(a))[2].a)
            for a in ARMS
        }

    rec = TrialRecorder(tmp_path / "t.mcap", image_hz=2.0)
    result = run_trial(SPEC, calibrated_rig, recorder=rec, tap=tap)
    rec.close()
    topics, messages = _read(tmp_path / "t.mcap")
    assert topics == SCHEMAS and set(CHANNELS) == set(SCHEMAS)
    logs = [p for topic, _, p in messages if topic == "/events"]
    assert [m.message.split(" ", 1)[0] for m in logs] == [type(e).__name__ for e in result.events]
    checked = 0
    for topic, t_ns, p in messages:
        if topic != "/tf":
            continue
        frames = {tf.child_frame_id: tf for tf in p.transforms}
        assert set(frames) == {f"{a}_{w}" for a in ARMS for w in ("true", "believed")}
        when = round(t_ns / 1e9, 6)
        if when in truth:
            for a in ARMS:
                v = frames[f"{a}_true"].translation
                assert np.allclose([v.x, v.y, v.z], truth[when][a], atol=1e-9)
            checked += 1
    sim = result.metrics()["sim_seconds"]
    assert checked >= 0.8 * 5.0 * sim  # most of the 5 Hz poses fell on a servo tick the tap saw
    images = sum(topic == "/camera/left" for topic, _, _ in messages)
    assert 1 <= images <= 2.0 * sim + 2
    # Recording changes nothing of the trial: the same metrics, to the last digit, without it.
    again = run_trial(SPEC, calibrated_rig).metrics()
    assert {k: v for k, v in again.items() if k != "wall_seconds"} == {
        k: v for k, v in result.metrics().items() if k != "wall_seconds"
    }


def test_a_stored_trial_names_its_recording_and_it_holds_every_stored_event(calibrated_rig, tmp_path):
    from sqlalchemy import func, select

    from server.db import open_db
    from server.models import EventRow, Trial
    from server.store import run_and_store

    _, factory = open_db(tmp_path / "db.sqlite")
    tid, _ = run_and_store(factory, SPEC, calibrated_rig, origin="cli")
    with factory() as s:
        trial = s.get(Trial, tid)
        stored = s.scalar(select(func.count()).select_from(EventRow).where(EventRow.trial_id == tid))
    assert trial.recording == f"recordings/trial-{tid}.mcap"
    _, messages = _read(tmp_path / trial.recording)
    assert sum(topic == "/events" for topic, _, _ in messages) == stored > 0


CHILD = """
import sys, time
from autonomy.harness.trial import TrialSpec, run_trial
from autonomy.perception.calibration import StereoCalibration
from server.recording import TrialRecorder
rec = TrialRecorder(sys.argv[2], flush_s=0.5)
last = [0.0]
def tap(world, t):
    if t - last[0] >= 0.5:
        last[0] = t
        print(f"t={t:.3f}", flush=True)
run_trial(TrialSpec(2, 4, 5, "fast", ()), StereoCalibration.load(sys.argv[1]), recorder=rec, tap=tap, pace=2.0)
"""


@pytest.mark.slow
def test_a_trial_killed_mid_way_leaves_a_recording_readable_up_to_its_last_second(calibration_file, tmp_path):
    """SIGKILL while a trial at 2x pace is recorded: what was written up to about a wall second
    before is read back by a plain MCAP stream reader (no summary, no footer)."""
    path = tmp_path / "killed.mcap"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(calibration_file), str(path)], stdout=subprocess.PIPE, text=True, env=env
    )
    t_seen = 0.0
    try:
        for line in child.stdout:  # type: ignore[union-attr]
            t_seen = float(line.strip()[2:])
            if t_seen >= 6.0:
                break
        child.send_signal(signal.SIGKILL)
    finally:
        child.wait(timeout=30)
    assert t_seen >= 6.0, "the trial ended or failed before it could be killed"
    last = 0.0
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, skip_magic=False).records:
                if type(record).__name__ == "Message":
                    last = max(last, record.log_time / 1e9)
        except Exception:  # noqa: BLE001 - the file ends mid-record where the process died
            pass
    # Flushed every half wall second at 2x pace: at most about a wall second (2 trial s) lost.
    assert last >= t_seen - 2.5, (last, t_seen)
    assert last > 0


def test_a_recording_that_fails_stops_itself_and_never_the_trial(calibrated_rig, tmp_path, capsys):
    """A write that fails (a full disk) ends the recording with its reason; the trial runs to
    the same end as without it."""
    rec = TrialRecorder(tmp_path / "f.mcap")

    class Full:
        def log(self, *_a, **_k):
            raise OSError("No space left on device")

    rec._events = Full()  # type: ignore[assignment]
    result = run_trial(SPEC, calibrated_rig, recorder=rec)
    assert rec.closed and "No space left" in (rec.error or "") and "recording" in capsys.readouterr().err
    plain = {k: v for k, v in run_trial(SPEC, calibrated_rig).metrics().items() if k != "wall_seconds"}
    assert {k: v for k, v in result.metrics().items() if k != "wall_seconds"} == plain


def test_a_gripper_frame_read_off_its_segments_is_the_frame_they_were_drawn_from():
    """Segments drawn from a known frame (jaws along x, opening along y) give back that frame:
    its origin, and its quaternion's rotation, to the closed form of a unit quaternion."""
    from autonomy.geometry import exp_so3
    from server.recording import gripper_pose

    rng = np.random.default_rng(1)
    for _ in range(100):
        R, b = exp_so3(rng.normal(size=3)), rng.normal(size=3)
        x, y, z = R[:, 0], R[:, 1], R[:, 2]
        seg = np.array(
            [
                [b - 0.1 * z, b - 0.01 * x],
                [b - 0.01 * x, b],
                [b, b + 0.01 * x + 0.002 * y],
                [b, b + 0.01 * x - 0.002 * y],
            ]
        )
        p, (qx, qy, qz, qw) = gripper_pose(seg)
        Rq = np.array([
            [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
            [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
            [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)],
        ])  # fmt: skip
        assert np.allclose(p, b) and np.allclose(Rq, R, atol=1e-9)


def test_a_replay_reads_a_recording_still_being_written_or_cut_short(calibrated_rig, tmp_path):
    """The replay reads what a recording holds so far: a file cut in half (no summary, a partial
    last record) gives the views before the cut, the same as the whole file's up to there."""
    from server.replay import Recording

    rec = TrialRecorder(tmp_path / "w.mcap", flush_s=0.3)  # flushed as the trial runs
    run_trial(SPEC, calibrated_rig, recorder=rec)
    rec.close()
    whole = Recording(tmp_path / "w.mcap")
    data = (tmp_path / "w.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(data[: len(data) // 2])
    cut = Recording(tmp_path / "cut.mcap")
    assert 0 < len(cut.views) < len(whole.views) and cut.static == whole.static
    assert cut.views == whole.views[: len(cut.views)] and cut.times == whole.times[: len(cut.times)]
    (tmp_path / "junk.mcap").write_bytes(b"not a recording")
    assert Recording(tmp_path / "junk.mcap").at(3.0)["arms_now"] == {}


def test_a_replay_gives_at_each_recorded_time_the_snapshot_the_recorder_was_handed(calibrated_rig, tmp_path):
    """What a view leaves out because it did not change (an arm's plan and step, a look's
    detections and points) the replay carries on: at each recorded time its snapshot holds the
    believed and true arms, plans, steps, detections and points of the snapshot recorded then."""
    from autonomy.harness.snapshots import Snapshot
    from server.replay import Recording

    handed = []
    rec = TrialRecorder(tmp_path / "r.mcap")
    live = rec.live

    def keep(msg):
        if isinstance(msg, Snapshot):
            handed.append(msg)
        live(msg)

    rec.live = keep  # type: ignore[method-assign]
    run_trial(SPEC, calibrated_rig, recorder=rec)
    rec.close()
    replay = Recording(tmp_path / "r.mcap")
    assert len(replay.views) == len(handed) > 20

    def near(a, b):
        return (a is None and b is None) or (a is not None and b is not None and np.allclose(a, b, atol=1e-5))

    changed = 0
    for s in handed:
        r = replay.snapshot_at(s.t)
        assert r.t == s.t
        for arm, a in s.arms.items():
            got = r.arms[arm]
            assert near(got.true, a.true) and near(got.est, a.est) and got.mode == a.mode
            assert near(got.plan, a.plan) and near(got.step, a.step), (s.t, arm)
        assert [d.centroid for d in r.detections] == [d.centroid for d in s.detections or ()]
        assert near(r.cloud, s.cloud)
        changed += any(a.plan is not None for a in s.arms.values())
    assert changed > 5  # plans were under way at many of the times compared
