"""Leader failover with one agent per boat: N runs of the demo fleet, each killing (kill -9) the leader's
agent while the formation is under way.

    python benchmarks/failover.py --runs 20 [--speedup 2] [--kill-after-s 5] [--out runs/failover] [--json]

Each run: `usvlink emulate` and six `usvlink fleet --vessels usvN` agents in a Zenoh mesh on loopback
(benchmarks/_agents_run.py); ``--kill-after-s`` wall seconds after the first reference under way, the
leader's agent gets SIGKILL. Failover time: from the kill to the first formation reference of the new
leader (term 2) heard on the bus by a watcher, which the new leader's agent publishes right after the
first commands it sent as leader in the same tick. Per run: failover time (wall ms, and in mission
seconds: x speedup), the new leader, goal reached (every surviving agent stopped "at goal") and hull
contacts (the emulator's ground truth). Summary: median and max failover (target: max <= 2 s).
Runs are sequential; about 45 s of wall time each at 2x. Run it under the shared heavy lock.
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


def one_run(out: Path, speedup: float, kill_after_s: float) -> dict:
    run = AgentsRun(agents_config(out), out, speedup)
    row = {"run": out.name}
    try:
        run.start()
        t_u = run.wait_for(lambda: run.watcher.first_reference(lambda r: r[4] == "underway"), 120, "under way")[0]
        run.wait_for(lambda: run.watcher.first_reference(lambda r: r[0] > t_u + kill_after_s), 60, "some way")
        t_kill = run.kill_agent("usv0")
        new = run.wait_for(lambda: run.watcher.first_reference(lambda r: r[2] >= 2, t_kill), 30, "a new leader")
        row.update(failover_ms=round((new[0] - t_kill) * 1000, 1), new_leader=new[1], term=new[2])
        row["failover_mission_s"] = round(row["failover_ms"] / 1000 * speedup, 3)
        rcs = run.wait_agents(300)
        row["rcs"] = rcs
    except AssertionError as e:
        row["error"] = str(e)[:300]
    finally:
        emu = run.stop()
    survivors = [v for v in run.ids if v != "usv0"]
    row["at_goal"] = all(run.summary(v).get("stop_reason") == "at goal" for v in survivors)
    row["contacts"] = emu.get("contacts_total")
    row["leaders"] = run.watcher.leaders() if run.watcher else []
    return row


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--kill-after-s", type=float, default=5.0, help="wall seconds under way before the kill")
    ap.add_argument("--out", default="runs/failover")
    ap.add_argument("--json", action="store_true", help="print the rows and summary as JSON")
    a = ap.parse_args()
    out = Path(a.out) / time.strftime("%Y%m%d-%H%M%S")
    rows = []
    for k in range(a.runs):
        row = one_run(out / f"run-{k:02d}", a.speedup, a.kill_after_s)
        rows.append(row)
        print(f"run {k + 1}/{a.runs}: failover {row.get('failover_ms', '-')} ms -> {row.get('new_leader')}, "
              f"at goal {row['at_goal']}, contacts {row['contacts']}" + (f", {row['error']}" if "error" in row else ""),
              file=sys.stderr, flush=True)
    times = [r["failover_ms"] for r in rows if "failover_ms" in r]
    summary = {
        "runs": a.runs, "speedup": a.speedup, "failovers": len(times),
        "failover_ms_median": round(statistics.median(times), 1) if times else None,
        "failover_ms_max": round(max(times), 1) if times else None,
        "failover_mission_s_max": round(max(times) / 1000 * a.speedup, 3) if times else None,
        "at_goal": sum(1 for r in rows if r["at_goal"]), "contacts": sum(r["contacts"] or 0 for r in rows),
        "runs_with_contact": sum(1 for r in rows if r["contacts"]),
        "target_max_s": 2.0,
    }
    (out / "failover.json").write_text(json.dumps({"summary": summary, "rows": rows}, indent=1))
    if a.json:
        print(json.dumps({"summary": summary, "rows": rows}, indent=1))
    else:
        print(f"{summary['failovers']} of {a.runs} runs failed over: median {summary['failover_ms_median']} ms, "
              f"max {summary['failover_ms_max']} ms wall ({summary['failover_mission_s_max']} s of mission time "
              f"at {a.speedup:g}x; target max 2 s); goal reached in {summary['at_goal']} of {a.runs}; "
              f"hull contacts {summary['contacts']} ({summary['runs_with_contact']} runs)")
    ok = times and len(times) == a.runs and max(times) <= 2000 and summary["at_goal"] == a.runs
    return 0 if ok and summary["contacts"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
