"""The benchmark script runs and prints what docs/benchmarks.md quotes (timings are not asserted)."""
from __future__ import annotations

import json
import subprocess
import sys

from conftest import REPO


def test_benchmark_json_smoke():
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "planner_step.py"), "--json", "--steps", "3"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert [(x["n_boats"], x["n_obstacles"]) for x in rows] == [(6, 3), (50, 100), (200, 1000)]
    assert all(x["median_us"] > 0 and x["planner"] == "paper" for x in rows)


def test_benchmark_times_the_paper_step_beside_the_safe_one():
    r = subprocess.run([sys.executable, str(REPO / "benchmarks" / "planner_step.py"), "--json", "--steps", "2",
                        "--planner", "safe"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert [(x["n_boats"], x["n_obstacles"]) for x in rows] == [(6, 3), (50, 100), (200, 1000)]
    for x in rows:
        assert x["planner"] == "safe" and x["paper_median_us"] > 0
        assert abs(x["ratio_to_paper"] - x["median_us"] / x["paper_median_us"]) <= 0.01 * x["ratio_to_paper"] + 0.01
