"""N end-to-end runs of the demo fleet, each with 1-3 faults drawn at random from the emulator's list.

    python benchmarks/fault_campaign.py --runs 40 [--seed 1] [--speedup 5] [--out runs/fault-campaign] [--json]

Each run is `usvlink emulate` + `usvlink fleet --exit-at-goal` on configs/fleet.yaml (free loopback
ports, as `usvlink demo` runs it) with 1-3 faults (sim/faults.py: every kind of FaultConfig) at random
sim times while the formation is under way (10-35 s), on random vessels, with sizes drawn from the
ranges in FAULT_DRAWS. The emulated boats have their battery failsafe on (BATT_LOW_VOLT 10.5 V,
BATT_FS_LOW_ACT HOLD), so that battery-low does something a boat operator would see.

It reports: runs; runs with a hull contact (the emulator's ground truth); faults injected and named
(an event of the service's for the fault's vessel that says what it saw, NAMED below, at or after the
fault's start; a fault on a vessel already hands-off, never commanded again, is moot and counted
apart); runs that reached the goal, and for the others why not (the service's stop reason and the
leader's last word). ``--rejudge`` judges the runs already in ``--out`` again. Progress: one line per run on stderr. Runs are sequential (a 2-core machine):
about 20-60 s of wall time each at 5x.
"""
from __future__ import annotations

import argparse
import json
import math
import random
import subprocess
import sys
import time
import typing
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from usvlink.config import FaultConfig, embedded_config_path, load_fleet  # noqa: E402
from usvlink.demo import demo_config  # noqa: E402

