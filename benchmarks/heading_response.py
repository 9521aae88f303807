"""How fast boats really turn towards the velocity targets they are sent, from `usvlink fleet` run logs.

ArduRover steers a velocity target's direction with a heading controller (ATC_STR_ANG_P times the
error) and a turn-rate loop; what a hull achieves is the turn rate per radian its target points off its
heading. The service leads a rudder boat's velocity targets by that response
(``steering.rudder_response_per_s``), so that it turns as far as the planner planned. This fits it
(least squares through zero, rate against error, under way) per speed band, for the runs given:

    python benchmarks/heading_response.py runs/sitl-bench/clutter*-sitl-0/run [--json]

Only steps whose target is 0.05-0.6 rad off the heading count (beyond that the rudder saturates at
the turning circle), at the measured speed and turn between consecutive ticks 0.03-0.3 s apart.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

SPEED_BANDS_MPS = ((0.3, 0.7), (0.7, 1.2), (1.2, 2.5))
ERROR_RANGE_RAD = (0.05, 0.6)


def samples(run_log: Path) -> np.ndarray:
    """(n, 3): speed, heading error of the velocity target, turn rate over the next tick; under way only."""
    steps, vessels = [], []
    with run_log.open() as f:
        for line in f:
            r = json.loads(line)
            if r.get("kind") == "header":
                vessels = r["vessels"]
            elif r.get("kind") == "step" and r.get("phase") == "underway":
                steps.append(r)
    out = []
    for a, b in zip(steps, steps[1:]):
        dt = b["t_s"] - a["t_s"]
        if not 0.03 <= dt <= 0.3:
            continue
        for vid, cmd in a["commands"].items():
            k = vessels.index(vid)
            h0, h1, v = a["headings"][k], b["headings"][k], a["speeds"][k]
            if cmd[0] != "velocity" or None in (h0, h1, v):
                continue
            err = math.remainder(math.atan2(cmd[2], cmd[1]) - h0, math.tau)
            out.append((v, err, math.remainder(h1 - h0, math.tau) / dt))
    return np.array(out, float).reshape(-1, 3)


def fit(s: np.ndarray) -> list[dict]:
    """Per speed band: samples, the response (1/s) and the correlation of rate with error."""
    rows = []
    for lo, hi in SPEED_BANDS_MPS:
        m = (s[:, 0] >= lo) & (s[:, 0] < hi) & (np.abs(s[:, 1]) >= ERROR_RANGE_RAD[0]) \
            & (np.abs(s[:, 1]) <= ERROR_RANGE_RAD[1])
        x, y = s[m, 1], s[m, 2]
        row = {"speed_mps": [lo, hi], "samples": int(m.sum())}
        if m.sum() >= 20:
            row["response_per_s"] = round(float(x @ y / (x @ x)), 3)
            row["correlation"] = round(float(np.corrcoef(x, y)[0, 1]), 3)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="run folders (with run.jsonl) or run.jsonl files")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    parts = []
    for p in args.runs:
        log = p / "run.jsonl" if p.is_dir() else p
        try:
            parts.append(samples(log))
        except (OSError, ValueError) as e:
            print(f"{log}: skipped ({e})", file=sys.stderr)
    rows = fit(np.concatenate(parts) if parts else np.zeros((0, 3)))
    if args.json:
        print(json.dumps(rows))
        return 0
    print("| speed m/s | samples | turn rate per rad of target error, 1/s | correlation |")
    print("|---|---|---|---|")
    for r in rows:
        print(f"| {r['speed_mps'][0]}-{r['speed_mps'][1]} | {r['samples']} | {r.get('response_per_s', '-')} "
              f"| {r.get('correlation', '-')} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
