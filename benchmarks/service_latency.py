"""Telemetry datagram arrival -> the command it causes, in the real `usvlink fleet` process.

    python benchmarks/service_latency.py [--boats 6] [--seconds 30] [--repeat 3] [--view] [--json]

Runs `usvlink emulate` (the paper scenario, configs/fleet.yaml, real time) and
`usvlink fleet` at 10 Hz. The service ticks when every steered boat has reported a
new position (or after 1.5 periods); for each tick it records the time from the
arrival (select wake-up) of the datagram that completed the set to the last velocity
target sent: the latency below. "age" is every boat's telemetry age at command time
(the oldest of the set waited for the last one). With --repeat, the run with the median p99
is reported. Target: p99 <= 5 ms for 6 boats at 10 Hz.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _fleet_run import median_run  # noqa: E402

TARGET_P99_MS = 5.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boats", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--planner", choices=("paper", "safe"), help="override the config's planner (default: safe)")
    ap.add_argument("--no-zenoh", action="store_true", help="bus off, to see what it costs")
    ap.add_argument("--view", action="store_true", help="a `usvlink view` on the bus meanwhile, to see what it costs")
    ap.add_argument("--repeat", type=int, default=1, help="runs; the one with the median p99 is reported")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    s, runs = median_run(a.boats, a.seconds, a.repeat, lambda r: r["latency_ms"]["p99"], planner=a.planner,
                         zenoh=not a.no_zenoh, prefix="usvlink-latency-", view=a.view)
    res = {"boats": a.boats, "rate_hz": 10, "planner": a.planner or "safe", "ticks": s["ticks"],
           "deadline_ticks": s["deadline_ticks"], "latency_ms": s["latency_ms"],
           "telemetry_age_ms": s["telemetry_age_ms"], "planner_step_ms": s["planner_ms"],
           "plan_and_send_ms": s["step_ms"], "gc_pauses": s.get("gc_pauses"),
           "runs_p99_ms": [r["latency_ms"]["p99"] for r in runs], "target_p99_ms": TARGET_P99_MS, "meets_target": s["latency_ms"]["p99"] <= TARGET_P99_MS}
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        lat = s["latency_ms"]
        if len(runs) > 1:
            print(f"p99 of each run (ms): {', '.join(str(x) for x in res['runs_p99_ms'])}; the median run:")
        print(f"{a.boats} boats at 10 Hz ({res['planner']} planner), {s['ticks']} ticks "
              f"({s['deadline_ticks']} without fresh telemetry): datagram -> command p50 {lat['p50']:.2f} ms, "
              f"p99 {lat['p99']:.2f} ms, max {lat['max']:.2f} ms (target p99 <= {TARGET_P99_MS:g} ms: "
              f"{'met' if res['meets_target'] else 'NOT met'}); planner step p50 {s['planner_ms']['p50']:.2f} ms "
              f"(p99 {s['planner_ms']['p99']:.2f}); plan + send p50 {s['step_ms']['p50']:.2f} ms "
              f"(p99 {s['step_ms']['p99']:.2f}); telemetry age at command p50 {s['telemetry_age_ms']['p50']:.1f} ms, "
              f"p99 {s['telemetry_age_ms']['p99']:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
