"""Median time of one planner step for (N boats, M obstacles) = (6, 3), (50, 100), (200, 1000).

    python benchmarks/planner_step.py [--json] [--planner paper|safe] [--steps 300]

(6, 3) is the paper's obstacle run (Section 5.2), timed over its first steps. The
larger cases are a diamond formation driving through a random obstacle field whose
area grows with N + M (constant density), so a cost linear in N + M shows as a
constant time per boat-or-obstacle. Each step is timed on its own; the median is
reported. Targets (2-core machine): <= 100 us for (6, 3), <= 3 ms for (200, 1000).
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
    step = planner_step(planner)
    params, state, goal, obstacles = scene(n, m, planner)
    for _ in range(5):                             # warm up
        step(params, state, goal, obstacles)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter_ns()
        result = step(params, state, goal, obstacles)
        times.append(time.perf_counter_ns() - t0)
        state = result.state
    return float(np.median(times)) / 1000.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print a JSON list of {n_boats, n_obstacles, median_us}")
    ap.add_argument("--planner", default="paper", help="planner name (paper or safe)")
    ap.add_argument("--steps", type=int, default=300, help="steps timed per case")
    args = ap.parse_args(argv)
    rows = []
    for n, m in CASES:
        us = median_step_us(n, m, args.planner, args.steps)
        rows.append({"planner": args.planner, "n_boats": n, "n_obstacles": m, "median_us": round(us, 1),
                     "us_per_boat_or_obstacle": round(us / (n + m), 2),
                     "target_us": TARGETS_US.get((n, m))})
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"planner {args.planner}: median time of one step ({args.steps} steps each)")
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
