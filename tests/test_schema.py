"""Schemathesis against a live server: no input it can make gets a 500, and every answer's
status, content type and body are those the OpenAPI document declares."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from bench.api import ServerProcess

OP, RE = "operator-token-for-schema", "researcher-token-for-schema"
CHECKS = "not_a_server_error,response_schema_conformance,status_code_conformance,content_type_conformance"


@pytest.mark.slow
def test_no_generated_request_breaks_the_api_or_its_document(tmp_path, calibration_file):
    exe = shutil.which("schemathesis") or str(Path(sys.executable).parent / "schemathesis")
    server = ServerProcess(tmp_path, calibration_file, OP, RE).start()
    try:
        server.call("POST", "/api/estop")  # the queue pauses: the trials it makes are stored, none runs
        server.call("POST", "/api/estop/reset")
        out = subprocess.run(
            [exe, "run", f"http://127.0.0.1:{server.port}/openapi.json", "--checks", CHECKS,
             "--header", f"Authorization: Bearer {OP}", "--max-examples", "10",
             "--phases", "examples,coverage,fuzzing", "--workers", "1", "--max-time", "30",
             "--seed", "1", "--no-color"],
            capture_output=True, text=True, timeout=300, cwd=tmp_path,
        )  # fmt: skip
        # Lines cut to 300 characters: a fuzzed URL can fill the whole message and hide the failure.
        report = "\n".join(line[:300] for line in out.stdout.splitlines())
        assert out.returncode == 0, report[-8000:]
        assert " passed" in out.stdout
    finally:
        server.stop()


def test_the_pages_failure_modes_are_the_ones_the_api_takes():
    """The trials table offers a person the paper's nine failure modes to label a trial with: the
    same nine, in the same order, as ``POST /api/trials/{id}/labels`` takes."""
    import re
    from pathlib import Path

    from autonomy.harness.labelling import FAILURE_MODES

    page = (Path(__file__).resolve().parents[1] / "web" / "app.js").read_text()
    block = re.search(r"const FAILURE_MODES = \[(.*?)\];", page, re.S)
    assert block is not None
    assert tuple(re.findall(r'"([a-z_]+)"', block.group(1))) == FAILURE_MODES
