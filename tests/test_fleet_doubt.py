"""End to end over loopback with real processes (`usvlink emulate` + `usvlink fleet` on
configs/fleet.yaml with free ports): what the service believes of a vessel it cannot trust.
A 15 m GPS jump on a follower under way (the emulator's gps-jump fault), a follower's link
dropped for 5 s under way (link-drop), and planner steps that overrun their budget."""
from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import yaml

from test_fleet_e2e import obstacles_per_step
from usvlink.config import embedded_config_path, load_fleet
from usvlink.demo import demo_config

PY = [sys.executable, "-m", "usvlink.cli"]
SPEEDUP = "5"


def straight_run(tmp_path: Path, faults: list) -> Path:
    """configs/fleet.yaml with free ports, a straight run 80 m east with no obstacles, and ``faults``."""
    cfg_path = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    data = yaml.safe_load(cfg_path.read_text())
    data["mission"]["goal"] = {"x_m": 80.0, "y_m": 0.0}
    data["obstacles"] = []
    data["zenoh"]["enabled"] = False
    data.setdefault("emulator", {})["faults"] = faults
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_fleet(cfg_path)
    return cfg_path


def run_to_goal(tmp_path: Path, cfg_path: Path) -> tuple[list, dict]:
    """Emulator and service until the service exits at the goal; (the run log's steps, the emulator's
    summary)."""
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg_path), "--speedup", SPEEDUP, "--quiet",
                                 "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run(PY + ["fleet", "--config", str(cfg_path), "--speedup", SPEEDUP, "--out",
                                 str(tmp_path / "run"), "--exit-at-goal", "--max-duration-s", "200", "--quiet"],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
    finally:
        emu.send_signal(2)
        try:
            emu.wait(20)
        except subprocess.TimeoutExpired:
            emu.kill()
    lines = [json.loads(x) for x in (tmp_path / "run" / "run.jsonl").read_text().splitlines() if x.strip()]
    return [s for s in lines if s["kind"] == "step"], json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())


def events_of(steps: list, vid: str) -> list:
    return [(s["i"], e["event"]) for s in steps for e in s["events"] if e.get("vessel") == vid]


def test_a_15_m_gps_jump_on_a_follower_is_named_held_and_rejoins_without_contact(tmp_path):
    cfg = straight_run(tmp_path, [{"kind": "gps-jump", "at_s": 15.0, "duration_s": 5.0, "vessels": ["usv2"],
                                   "north_m": 15.0}])
    steps, emu = run_to_goal(tmp_path, cfg)
    ev = events_of(steps, "usv2")
    jumped = [e for e in ev if "position jumped 15." in e[1]]
    back = [e for e in ev if "back on its track" in e[1] and "rejoins" in e[1]]
    assert len(jumped) == 1 and len(back) == 1 and jumped[0][0] < back[0][0], ev
    uncertain = [s for s in steps if s["status"]["usv2"] == "uncertain"]
    # held while uncertain: the safe command of a skid boat (its heading), never a velocity
    assert len(uncertain) > 10 and all(s["commands"]["usv2"][0] == "heading" for s in uncertain)
    assert all(s["i"] > jumped[0][0] - 2 and s["i"] <= back[0][0] for s in uncertain)
    # an obstacle at both places it may be: 15 m apart
    (a, b), = {tuple(map(tuple, s["reach"]["usv2"])) for s in uncertain[:1]}
    assert abs(math.dist(a[:2], b[:2]) - 15.0) < 2.0
    # back in formation, steered again
    assert any(s["status"]["usv2"] == "row" and s["commands"]["usv2"][0] == "velocity" for s in steps
               if s["i"] > back[0][0])
    assert steps[-1]["leader_at_goal"] and emu["contacts_total"] == 0, emu["contacts"]
    jumps_elsewhere = [e for s in steps for e in s["events"] if "jumped" in e["event"] and e.get("vessel") != "usv2"]
    assert jumps_elsewhere == []


