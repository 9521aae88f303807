"""CPU of the `usvlink fleet` process for 6 and 50 boats at 10 Hz (share of one core).

    python benchmarks/service_cpu.py [--boats 6,50] [--seconds 20] [--repeat 3] [--json]

Each case runs `usvlink emulate` and `usvlink fleet` in real time; once formation control
runs, the service's user+system CPU (/proc) is measured over --seconds. 6 boats: the paper
scenario (configs/fleet.yaml); 50: a wedge driving east. Zenoh publishing and the run log
and tlogs are on, as in production. With --repeat, the median run (by CPU) is reported.
Targets: <= 5 % (6 boats) and <= 30 % (50 boats).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _fleet_run import median_run  # noqa: E402

TARGETS = {6: 0.05, 50: 0.30}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boats", default="6,50")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--planner", choices=("paper", "safe"), help="override the config's planner (default: safe)")
    ap.add_argument("--no-zenoh", action="store_true", help="bus off, to see what it costs")
    ap.add_argument("--repeat", type=int, default=1, help="runs per case; the median is reported")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    results = []
    for n in (int(x) for x in a.boats.split(",")):
        s, runs = median_run(n, a.seconds, a.repeat, lambda r: r["measured_cpu_share"], planner=a.planner,
                             zenoh=not a.no_zenoh, prefix="usvlink-cpu-")
        share = s["measured_cpu_share"]
        target = TARGETS.get(n)
        results.append({"boats": n, "rate_hz": 10, "cpu_share": round(share, 4), "target": target,
                        "meets_target": None if target is None else share <= target,
                        "runs": [round(r["measured_cpu_share"], 4) for r in runs],
                        "ticks_per_s": round(s["ticks"] / s["wall_s"], 2), "planner_step_ms": s["planner_ms"],
                        "plan_and_send_ms": s["step_ms"],
                        "latency_ms": s["latency_ms"]})
        if not a.json:
            t = f" (target <= {target:.0%}: {'met' if share <= target else 'NOT met'})" if target else ""
            each = f" (median of {len(runs)}: " + ", ".join(f"{r['measured_cpu_share']:.1%}" for r in runs) + ")" \
                if len(runs) > 1 else ""
            print(f"{n} boats at 10 Hz: service CPU {share:.1%} of one core{each}{t}; planner step p50 "
                  f"{s['planner_ms']['p50']:.2f} ms; latency p99 {s['latency_ms']['p99']:.2f} ms", flush=True)
    if a.json:
        print(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
