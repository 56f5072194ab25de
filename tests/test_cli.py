import os
import subprocess
import sys
from pathlib import Path

DUALARM = str(Path(sys.executable).with_name("dualarm"))


def run(*args, data_dir):
    env = {**os.environ, "DUALARM_DATA_DIR": str(data_dir)}
    return subprocess.run([DUALARM, *args], capture_output=True, text=True, env=env, timeout=300)


def test_env_demo_inserts_and_writes_recordings(tmp_path):
    result = run("env-demo", "--action-space", "cartesian_impedance", "--clearance-mm", "0.5", "--episodes", "1", data_dir=tmp_path)
    assert result.returncode == 0, result.stderr
    assert "1/1 insertions succeeded" in result.stdout
    assert "inserted after" in result.stdout
    files = list((tmp_path / "episodes").glob("*.npz"))
    assert len(files) == 1 and files[0].stat().st_size > 0


def test_env_demo_reports_bad_input_clearly(tmp_path):
    result = run("env-demo", "--clearance-mm", "0", data_dir=tmp_path)
    assert result.returncode == 2
    assert "clearance_mm must be a number > 0 and <= 10 (got 0.0)" in result.stderr
    result = run("env-demo", "--action-space", "torque", data_dir=tmp_path)
    assert result.returncode == 2
    assert "action_space must be one of" in result.stderr and "'torque'" in result.stderr
