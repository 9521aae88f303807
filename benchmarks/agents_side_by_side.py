"""The demo fleet driven by one process and by six agents (one per boat), side by side.

    python benchmarks/agents_side_by_side.py --runs 3 [--speedup 2] [--out runs/side-by-side] [--json]

Each run, alternately: `usvlink emulate` and either one `usvlink fleet` for all six boats or six
`usvlink fleet --vessels usvN` agents in a Zenoh mesh (benchmarks/_agents_run.py), on
configs/fleet.yaml at free loopback ports, every process with --exit-at-goal. Per mode: the mission
time at which the leader reached the goal (its process's event, vessel seconds since the process
started), the last boat's stop (the largest vessel_s of the processes' summaries), the emulator's
ground truth (hull contacts, the smallest boat-boat and boat-obstacle clearance), the wall time;
medians over the runs. Run it under the shared heavy lock.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from _agents_run import AgentsRun, agents_config  # noqa: E402


def one_run(out: Path, speedup: float, one_process: bool) -> dict:
    run = AgentsRun(agents_config(out), out, speedup)
    t0 = time.monotonic()
    try:
        run.start(one_process=one_process)
        rcs = run.wait_agents(400)
    finally:
        emu = run.stop()
    names = [run.ids[0]] if one_process else run.ids
    sums = [run.summary(v) for v in names]
    leader_events = [e for e in sums[0].get("events", []) if "leader at the goal" in e["event"]]
    return {
        "mode": "one process" if one_process else "six agents", "rcs": rcs,
        "at_goal": all(s.get("stop_reason") == "at goal" for s in sums),
        "leader_at_goal_s": round(leader_events[0]["t_s"], 1) if leader_events else None,
        "last_stop_s": max((s.get("vessel_s") or 0.0) for s in sums),
        "contacts": emu.get("contacts_total"),
        "min_boat_clearance_m": min((b["min_boat_clearance_m"] for b in emu.get("boats", [])), default=None),
        "min_obstacle_clearance_m": min((b["min_obstacle_clearance_m"] for b in emu.get("boats", [])),
                                        default=None),
        "wall_s": round(time.monotonic() - t0, 1),
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--out", default="runs/side-by-side")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    out = Path(a.out) / time.strftime("%Y%m%d-%H%M%S")
    rows = []
    for k in range(a.runs):
        for one in (True, False):
            row = one_run(out / f"run-{k:02d}-{'one' if one else 'six'}", a.speedup, one)
            rows.append(row)
            print(json.dumps(row), file=sys.stderr, flush=True)
    table = {}
    for mode in ("one process", "six agents"):
        rs = [r for r in rows if r["mode"] == mode]

        def med(key):
            vals = [r[key] for r in rs if r[key] is not None]
            return round(statistics.median(vals), 2) if vals else None

        table[mode] = {"runs": len(rs), "at_goal": sum(r["at_goal"] for r in rs),
                       "contacts": sum(r["contacts"] or 0 for r in rs), "leader_at_goal_s": med("leader_at_goal_s"),
                       "last_stop_s": med("last_stop_s"),
                       "min_boat_clearance_m": min((r["min_boat_clearance_m"] for r in rs
                                                    if r["min_boat_clearance_m"] is not None), default=None),
                       "min_obstacle_clearance_m": min((r["min_obstacle_clearance_m"] for r in rs
                                                        if r["min_obstacle_clearance_m"] is not None), default=None),
                       "wall_s": med("wall_s")}
    (out / "side-by-side.json").write_text(json.dumps({"table": table, "rows": rows}, indent=1))
    if a.json:
        print(json.dumps({"table": table, "rows": rows}, indent=1))
    else:
        print(f"| {a.speedup:g}x, {a.runs} runs each | at goal | contacts | leader at goal (median, s) | "
              f"last boat stopped (median, s) | min boat-boat (m) | min boat-obstacle (m) |")
        print("|---|---|---|---|---|---|---|")
        for mode, t in table.items():
            print(f"| {mode} | {t['at_goal']}/{t['runs']} | {t['contacts']} | {t['leader_at_goal_s']} | "
                  f"{t['last_stop_s']} | {t['min_boat_clearance_m']} | {t['min_obstacle_clearance_m']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
