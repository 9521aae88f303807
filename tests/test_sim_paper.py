"""The paper's experiments as regression runs, and `usvlink sim` run as a user runs it."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from usvlink.config import load_scenario
from usvlink.simulate import run_scenario

from conftest import CONFIGS

PNGS = ("snapshots.png", "trajectories.png", "speeds.png", "slot_errors.png", "clearances.png")


@pytest.fixture(scope="module")
def obstacle_run():
    return run_scenario(load_scenario(CONFIGS / "paper-obstacles.yaml"))


def test_paper_obstacle_run_reaches_goal_at_613(obstacle_run):
    m = obstacle_run.metrics
    assert m["planner"] == "paper"
    assert abs(m["leader_at_goal_iteration"] - 613) <= 5     # Section 5.2, Figure 10f
    assert m["reached_goal"] and not m["stalled"]
    assert m["all_in_slot_iteration"] is not None
    # the followers went round the obstacles: F3 and F5 (the outer corners) were repelled, F4 not
    assert m["repelled_iterations"][2] > 0 and m["repelled_iterations"][4] > 0
    assert m["repelled_iterations"][3] == 0


def test_paper_no_obstacle_run_settles_within_120():
    m = run_scenario(load_scenario(CONFIGS / "paper-no-obstacles.yaml")).metrics
    assert m["all_in_slot_iteration"] is not None and m["all_in_slot_iteration"] <= 120   # Section 5.1
    assert m["reached_goal"] and m["contacts"] == 0
    assert all(v == 0 for v in m["repelled_iterations"])


def test_both_configs_say_planner_paper():
    for name in ("paper-obstacles.yaml", "paper-no-obstacles.yaml"):
        assert "planner: paper" in (CONFIGS / name).read_text()
        assert load_scenario(CONFIGS / name).planner == "paper"


def _sim(args, cwd):
    return subprocess.run([sys.executable, "-m", "usvlink.cli", "sim", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)


def test_cli_default_runs_the_embedded_obstacle_experiment(tmp_path):
    out = tmp_path / "paper"
    r = _sim(["--out", str(out)], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert abs(m["leader_at_goal_iteration"] - 613) <= 5
    # a short summary on stdout (metrics.json holds the rest), progress while plotting on stderr
    assert f"the leader reached the goal at iteration {m['leader_at_goal_iteration']}" in r.stdout
    assert f"contacts {m['contacts']}" in r.stdout and len(r.stdout.splitlines()) <= 4 and "{" not in r.stdout
    assert "plotting clearances.png (5/5)" in r.stderr
    for png in PNGS:
        assert (out / png).stat().st_size > 10_000
    lines = (out / "run.jsonl").read_text().splitlines()
    assert json.loads(lines[0])["kind"] == "header" and json.loads(lines[-1])["kind"] == "end"
    assert len(lines) == m["iterations"] + 3         # header, start, one per step, end
    assert "sim: iteration" in r.stderr and "from goal" in r.stderr    # the progress line


def test_cli_quiet_and_no_figures(tmp_path):
    out = tmp_path / "q"
    r = _sim(["--config", str(CONFIGS / "paper-no-obstacles.yaml"), "--out", str(out), "--quiet", "--no-figures"],
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "iteration" not in r.stderr
    assert (out / "metrics.json").exists() and not list(out.glob("*.png"))


def test_cli_compare_follower_speeds(tmp_path):
    """Figure 12: followers capped at v_f = 0.1 m/s lag their slots much more than at 0.2 m/s."""
    out = tmp_path / "cmp"
    r = _sim(["--out", str(out), "--compare", "follower_max_speed_mps=0.1,0.2", "--quiet"], cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "compare.json").read_text())
    slow, fast = summary["follower_max_speed_mps=0.1"], summary["follower_max_speed_mps=0.2"]
    assert sum(slow["rms_slot_error_m"]) > 2 * sum(fast["rms_slot_error_m"])
    assert (slow["all_in_slot_iteration"] or 10**9) > fast["all_in_slot_iteration"]
    assert (out / "compare_slot_errors.png").stat().st_size > 10_000
    assert (out / "follower_max_speed_mps=0.1" / "metrics.json").exists()


def test_cli_compare_unknown_field_exits_2(tmp_path):
    r = _sim(["--out", str(tmp_path / "x"), "--compare", "warp_factor=1,2"], cwd=tmp_path)
    assert r.returncode == 2 and "--compare" in r.stderr and "Traceback" not in r.stderr
    r = _sim(["--out", str(tmp_path / "x"), "--compare", "follower_max_speed_mps=-1,0.2"], cwd=tmp_path)
    assert r.returncode == 2 and "limits.follower_max_speed_mps" in r.stderr and "Traceback" not in r.stderr


def test_moving_obstacles_are_logged_where_they_were(tmp_path):
    from usvlink.config import load_dataclass, ScenarioConfig
    from usvlink.record import read_run_log

    cfg = load_dataclass(ScenarioConfig, {
        "goal": {"x_m": 10.0, "y_m": 0.0}, "formation": {"shape": "column", "boats": 2},
        "limits": {"leader_speed_mps": 0.5, "follower_max_speed_mps": 1.0, "max_turn_rate_dps": 30},
        "obstacles": [{"x_m": 5.0, "y_m": 8.0, "radius_m": 1.0, "vy_mps": -0.5}], "max_iterations": 60})
    r = run_scenario(cfg, log_path=tmp_path / "run.jsonl")
    t = read_run_log(tmp_path / "run.jsonl")
    k = len(t.iterations) - 1
    assert t.obstacles[0][0, 1] == pytest.approx(8.0)
    assert t.obstacles[k][0, 1] == pytest.approx(8.0 - 0.5 * k)
    assert r.metrics["iterations"] == k and r.metrics["min_clearance_obstacle_m"][0] is not None
