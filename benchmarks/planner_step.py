"""Median time of one planner step for (N boats, M obstacles) = (6, 3), (50, 100), (200, 1000).

    python benchmarks/planner_step.py [--json] [--planner paper|safe] [--steps 300]

(6, 3) is the paper's obstacle run (Section 5.2), timed over its first steps. The
larger cases are a diamond formation driving through a random obstacle field whose
area grows with N + M (constant density), so a cost linear in N + M shows as a
constant time per boat-or-obstacle. Each step is timed on its own; the median is
reported. Targets (2-core machine): <= 100 us for (6, 3), <= 3 ms for (200, 1000).

With ``--planner safe`` the paper's planner is timed side by side in the same run (its step and the safe
step taken in turn, each on its own run of the scene), and the ratio of the medians is printed: target
<= 10 at every size.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from usvlink.config import (BoatConfig, FormationConfig, GainsConfig, LimitsConfig,  # noqa: E402
                            load_scenario)
from usvlink.planner import Obstacles, initial_state, planner_step  # noqa: E402
from usvlink.planner.params import build_params, params_from_scenario  # noqa: E402

CASES = ((6, 3), (50, 100), (200, 1000))
TARGETS_US = {(6, 3): 100.0, (200, 1000): 3000.0}
RATIO_TARGET = 10.0          # the safe step's median over the paper step's, at every size
CONFIG = Path(__file__).resolve().parent.parent / "configs" / "paper-obstacles.yaml"


def scene(n: int, m: int, planner: str, seed: int = 1):
    if (n, m) == (6, 3):
        cfg = load_scenario(CONFIG)
        params = params_from_scenario(cfg)
        return (params, initial_state(params, 0.0, 0.0, 0.0), np.array([cfg.goal.x_m, cfg.goal.y_m]),
                Obstacles.from_config(cfg.obstacles))
    rng = np.random.default_rng(seed)
    limits = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15)
    params = build_params(dt_s=1.0, limits=limits, gains=GainsConfig(), boat=BoatConfig(),
                          formation=FormationConfig(shape="diamond", spacing_m=3.0), n_boats=n)
    state = initial_state(params, 0.0, 0.0, 0.0)
    span = state.positions.max(axis=0) - state.positions.min(axis=0)
    side = math.sqrt(60.0 * (n + m))              # ~60 m^2 per boat or obstacle
    lo = state.positions.min(axis=0) - 2.0
    centres = lo + rng.uniform(0, 1, (m, 2)) * np.maximum(side, span + 10.0)
    radii = rng.uniform(0.3, 2.0, m)
    # keep the start clear: no obstacle over a boat
    d = np.linalg.norm(centres[:, None] - state.positions[None], axis=-1).min(axis=1)
    keep = d > radii + 1.0
    centres, radii = centres[keep], radii[keep]
    while len(radii) < m:                          # top up outside the formation
        c = lo + rng.uniform(0, 1, 2) * np.maximum(side, span + 10.0)
        if np.linalg.norm(state.positions - c, axis=1).min() > 3.0:
            centres, radii = np.vstack([centres, c]), np.append(radii, 1.0)
    goal = lo + np.maximum(side, span + 10.0)
    return params, state, goal, Obstacles(centres, radii, np.zeros((m, 2)))


def median_step_us(n: int, m: int, planner: str, steps: int) -> float:
    return median_steps_us(n, m, (planner,), steps)[0]


def median_steps_us(n: int, m: int, planners: tuple[str, ...], steps: int) -> list[float]:
    """Median step time (us) of each planner on the (n, m) scene, their steps taken in turn (so that a busy
    moment of the machine falls on all of them alike), each planner on its own run of the scene."""
    runs = []
    for name in planners:
        step = planner_step(name)
        params, state, goal, obstacles = scene(n, m, name)
        for _ in range(5):                         # warm up
            step(params, state, goal, obstacles)
        runs.append([step, params, state, goal, obstacles, []])
    for _ in range(steps):
        for run in runs:
            step, params, state, goal, obstacles, times = run
            t0 = time.perf_counter_ns()
            result = step(params, state, goal, obstacles)
            times.append(time.perf_counter_ns() - t0)
            run[2] = result.state
    return [float(np.median(run[5])) / 1000.0 for run in runs]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print a JSON list of {n_boats, n_obstacles, median_us}")
    ap.add_argument("--planner", default="paper", help="planner name (paper or safe)")
    ap.add_argument("--steps", type=int, default=300, help="steps timed per case")
    args = ap.parse_args(argv)
    rows = []
    side = args.planner != "paper"                 # the paper's step timed alongside, for the ratio
    for n, m in CASES:
        times = median_steps_us(n, m, (args.planner, "paper") if side else (args.planner,), args.steps)
        us = times[0]
        row = {"planner": args.planner, "n_boats": n, "n_obstacles": m, "median_us": round(us, 1),
               "us_per_boat_or_obstacle": round(us / (n + m), 2),
               "target_us": TARGETS_US.get((n, m))}
        if side:
            row.update(paper_median_us=round(times[1], 1), ratio_to_paper=round(us / times[1], 2))
        rows.append(row)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"planner {args.planner}: median time of one step ({args.steps} steps each)")
    if side:
        print(f"{'N boats':>8} {'M obst':>7} {'median us':>10} {'us/(N+M)':>9} {'paper us':>9} {'ratio':>6}  "
              f"target ratio <= {RATIO_TARGET:g}")
        for r in rows:
            verdict = "met" if r["ratio_to_paper"] <= RATIO_TARGET else "MISSED"
            print(f"{r['n_boats']:>8} {r['n_obstacles']:>7} {r['median_us']:>10.1f} {r['us_per_boat_or_obstacle']:>9.2f} "
                  f"{r['paper_median_us']:>9.1f} {r['ratio_to_paper']:>6.2f}  {verdict}")
    else:
        print(f"{'N boats':>8} {'M obst':>7} {'median us':>10} {'us/(N+M)':>9}  target")
        for r in rows:
            t = r["target_us"]
            verdict = "" if t is None else (f"<= {t:.0f} us " + ("met" if r["median_us"] <= t else "MISSED"))
            print(f"{r['n_boats']:>8} {r['n_obstacles']:>7} {r['median_us']:>10.1f} {r['us_per_boat_or_obstacle']:>9.2f}  {verdict}")
    a, b = rows[1], rows[2]
    ratio = (b["median_us"] / a["median_us"]) / ((b["n_boats"] + b["n_obstacles"]) / (a["n_boats"] + a["n_obstacles"]))
    print(f"growth from (50, 100) to (200, 1000): time x{b['median_us'] / a['median_us']:.2f} for N+M x"
          f"{(b['n_boats'] + b['n_obstacles']) / (a['n_boats'] + a['n_obstacles']):.2f} "
          f"(ratio {ratio:.2f}; 1.0 = linear)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
