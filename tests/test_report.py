"""Run log round trip, metrics by hand, and `usvlink report RUN_DIR`."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from usvlink.config import load_scenario
from usvlink.record import LOG_NAME, RunLogWriter, make_header, make_step, read_run_log
from usvlink.report import compute_metrics
from usvlink.simulate import run_scenario

from conftest import CONFIGS

KEYS = {"planner", "iterations", "leader_at_goal_iteration", "all_in_slot_iteration", "reached_goal",
        "min_clearance_obstacle_m", "min_clearance_boats_m", "contacts", "rms_slot_error_m",
        "max_slot_error_m", "repelled_iterations", "stalled", "stall_reason", "wall_time_s"}


def write_log(path, steps, obstacles=((10.0, 0.0, 1.0, 0.0, 0.0),), goal=(20.0, 0.0)):
    header = make_header(planner="test", dt_s=1.0, n_boats=2, boat_length_m=1.0, boat_width_m=0.8,
                         goal=np.array(goal), obstacles=[list(o) for o in obstacles], source="test")
    with RunLogWriter(path, header) as w:
        for rec in steps:
            w.write(rec)
    return path


def step_rec(i, positions, slots, headings=(0.0, 0.0), in_slot=(False, True), repelled=(False, False),
             at_goal=False, **kw):
    return make_step(i=i, t_s=float(i), positions=np.array(positions), headings=np.array(headings),
                     speeds=np.array([0.1, 0.1]), slots=np.array(slots), forces=None,
                     reference=["goal", "slot"], repelled=repelled, in_slot=in_slot, leader_at_goal=at_goal, **kw)


def test_metrics_by_hand(tmp_path):
    steps = [
        step_rec(0, [[0, 0], [-3, 0]], [[0, 0], [-3, 0]]),
        # follower 1.0 m from its slot; hull ends 0.5 m apart -> no contact
        step_rec(1, [[1, 0], [-1, 0]], [[1, 0], [-2, 0]], in_slot=(False, False)),
        # hulls overlap by 0.2 m (centres 0.8 m apart, 1 m long): a contact
        step_rec(2, [[8.0, 0], [7.2, 0]], [[8, 0], [7.2, 0]], repelled=(True, True)),
        # leader hull 0.1 m from the obstacle edge (circle x in [9, 11]); at goal
        step_rec(3, [[8.4, 0], [5.4, 0]], [[8.4, 0], [5.4, 0]], at_goal=True, in_slot=(True, True),
                 stalled=True, stall_reason="test reason"),
    ]
    t = read_run_log(write_log(tmp_path / LOG_NAME, steps))
    m = compute_metrics(t, wall_time_s=1.5)
    assert set(m) == KEYS
    assert m["iterations"] == 3 and m["leader_at_goal_iteration"] == 3 and m["reached_goal"]
    assert m["all_in_slot_iteration"] == 2            # in slot from step 2 to the end
    assert m["contacts"] == 1
    assert m["min_clearance_boats_m"] == pytest.approx(-0.2)
    assert m["min_clearance_obstacle_m"][0] == pytest.approx(0.1)
    assert m["min_clearance_obstacle_m"][1] == pytest.approx(10 - 1 - 7.2 - 0.5)
    # follower errors over steps 1..3: 1.0, 0, 0
    assert m["rms_slot_error_m"] == [pytest.approx(math.sqrt(1 / 3), abs=1e-6)]
    assert m["max_slot_error_m"] == [pytest.approx(1.0)]
    assert m["repelled_iterations"] == [1]
    assert m["stalled"] and m["stall_reason"] == "test reason" and m["wall_time_s"] == 1.5


def test_obstacles_changing_mid_run_and_nan_positions(tmp_path):
    steps = [
        step_rec(0, [[0, 0], [-3, 0]], [[0, 0], [-3, 0]]),
        step_rec(1, [[0, 0], [float("nan"), float("nan")]], [[0, 0], [-3, 0]], obstacles=[[0.0, 2.0, 1.0, 0, 0]]),
    ]
    t = read_run_log(write_log(tmp_path / LOG_NAME, steps))
    assert np.isnan(t.positions[1, 1]).all()
    m = compute_metrics(t)
    assert m["min_clearance_obstacle_m"][0] == pytest.approx(2.0 - 1.0 - 0.4)  # the new obstacle counts
    assert m["contacts"] == 0


def test_truncated_last_line_is_ignored(tmp_path):
    path = write_log(tmp_path / LOG_NAME, [step_rec(0, [[0, 0], [-3, 0]], [[0, 0], [-3, 0]])])
    with path.open("a") as f:
        f.write('{"kind": "step", "i": 1, "posi')
    assert len(read_run_log(path).iterations) == 1


def test_log_round_trip_gives_the_same_metrics(tmp_path):
    cfg = load_scenario(CONFIGS / "paper-obstacles.yaml")
    r = run_scenario(cfg, log_path=tmp_path / LOG_NAME)
    again = compute_metrics(read_run_log(tmp_path / LOG_NAME))
    assert set(r.metrics) == KEYS
    for k in KEYS - {"wall_time_s"}:
        assert again[k] == r.metrics[k], k
    assert again["wall_time_s"] == pytest.approx(r.metrics["wall_time_s"], abs=1e-3)
    header = json.loads((tmp_path / LOG_NAME).read_text().splitlines()[0])
    assert header["scenario"]["goal"] == {"x_m": 48.1, "y_m": 38.1} and header["n_boats"] == 6


def test_usvlink_report_run_dir(tmp_path):
    steps = [step_rec(i, [[i * 0.5, 0], [i * 0.5 - 3, 0.1]], [[i * 0.5, 0], [i * 0.5 - 3, 0]]) for i in range(20)]
    write_log(tmp_path / LOG_NAME, steps)
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "report", str(tmp_path)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert set(m) == KEYS and m["iterations"] == 19
    for png in ("snapshots.png", "trajectories.png", "speeds.png", "slot_errors.png", "clearances.png"):
        assert (tmp_path / png).stat().st_size > 5_000
    # stdout: a short summary, not the metrics JSON; stderr: progress while plotting
    assert r.stdout.splitlines()[0].startswith("planner test, 2 boats over 19.0 s: the leader did not reach")
    assert len(r.stdout.splitlines()) <= 4 and "{" not in r.stdout
    assert "usvlink report: plotting snapshots.png (1/5)" in r.stderr
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "report", str(tmp_path / "nothing")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "run.jsonl" in r.stderr and "Traceback" not in r.stderr
