"""The Docker healthcheck: the status file the service rewrites every tick."""
import json
import os
import subprocess
import sys
import time

import pytest

from usvlink.health import check, write_status


def test_write_status_is_atomic_and_readable(tmp_path):
    p = tmp_path / "status.json"
    write_status(p, {"time_unix": 1.0, "state": "running", "vessels": {"usv0": {"mode": "GUIDED"}}})
    write_status(p, {"time_unix": 2.0, "state": "running", "vessels": {}})
    assert json.loads(p.read_text())["time_unix"] == 2.0
    assert [f.name for f in tmp_path.iterdir()] == ["status.json"]  # no temp files left behind


def test_write_status_refuses_nan_and_leaves_the_old_file(tmp_path):
    p = tmp_path / "status.json"
    write_status(p, {"time_unix": 1.0, "state": "running", "vessels": {}})
    with pytest.raises(ValueError):
        write_status(p, {"time_unix": float("nan"), "state": "x", "vessels": {}})
    assert json.loads(p.read_text())["time_unix"] == 1.0 and len(list(tmp_path.iterdir())) == 1


@pytest.mark.parametrize("content, now, healthy", [
    ({"time_unix": 100.0, "state": "running", "vessels": {}}, 104.0, True),
    ({"time_unix": 100.0, "state": "running", "vessels": {}}, 106.0, False),
    ({"time_unix": 100.0, "state": "failed", "vessels": {}}, 101.0, False),
    ({"time_unix": "100", "state": "running", "vessels": {}}, 101.0, False),
    ({"time_unix": 100.0, "vessels": {}}, 101.0, False),
    ({"time_unix": 100.0, "state": "running"}, 101.0, False),
    ([1, 2], 101.0, False),
])
def test_check(tmp_path, content, now, healthy):
    p = tmp_path / "s.json"
    p.write_text(json.dumps(content))
    assert (check(p, 5.0, now) is None) == healthy


def test_check_missing_and_garbage(tmp_path):
    assert "no status file" in check(tmp_path / "nope.json", 5, 0)
    (tmp_path / "g.json").write_bytes(b"\x00{garbage")
    assert "unreadable" in check(tmp_path / "g.json", 5, 0)


def test_module_exit_status_reads_the_env_path(tmp_path):
    p = tmp_path / "status.json"
    env = dict(os.environ, USVLINK_STATUS_FILE=str(p))
    cmd = [sys.executable, "-m", "usvlink.health", "--max-age-s", "5"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "no status file" in r.stderr
    write_status(p, {"time_unix": time.time(), "state": "running", "vessels": {}})
    assert subprocess.run(cmd, env=env, timeout=30).returncode == 0
    write_status(p, {"time_unix": time.time() - 60, "state": "running", "vessels": {}})
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=30)
    assert r.returncode == 1 and "stale" in r.stderr