def test_a_follower_whose_link_drops_under_way_is_where_its_obstacle_said_it_could_be(tmp_path):
    cfg = straight_run(tmp_path, [{"kind": "link-drop", "at_s": 15.0, "duration_s": 5.0, "vessels": ["usv4"]}])
    steps, emu = run_to_goal(tmp_path, cfg)
    k = next(i for i, s in enumerate(steps) if s["status"]["usv4"] == "stale")
    back = next(i for i in range(k, len(steps)) if steps[i]["status"]["usv4"] == "row")
    last_seen = steps[k]["positions"][4]
    assert steps[k]["speeds"][4] > 1.0  # it was under way
    # where the boat really was when its reports came back lies inside the obstacles of the last stale tick
    x, y = steps[back]["positions"][4]
    gap = min(math.dist((x, y), o[:2]) - o[2] for o in obstacles_per_step(steps)[back - 1])
    assert gap <= 0.2, (gap, (x, y), last_seen)
    assert math.dist((x, y), last_seen) > 3.0  # a fixed obstacle at its last report would have missed it
    # a region along its run, not one circle round it, growing with the age of the report
    reach = [s.get("reach", {}).get("usv4", []) for s in steps[k:back]]
    assert all(len(r) > 3 for r in reach[-5:]), reach[-5:]
    far = [max(math.dist(c[:2], last_seen) for c in r) for r in reach]
    assert far[-1] > far[0] + 3.0 and all(b >= a - 1e-6 for a, b in zip(far, far[1:]))
    assert steps[-1]["leader_at_goal"] and emu["contacts_total"] == 0, emu["contacts"]


def test_planner_steps_over_their_budget_hold_the_boats_and_a_low_control_rate_is_reported(tmp_path):
    """10,000 small obstacles off the route make each planner step take about 10 ms (wall; the neighbour
    grids keep it at that); at 40x a budget of 1 control period is 2.5 ms: every step overruns. The boats must get the safe command of
    their kind (a skid boat: its heading) while a step runs over, never be left on an old velocity."""
    import random

    rnd = random.Random(1)
    far = [{"x_m": round(rnd.uniform(-300, 300), 2), "y_m": round(rnd.uniform(60, 300), 2), "radius_m": 0.5}
           for _ in range(10_000)]
    cfg_path = straight_run(tmp_path, [])
    data = yaml.safe_load(cfg_path.read_text())
    data["obstacles"] = far
    data["planner_budget_periods"] = 1
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    status = tmp_path / "status.json"
    speedup = "40"
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg_path), "--speedup", speedup, "--quiet",
                                 "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run(PY + ["fleet", "--config", str(cfg_path), "--speedup", speedup, "--out",
                                 str(tmp_path / "run"), "--max-duration-s", "40", "--quiet",
                                 "--status-file", str(status)], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
    finally:
        emu.send_signal(2)
        emu.wait(20)
    lines = [json.loads(x) for x in (tmp_path / "run" / "run.jsonl").read_text().splitlines() if x.strip()]
    steps = [s for s in lines if s["kind"] == "step" and s["phase"] != "stopping"]
    budget_ms = 1 * 100 / float(speedup)  # planner_budget_periods x the period, at the speed-up
    # the watchdog looks every budget / 3 and needs the interpreter's lock (5 ms slices): by 3 budgets it held
    slow = [s for s in steps if s["step_ms"] is not None and s["step_ms"] > 3 * budget_ms]
    assert len(slow) > 5, [s["step_ms"] for s in steps]
    # what each boat was sent while a step ran over: its heading (held), no velocity target
    from pymavlink import mavutil

    for vid in ("usv1", "usv4"):
        tlog = mavutil.mavlink_connection(str(tmp_path / "run" / "tlogs" / f"{vid}.tlog"))
        sent = []
        while (m := tlog.recv_match(type="SET_POSITION_TARGET_GLOBAL_INT")) is not None:
            sent.append((m._timestamp, m.type_mask))
        held_in = 0
        for s in slow:
            t1 = s["wall_unix"]
            t0 = t1 - s["step_ms"] / 1000.0
            during = [mask for t, mask in sent if t0 <= t <= t1]
            assert 3559 not in during, (vid, s["i"])
            held_in += 2559 in during
        assert held_in >= 0.8 * len(slow), (vid, held_in, len(slow))
    # each overrun named, counted, marked in the run log; the low control rate an event and a status field
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    over = [s for s in steps if s.get("overrun")]
    assert summary["planner_overruns"] == len(over) >= len(slow) and len(over) > 0.5 * len(steps), summary
    events = [e["event"] for s in lines if s["kind"] == "step" for e in s["events"]]
    # every overrun said, the same words again at most every 10 s with a count (the service's repeat limit)
    said = 0
    for e in (e for e in events if "over its budget" in e):
        m = re.search(r"\((said|and) (\d+) more times", e)
        said += int(m.group(2)) if m and m.group(1) == "said" else 1 + (int(m.group(2)) if m else 0)
    assert said == len(over), (said, len(over))
    assert any("control rate" in e and "below 80%" in e for e in events), events
    ti = summary["tick_interval_ms"]
    assert ti["n"] == summary["ticks"] - 1 and ti["p50"] > 150 and ti["late"] > 0, ti
    st = json.loads(status.read_text())
    assert st["control_rate_low"] is True and st["control_rate_hz"] < 8 and st["planner_overruns"] == len(over)
