"""An experiment's trials on Ray: each a task with its seed and full config, on this machine (Ray
started in-process) or on a cluster (``--address``). Workers need no database and no shared disk:
the calibration goes with each task, and the result and its recording come back to the driver,
which keeps each as it arrives. A worker that dies has its task run again by Ray (``max_retries``);
a trial comes back, and is kept, once. Ctrl-C cancels what has not finished and keeps what has.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path

RETRIES = 3  # a task whose worker dies (killed, out of memory) is run again this many times


def trial_task(spec_args: tuple, calibration: str, record: bool) -> tuple[object, bytes | None]:  # type: ignore[type-arg]
    """One trial where Ray runs it: the calibration file's text in, the result (or the crash, as
    ``server.cli.trials._run_one`` gives it) and the recording's bytes out."""
    from server.cli.trials import _run_one

    with tempfile.TemporaryDirectory(prefix="debride-ray-") as tmp:
        calib = Path(tmp) / "calibration.json"
        calib.write_text(calibration)
        recording = Path(tmp) / "trial.mcap" if record else None
        result = _run_one((spec_args, str(calib), None if recording is None else str(recording)))
        data = recording.read_bytes() if recording is not None and recording.exists() else None
    return result, data


def warm() -> None:
    """A Ray worker's start: the modules a trial runs, imported before the first trial comes."""
    import autonomy.harness.trial  # noqa: F401
    import server.cli.trials  # noqa: F401
    import server.recording  # noqa: F401


def run_on_ray(
    jobs: list[tuple],  # type: ignore[type-arg]
    arrived: Callable[[int, object, str | None], None],
    address: str | None = None,
    cpus: int | None = None,
    task: Callable[..., tuple[object, bytes | None]] = trial_task,
) -> None:
    """Run ``jobs`` (as ``server.cli.trials._run_all`` takes them) as Ray tasks; as each comes
    back, its recording is written where the job names one and ``arrived(k, result, recording)``
    is told (job k). A Ctrl-C cancels the tasks not yet back and is raised again."""
    import ray

    # Each worker imports the trial's code as it starts (Ray starts them with the driver), not
    # when its first trial arrives.
    env = {"worker_process_setup_hook": "server.cli.ray_engine.warm"}
    if address is None:
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False, configure_logging=False, runtime_env=env)
    else:
        ray.init(address=address, log_to_driver=False, configure_logging=False, runtime_env=env)
    try:
        remote = ray.remote(num_cpus=1, max_retries=RETRIES)(task)
        calibrations: dict[str, str] = {}
        refs = {}
        for k, (spec_args, calib_path, recording) in enumerate(jobs):
            text = calibrations.setdefault(calib_path, Path(calib_path).read_text())
            refs[remote.remote(spec_args, text, recording is not None)] = k
        pending = list(refs)
        try:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                k = refs[done[0]]
                try:
                    result, data = ray.get(done[0])
                except Exception as e:  # noqa: BLE001 - its retries spent (or Ray's own error): a crash
                    from autonomy.harness.trial import TrialSpec

                    result, data = (TrialSpec(*jobs[k][0]), f"{type(e).__name__}: {e}"), None
                recording = jobs[k][2]
                if recording is not None and data is not None:
                    Path(recording).parent.mkdir(parents=True, exist_ok=True)
                    Path(recording).write_bytes(data)
                arrived(k, result, recording if data is not None else None)
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
    finally:
        ray.shutdown()