PY = [sys.executable, "-m", "usvlink.cli"]
FAULT_KINDS = typing.get_args(typing.get_type_hints(FaultConfig)["kind"])
FAULT_WINDOW_S = (10.0, 35.0)   # sim s after the emulator starts: the formation is under way
MAX_VESSEL_S = 180.0            # a run that has not settled at the goal by then stops ("max duration")
BATTERY_FAILSAFE = {"BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 2}

# what the service says about each kind of fault, in an event for the fault's vessel
NAMED = {
    "link-drop": ("telemetry stale",),
    "dead-autopilot": ("telemetry stale",),
    "packet-loss": ("positions lost", "telemetry stale"),
    "latency": ("later than they did", "telemetry stale"),
    "gps-jump": ("position jumped",),
    "takeover": ("by another hand",),
    "rc-loss": ("Radio failsafe",),
    "battery-low": ("Battery failsafe",),
    "ekf-fail": ("EKF failsafe", "doubts its position"),
}

FAULT_DRAWS = {
    "link-drop": {"duration_s": (3.0, 6.0)},
    "dead-autopilot": {"duration_s": (3.0, 6.0)},
    "packet-loss": {"duration_s": (8.0, 12.0)},
    "latency": {"duration_s": (5.0, 10.0)},
    "gps-jump": {"duration_s": (3.0, 8.0)},
    "rc-loss": {"duration_s": (3.0, 6.0)},
    "battery-low": {"duration_s": (15.0, 20.0)},  # BATT_LOW_TIMER is 10 s
    "ekf-fail": {"duration_s": (3.0, 6.0)},
}


def draw_fault(rng: random.Random, vessels: list[str]) -> dict:
    """One fault of a random kind on a random vessel at a random time, sized as FAULT_DRAWS says."""
    kind = rng.choice(FAULT_KINDS)
    f = {"kind": kind, "at_s": round(rng.uniform(*FAULT_WINDOW_S), 1), "vessels": [rng.choice(vessels)]}
    if kind == "takeover":
        f["mode"] = rng.choice(["MANUAL", "HOLD"])
    else:
        f["duration_s"] = round(rng.uniform(*FAULT_DRAWS[kind]["duration_s"]), 1)
    if kind == "packet-loss":
        f["probability"] = round(rng.uniform(0.5, 0.8), 2)
    elif kind == "latency":
        f["latency_s"] = round(rng.uniform(0.3, 1.0), 2)
    elif kind == "gps-jump":
        size, bearing = rng.uniform(10.0, 25.0), rng.uniform(0, 2 * math.pi)
        f["north_m"], f["east_m"] = round(size * math.cos(bearing), 1), round(size * math.sin(bearing), 1)
    elif kind == "ekf-fail":
        f["variance"] = round(rng.uniform(1.0, 2.0), 2)
    elif kind == "battery-low":
        f["voltage_v"] = 10.0
    return f



def run_config(out: Path, faults: list[dict]) -> Path:
    cfg_path = demo_config(embedded_config_path("fleet.yaml"), out / "fleet.yaml")
    data = yaml.safe_load(cfg_path.read_text())
    emu = data.setdefault("emulator", {})
    emu["faults"] = faults
    emu["params"] = {**(emu.get("params") or {}), **BATTERY_FAILSAFE}
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_fleet(cfg_path)
    return cfg_path


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(2)
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def named_by(fault: dict, events: list[dict]) -> tuple[str | None, str | None]:
    """(the first event naming the fault: its vessel, a NAMED text, at or after its start; or None,
    why it is moot: the vessel was hands-off before the fault began, never commanded again)."""
    vid = fault["vessels"][0]
    for e in events:
        if e.get("vessel") == vid and e["t_s"] >= fault["at_s"] - 2.0 and any(p in e["event"] for p in NAMED[fault["kind"]]):
            return e["event"], None
    gone = [e for e in events if e.get("vessel") == vid and "hands-off" in e["event"] and e["t_s"] < fault["at_s"]]
    return None, (f"{vid} hands-off since {gone[0]['t_s']:.0f} s" if gone else None)


def one_run(i: int, out: Path, faults: list[dict], speedup: float) -> dict:
    run = out / f"run-{i:03d}"
    run.mkdir(parents=True, exist_ok=True)
    cfg = run_config(run, faults)
    t0 = time.monotonic()
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--speedup", str(speedup), "--quiet",
                                 "--out", str(run / "emu")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with open(run / "service.log", "w") as log:
            svc = subprocess.run(PY + ["fleet", "--config", str(cfg), "--speedup", str(speedup), "--out",
                                       str(run / "run"), "--exit-at-goal", "--max-duration-s", str(MAX_VESSEL_S),
                                       "--quiet"], stdout=log, stderr=subprocess.STDOUT,
                                 timeout=60 + 2 * MAX_VESSEL_S / speedup)
    finally:
        _stop(emu)
    return judge({"run": i, "faults": faults, "service_rc": svc.returncode, "wall_s": round(time.monotonic() - t0, 1)},
                 run)


def judge(row: dict, run: Path) -> dict:
    """The run's outcome from what it left: the service's summary and the emulator's."""
    faults = row["faults"]
    try:
        summary = json.loads((run / "run" / "summary.json").read_text())
        emu_s = json.loads((run / "emu" / "emulator-summary.json").read_text())
    except (OSError, ValueError) as e:
        row.update(error=f"no summary: {e}", contacts=None, at_goal=False, named=[None] * len(faults),
                   moot=[None] * len(faults))
        return row
    events = summary["events"]
    leader = summary["vessels"][0]
    leader_words = [e["event"] for e in events if e.get("vessel") == leader and "hands-off" in e["event"]]
    row.update(contacts=emu_s["contacts_total"], contact_list=emu_s.get("contacts", [])[:5],
               at_goal=bool(summary["at_goal"]), stop_reason=summary["stop_reason"], vessel_s=summary["vessel_s"],
               named=[named_by(f, events)[0] for f in faults], moot=[named_by(f, events)[1] for f in faults],
               why_not=None if summary["at_goal"] else "; ".join(
                   [summary["stop_reason"] or "?"] + leader_words[:1]
                   + [e["event"] for e in events if e["event"].startswith("leader lost")][:1]),
               planner_overruns=summary.get("planner_overruns"), late_ticks=summary["tick_interval_ms"]["late"])
    return row


def describe(f: dict) -> str:
    return f"{f['kind']} {f['vessels'][0]} @{f['at_s']:g} s"


def aggregate(rows: list[dict]) -> dict:
    faults = [(f, n) for r in rows for f, n, m in zip(r["faults"], r["named"], r["moot"]) if m is None]
    by_kind: dict[str, list[int]] = {}
    for f, n in faults:
        k = by_kind.setdefault(f["kind"], [0, 0])
        k[0] += 1
        k[1] += n is not None
    return {
        "runs": len(rows),
        "runs_with_contact": sum(1 for r in rows if r.get("contacts")),
        "faults_injected": sum(len(r["faults"]) for r in rows),
        "faults_moot": [{"run": r["run"], "fault": describe(f), "why": m} for r in rows
                        for f, m in zip(r["faults"], r["moot"]) if m is not None],
        "faults_named": sum(1 for _, n in faults if n is not None),
        "by_kind": {k: {"injected": v[0], "named": v[1]} for k, v in sorted(by_kind.items())},
        "reached_goal": sum(1 for r in rows if r.get("at_goal")),
        "not_reached": [{"run": r["run"], "faults": [describe(f) for f in r["faults"]], "why": r.get("why_not")
                         or r.get("error")} for r in rows if not r.get("at_goal")],
        "unnamed": [{"run": r["run"], "fault": describe(f)} for r in rows
                    for f, n, m in zip(r["faults"], r["named"], r["moot"]) if n is None and m is None],
        "wall_s_median": sorted(r["wall_s"] for r in rows)[len(rows) // 2] if rows else None,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--speedup", type=float, default=5.0)
    ap.add_argument("--out", default="runs/fault-campaign")
    ap.add_argument("--json", action="store_true", help="print the aggregate as JSON")
    ap.add_argument("--rejudge", action="store_true", help="judge the runs already in --out again, run nothing")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    vessels = [v["id"] for v in yaml.safe_load(embedded_config_path("fleet.yaml").read_text())["vessels"]]
    rows = []
    if args.rejudge:
        rows = [judge({k: r[k] for k in ("run", "faults", "service_rc", "wall_s")}, out / f"run-{r['run']:03d}")
                for r in json.loads((out / "runs.json").read_text())]
    for i in range(0 if args.rejudge else args.runs):
        rng = random.Random(args.seed * 100_003 + i)
        faults = sorted((draw_fault(rng, vessels) for _ in range(rng.randint(1, 3))), key=lambda f: f["at_s"])
        row = one_run(i, out, faults, args.speedup)
        rows.append(row)
        named = sum(n is not None or m is not None for n, m in zip(row["named"], row["moot"]))
        goal = "goal reached" if row.get("at_goal") else f"goal not reached ({row.get('why_not') or row.get('error')})"
        print(f"fault campaign: run {i + 1}/{args.runs}: {', '.join(describe(f) for f in faults)}; {goal}; "
              f"contacts {row.get('contacts')}; named {named}/{len(faults)}; {row['wall_s']:.0f} s",
              file=sys.stderr, flush=True)
        (out / "runs.json").write_text(json.dumps(rows, indent=1))
    agg = aggregate(rows)
    (out / "campaign.json").write_text(json.dumps(agg, indent=1))
    if args.json:
        print(json.dumps(agg, indent=1))
    else:
        moot = len(agg["faults_moot"])
        print(f"runs {agg['runs']}, with a contact {agg['runs_with_contact']}; faults named "
              f"{agg['faults_named']}/{agg['faults_injected'] - moot} (and {moot} on a vessel already hands-off); "
              f"goal reached {agg['reached_goal']}/{agg['runs']}")
        for k, v in agg["by_kind"].items():
            print(f"  {k:<15} named {v['named']}/{v['injected']}")
        for r in agg["not_reached"]:
            print(f"  run-{r['run']:03d} did not reach the goal ({', '.join(r['faults'])}): {r['why']}")
        for r in agg["unnamed"]:
            print(f"  run-{r['run']:03d}: {r['fault']} not named")
        for r in agg["faults_moot"]:
            print(f"  run-{r['run']:03d}: {r['fault']} moot ({r['why']})")
    return 0 if agg["runs_with_contact"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
