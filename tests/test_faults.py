"""The fault campaign (bench/fault_campaign.py) at its quick size, for the faults that no other test makes: the
data disk full and read-only, and a run whose artifact disk fills up. (``kill -9`` of ``dualarm serve``:
tests/app/test_serve.py.)
The API-restart, worker-kill and PostgreSQL-restart phases are run at full size for docs/RELIABILITY.md; their
mechanisms have tests of their own (test_api's idempotency tests, test_worker, test_queue's sink outage)."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _can_mount_tmpfs(tmp_path: Path) -> str | None:
    """Why a small tmpfs cannot be made here, or None."""
    if os.geteuid() != 0 or not shutil.which("mount"):
        return "a small tmpfs needs root and mount"
    probe = tmp_path / "probe"
    probe.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(probe)], capture_output=True, text=True)
    if made.returncode != 0:
        return f"mount -t tmpfs failed: {made.stderr.strip()}"
    subprocess.run(["umount", str(probe)], check=True)
    return None


@pytest.mark.slow
def test_full_and_read_only_disks(tmp_path):
    why = _can_mount_tmpfs(tmp_path)
    if why:
        pytest.skip(why)
    out = tmp_path / "campaign.json"
    done = subprocess.run([sys.executable, "bench/fault_campaign.py", "--only", "disk", "--quick", "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    phases = json.loads(out.read_text())["phases"]

    disk = phases["disk"]["database_disk"]
    assert disk["before"] == {"201": 3}
    assert disk["full"] == {"503": 10}  # every write on a full disk: a 503 with the reason...
    assert any("disk is full" in d for d in disk["full_503_detail"])
    assert disk["reads_while_full"] == 200  # ...while reads go on
    assert disk["after_freeing"] == {"201": 2}
    assert disk["serve_on_read_only_exit_code"] == 2  # refuses to start, and says why and what to check
    assert "Read-only file system" in disk["serve_on_read_only_error"] and "DUALARM_DATA_DIR" in disk["serve_on_read_only_error"]
    assert disk["after_rw"] == {"201": 2}
    assert disk["runs_stored"] == disk["runs_acknowledged"] == 7 and disk["integrity_check"] == "ok"

    artifacts = phases["disk"]["artifact_disk"]
    assert artifacts["status"] == "failed" and "No space left on device" in artifacts["error"]
    assert artifacts["partial_files_left"] == []  # a failed checkpoint or model write removes what it wrote
    assert artifacts["health_after"] == 200
