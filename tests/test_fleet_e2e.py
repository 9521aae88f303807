"""End to end over loopback with real processes: `usvlink demo` (emulator + service on
configs/fleet.yaml), and a two-process Zenoh split with an obstacle injected mid-run by
`usvlink obstacle add` and an operator takeover scheduled in the emulator."""
from __future__ import annotations

import json
import math
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml

from conftest import free_port, stop_fleet_then_emulator, wait_for_emulator
from usvlink.config import embedded_config_path, load_fleet
from usvlink.demo import demo_config
from usvlink.geo import LocalFrame

PY = [sys.executable, "-m", "usvlink.cli"]
SPEEDUP = "10"
# The demo at 10x needs 100 control ticks per wall second; late ticks leave old velocity targets in
# force and boats brushed obstacles in 3 of 7 runs; at 5x, 10 of 10 runs had no contact.
DEMO_SPEEDUP = "5"
# a position target is held within LOIT_RADIUS (2 m) by ArduRover and the emulator: near = inside it, plus GPS
NEAR_SLOT_M = 3.0
LOADED_S = 120.0  # wall seconds for a process to come up on a loaded machine


def steps_of(run_dir: Path) -> list[dict]:
    lines = [json.loads(x) for x in (run_dir / "run.jsonl").read_text().splitlines() if x.strip()]
    return [s for s in lines if s["kind"] == "step"]


def mavlogdump(tlog: Path) -> str:
    tool = shutil.which("mavlogdump.py")
    cmd = [tool] if tool else [sys.executable, "-m", "pymavlink.tools.mavlogdump"]
    r = subprocess.run(cmd + ["--types", "HEARTBEAT,GLOBAL_POSITION_INT,SET_POSITION_TARGET_GLOBAL_INT", str(tlog)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def track_turning_deg_per_m(steps: list[dict]) -> float:
    """How much the followers' tracks turn per metre travelled, on average (positions every 5 ticks)."""
    per_follower = []
    for b in range(1, len(steps[0]["positions"])):
        xy = [s["positions"][b] for s in steps[::5]]
        legs = [(x1 - x0, y1 - y0) for (x0, y0), (x1, y1) in zip(xy, xy[1:])]
        legs = [d for d in legs if math.hypot(*d) > 0.05]
        courses = [math.atan2(dy, dx) for dx, dy in legs]
        turned = sum(abs(math.remainder(c1 - c0, math.tau)) for c0, c1 in zip(courses, courses[1:]))
        per_follower.append(math.degrees(turned) / sum(math.hypot(*d) for d in legs))
    return sum(per_follower) / len(per_follower)


def children_alive(marker: str) -> list[str]:
    r = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True)
    return [line for line in r.stdout.splitlines() if marker in line and "ps -eo" not in line]


def test_demo_runs_the_paper_scenario_to_the_goal(tmp_path):
    out = tmp_path / "demo"
    t0 = time.monotonic()
    r = subprocess.run(PY + ["demo", "--out", str(out), "--speedup", DEMO_SPEEDUP], capture_output=True, text=True,
                       timeout=240, cwd=tmp_path)
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stderr[-3000:] + (out / "service.log").read_text()[-2000:]
    assert "usvlink demo:" in r.stderr  # progress lines
    assert not children_alive(str(out)), "demo left children behind"
    m = json.loads((out / "metrics.json").read_text())
    assert m["reached_goal"] is True and m["emulator_contacts"] == 0, m.get("emulator")
    for name in ("trajectories.png", "snapshots.png", "speeds.png", "slot_errors.png"):
        assert (out / name).stat().st_size > 10_000
    emu = json.loads((out / "emulator" / "emulator-summary.json").read_text())
    assert emu["contacts_total"] == 0
    # every boat ended in HOLD (the service's stop), armed, near its slot at the goal
    steps = steps_of(out / "run")
    last = steps[-1]
    assert last["leader_at_goal"] and any("station keeping" in e["event"] for s in steps for e in s["events"])
    # the obstacles stay in the log to its last line (the figures draw the last step's scene)
    assert len(obstacles_per_step(steps)[-1]) == 3
    for k, b in enumerate(emu["boats"]):
        assert b["final"]["mode"] == "HOLD", b
        sx, sy = last["slots"][k]
        near = math.hypot(b["final"]["x_m"] - sx, b["final"]["y_m"] - sy)
        assert near < NEAR_SLOT_M, (b["id"], b["final"], (sx, sy))
    # every tick commanded every boat (velocity targets while underway, or a heading where the planner
    # holds a boat still; positions at the goal)
    underway = [s for s in steps if s["phase"] == "underway"]
    assert len(underway) > 300
    assert all(len(s["commands"]) == 6 and all(c[0] in ("velocity", "heading") for c in s["commands"].values())
               for s in underway)
    # followers do not weave: their tracks turn about 6-9 deg per metre on the way (16 when the planner
    # turned from its own headings instead of the measured ones)
    assert track_turning_deg_per_m(underway) < 12.0
    # the service's summary: telemetry-driven ticks, latency, nothing dropped
    summary = json.loads((out / "run" / "summary.json").read_text())
    assert summary["latency_ms"]["p50"] < 20 and summary["links"]["usv3"]["bad_frames"] == 0
    # a tlog per vessel that pymavlink's mavlogdump reads
    for vid in ("usv0", "usv5"):
        dump = mavlogdump(out / "run" / "tlogs" / f"{vid}.tlog")
        assert dump.count("GLOBAL_POSITION_INT") > 100 and dump.count("SET_POSITION_TARGET_GLOBAL_INT") > 100
        assert "HEARTBEAT" in dump
    # `usvlink report RUN_DIR` makes the same metrics and figures as `usvlink sim`
    rep = subprocess.run(PY + ["report", str(out / "run")], capture_output=True, text=True, timeout=120)
    assert rep.returncode == 0, rep.stderr
    m2 = json.loads((out / "run" / "metrics.json").read_text())
    assert m2["reached_goal"] and m2["iterations"] == m["iterations"]
    assert (out / "run" / "trajectories.png").is_file()
    print(f"demo wall time {wall:.1f} s")


def split_config(tmp_path: Path) -> Path:
    """configs/fleet.yaml with free ports, a straight run east through two waypoints, no static obstacles,
    the GCS failsafe on, MAVLink 2 signing on, and the operator taking usv5 over (HOLD) at t = 25 s."""
    cfg_path = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    data = yaml.safe_load(cfg_path.read_text())
    data["mission"].pop("goal")
    data["mission"]["waypoints"] = [{"x_m": 60.0, "y_m": 0.0}, {"x_m": 90.0, "y_m": 0.0}]
    data["obstacles"] = []
    emu = data.setdefault("emulator", {})
    emu["faults"] = [{"kind": "takeover", "at_s": 25.0, "vessels": ["usv5"], "mode": "HOLD"}]
    # the GCS failsafe on: heartbeats paced by the wall clock would trip it at 10x (1 Hz = 0.1 Hz sim)
    emu["params"] = {"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 3.0}
    # MAVLink 2 signing on every link: the emulator (same key file) rejects anything unsigned
    key = tmp_path / "mavlink.key"
    key.write_text(bytes(range(100, 132)).hex())
    data["mavlink"]["signing_key_file"] = str(key)
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_fleet(cfg_path)
    return cfg_path


def test_two_processes_one_formation_with_injected_obstacle_and_takeover(tmp_path):
    cfg_path = split_config(tmp_path)
    cfg = load_fleet(cfg_path)
    port_a = cfg.zenoh.listen[0]
    port_b = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    procs = []
    try:
        emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg_path), "--speedup", SPEEDUP, "--quiet",
                                     "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL)
        procs.append(emu)
        a = subprocess.Popen(PY + ["fleet", "--config", str(cfg_path), "--vessels", "usv0,usv1", "--speedup", SPEEDUP,
                                   "--out", str(tmp_path / "a"), "--exit-at-goal", "--quiet",
                                   "--status-file", str(tmp_path / "a.status")],
                             stderr=open(tmp_path / "a.err", "w"))
        procs.append(a)
        b = subprocess.Popen(PY + ["fleet", "--config", str(cfg_path), "--vessels", "usv2,usv3,usv4,usv5",
                                   "--speedup", SPEEDUP, "--out", str(tmp_path / "b"), "--exit-at-goal", "--quiet",
                                   "--zenoh-listen", port_b, "--zenoh-connect", port_a],
                             stderr=open(tmp_path / "b.err", "w"))
        procs.append(b)
        frame = LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)

        def obstacle_add(x_m, y_m, radius_m, ttl_s, oid):
            lat, lon = frame.to_global(x_m, y_m)
            return subprocess.run(PY + ["obstacle", "add", "--config", str(cfg_path), "--lat", f"{lat * 1e-7:.8f}",
                                        "--lon", f"{lon * 1e-7:.8f}", "--radius-m", str(radius_m), "--ttl-s",
                                        str(ttl_s), "--id", oid, "--zenoh-connect", port_a, "--zenoh-connect", port_b,
                                        "--repeat-s", "0.3"], capture_output=True, text=True, timeout=60)

        def leader_to_goal():
            try:
                return json.loads((tmp_path / "a.status").read_text()).get("leader_to_goal_m")
            except (OSError, ValueError):
                return None

        deadline = time.monotonic() + LOADED_S
        while not (tmp_path / "a.status").exists():  # A is up, its bus open
            assert time.monotonic() < deadline and a.poll() is None, "process A never reported"
            time.sleep(0.02)
        # how long the CLI takes to publish on this machine now, with a small obstacle far off the route: the
        # rock (40 m ahead of the leader when the CLI is quick) goes out early enough that it never lands on a
        # boat (refused), however slow the CLI is to start; the leader drives 15 m a wall second
        t0 = time.monotonic()
        warm = obstacle_add(45.0, 300.0, 1, 1, "far")
        assert warm.returncode == 0, warm.stderr
        ahead_m = 15.0 * 1.5 * (time.monotonic() - t0) + 12.0
        # the leader (x = 90 m - its distance to the goal) under way, at x 5 m, or sooner for a slow CLI
        publish_at_m = min(85.0, 90.0 - max(0.5, 45.0 - ahead_m))
        while (d := leader_to_goal()) is None or d > publish_at_m:
            assert time.monotonic() < deadline and a.poll() is None, "leader never got under way"
            time.sleep(0.02)
        t_cli = time.time()
        inj = obstacle_add(45.0, 0.0, 3, 3, "rock")  # for 3 s (30 vessel s)
        t_cli_end = time.time()
        assert inj.returncode == 0, inj.stderr
        assert a.wait(120) == 0, (tmp_path / "a.err").read_text()[-3000:]
        assert b.wait(60) == 0, (tmp_path / "b.err").read_text()[-3000:]
        emu.send_signal(signal.SIGINT)
        emu.wait(20)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    sa, sb = steps_of(tmp_path / "a"), steps_of(tmp_path / "b")
    # each process commands only its own vessels; B steers its followers from the leader's bus state
    assert all(set(s["commands"]) <= {"usv0", "usv1"} for s in sa)
    assert all(set(s["commands"]) <= {"usv2", "usv3", "usv4", "usv5"} for s in sb)
    underway_b = [s for s in sb if s["phase"] == "underway"]
    assert len(underway_b) > 200 and sum(s["status"]["usv0"] == "row" for s in underway_b) > 0.95 * len(underway_b)
    assert sum(s["status"]["usv2"] == "row" for s in sa if s["phase"] == "underway") > 200  # and A sees B's boats

    # waypoints goal by goal: A advances, B follows the formation's goal index
    for steps in (sa, sb):
        idx = [s["goal_index"] for s in steps if s["phase"] == "underway"]
        assert idx[0] == 0 and idx[-1] == 1 and idx == sorted(idx)
        assert {tuple(s["goal"]) for s in steps} == {(60.0, 0.0), (90.0, 0.0)}
    assert any("waypoint 1 of 2 reached" in e["event"] for s in sa for e in s["events"])

    # the injected rock: in both planners within the CLI's run, avoided, gone after its TTL
    for steps in (sa, sb):
        with_rock = [s for s, obs in zip(steps, obstacles_per_step(steps))
                     if any(abs(o[0] - 45) < 0.1 and abs(o[1]) < 0.1 and o[2] == 3 for o in obs)]
        assert with_rock, "the injected obstacle never reached the planner"
        first, last = with_rock[0]["wall_unix"], with_rock[-1]["wall_unix"]
        assert t_cli <= first <= t_cli_end + 0.05, (t_cli, first, t_cli_end)
        assert 2.5 < last - first < 3.3, (first, last)
        assert steps[-1]["wall_unix"] > last + 0.5  # it expired while the run went on
        rock_clear = min(math.hypot(s["positions"][k][0] - 45, s["positions"][k][1]) - 3
                         for s in with_rock for k in range(6) if s["positions"][k][0] is not None)
        assert rock_clear > 0.4, rock_clear  # while it was there, no boat centre came within half a hull of it

    # the takeover: usv5 hands-off in B, never commanded again, an obstacle for A too
    take = next(s for s in sb for e in s["events"] if e.get("vessel") == "usv5" and "hands-off" in e["event"])
    assert all("usv5" not in s["commands"] for s in sb if s["i"] >= take["i"])
    late_a = [s for s in sa if s["wall_unix"] > take["wall_unix"] + 0.3 and s["phase"] == "underway"]
    assert late_a and all(s["status"]["usv5"].startswith("peer-") for s in late_a)
    x5, y5 = late_a[-1]["positions"][5]
    assert any(math.hypot(o[0] - x5, o[1] - y5) < 1.0 for o in obstacles_per_step(sa)[sa.index(late_a[-1])])
    # the others carried on to the goal and keep station in their slots
    emu_s = json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())
    assert emu_s["contacts_total"] == 0, emu_s["contacts"]
    final = {bt["id"]: bt["final"] for bt in emu_s["boats"]}
    for bt in emu_s["boats"]:  # every link was signed, the boats accepted our signatures and we theirs
        assert bt["signing"] and bt["link"]["signing_rejected"] == 0 and bt["link"]["rx_messages"] > 100, bt
    for run in ("a", "b"):
        links = json.loads((tmp_path / run / "summary.json").read_text())["links"]
        assert all(lk["bad_frames"] == 0 and lk["rx_messages"] > 500 for lk in links.values()), links
    # vessel-clock heartbeats kept the GCS failsafe quiet: no boat fell to HOLD by itself while driven
    # (boats of the process that exits first do trip it while the other still runs: the failsafe working)
    hands_off = [(e["vessel"], e["event"]) for s in sa + sb for e in s["events"] if "hands-off" in e["event"]]
    assert [v for v, _ in hands_off] == ["usv5"], hands_off
    assert final["usv5"]["mode"] == "HOLD"
    for k, vid in enumerate(["usv0", "usv1", "usv2", "usv3", "usv4"]):
        steps = sa if k < 2 else sb
        sx, sy = steps[-1]["slots"][k]
        assert math.hypot(final[vid]["x_m"] - sx, final[vid]["y_m"] - sy) < NEAR_SLOT_M, (vid, final[vid], (sx, sy))
        assert final[vid]["mode"] == "HOLD"


def obstacles_per_step(steps: list[dict]) -> list[list]:
    """The obstacle list in force at each step (the run log repeats it only when it changes)."""
    out, current = [], []
    for s in steps:
        if s.get("obstacles") is not None:
            current = s["obstacles"]
        out.append(current)
    return out


def failsafe_config(tmp_path: Path) -> Path:
    """configs/fleet.yaml with free ports, a straight run east, no obstacles, the GCS failsafe on (HOLD
    FS_GCS_TIMEOUT 3 s + FS_TIMEOUT 1.5 s after our last heartbeat), usv3's and usv4's links down for 8 s,
    and the operator switching usv4 to MANUAL while its failsafe holds it."""
    cfg_path = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    data = yaml.safe_load(cfg_path.read_text())
    data["mission"]["goal"] = {"x_m": 80.0, "y_m": 0.0}
    data["obstacles"] = []
    data["zenoh"]["enabled"] = False
    emu = data.setdefault("emulator", {})
    emu["params"] = {"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 3.0}
    emu["faults"] = [{"kind": "link-drop", "at_s": 12.0, "duration_s": 8.0, "vessels": ["usv3", "usv4"]},
                     {"kind": "takeover", "at_s": 18.0, "vessels": ["usv4"], "mode": "MANUAL"}]
    cfg_path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_fleet(cfg_path)
    return cfg_path


def test_gcs_failsafe_recovers_to_guided_and_a_takeover_is_never_undone(tmp_path):
    """The boats' own GCS failsafe (HOLD) is not a takeover: once our heartbeats reach them again the
    service asks for GUIDED and they rejoin. Twice: usv3's link drops while under way (the failsafe's
    STATUSTEXT is lost with it), and at the goal the whole service is paused (SIGSTOP) so every boat's
    failsafe trips (at the goal: position targets never expire, so the pause does not leave boats
    driving on their last velocity). usv4 is switched to MANUAL by the operator during its failsafe:
    hands-off for good."""
    cfg_path = failsafe_config(tmp_path)
    status = tmp_path / "svc.status"
    control = free_port()
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg_path), "--speedup", SPEEDUP, "--quiet",
                                 "--out", str(tmp_path / "emu"), "--control-port", str(control)],
                           stderr=subprocess.DEVNULL)
    svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg_path), "--speedup", SPEEDUP, "--out",
                                 str(tmp_path / "run"), "--max-duration-s", "300", "--quiet",
                                 "--status-file", str(status)],
                           stderr=open(tmp_path / "svc.err", "w"))

    def wait_status(cond, what, timeout=90):
        deadline = time.monotonic() + timeout
        while True:
            assert time.monotonic() < deadline and svc.poll() is None, (what, (tmp_path / "svc.err").read_text())
            try:
                st = json.loads(status.read_text())
            except (OSError, ValueError):
                st = {}
            if st and cond(st):
                return st
            time.sleep(0.05)

    try:
        wait_status(lambda st: st["phase"] == "at-goal", "at the goal")
        t_pause = time.time()
        svc.send_signal(signal.SIGSTOP)
        try:  # paused until every boat it steers is in its GCS failsafe (FS_GCS_TIMEOUT + FS_TIMEOUT = 4.5 s)
            wait_for_emulator(control, lambda st: all(b["gcs_failsafe"] for b in st["boats"] if b["id"] != "usv4"),
                              "every boat in its GCS failsafe")
        finally:
            svc.send_signal(signal.SIGCONT)
        wait_for_emulator(control, lambda st: all(b["mode"] == "GUIDED" and not b["gcs_failsafe"]
                                                  for b in st["boats"] if b["id"] != "usv4"),
                          "every boat but usv4 back in GUIDED")
        t_back = time.time()
        back = wait_status(lambda st: st["time_unix"] > t_back and all(
            st["vessels"][v]["phase"] == "active" for v in ("usv0", "usv1", "usv2", "usv3", "usv5")),
            "the service steering them again")
        steered = ("usv0", "usv1", "usv2", "usv3", "usv5")

        def at_their_slots() -> bool:  # in the run log's newest step (written line by line)
            last = steps_of(tmp_path / "run")[-1]
            return all(math.dist(last["positions"][int(v[3])], last["slots"][int(v[3])]) < NEAR_SLOT_M - 0.5
                       for v in steered)

        # back at their slots (a boat coming back from its failsafe takes a loaded machine a while), then
        # 10 vessel seconds there
        at = wait_status(lambda st: st["vessel_s"] >= back["vessel_s"] + 10.0 and at_their_slots(),
                         "every boat steered back within 2.5 m of its slot", timeout=240)
        wait_status(lambda st: st["vessel_s"] >= at["vessel_s"] + 10.0, "10 vessel seconds at the slots")
        stop_fleet_then_emulator(svc, emu, tmp_path / "svc.err")
    finally:
        for p in (svc, emu):
            if p.poll() is None:
                p.kill()
    steps = steps_of(tmp_path / "run")
    events = [(s["i"], s["wall_unix"], e.get("vessel"), e["event"]) for s in steps for e in s["events"]]

    def of(vid, text, after=0.0):
        return [e for e in events if e[2] == vid and text in e[3] and e[1] >= after]

    # usv3: failsafe (seen after the link came back), cleared, GUIDED again; uncommanded meanwhile
    fs3, back3 = of("usv3", "GCS failsafe"), of("usv3", "failsafe cleared: back in GUIDED")
    assert fs3 and back3 and fs3[0][0] <= back3[0][0], events
    in_fs = [s for s in steps if s["status"]["usv3"] == "failsafe"]
    assert in_fs and all("usv3" not in s["commands"] for s in in_fs)
    assert any("usv3" in s["commands"] for s in steps if s["i"] > back3[0][0])
    # the pause: every boat but usv4 fell to its failsafe by itself, and came back to GUIDED
    for vid in ("usv0", "usv1", "usv2", "usv3", "usv5"):
        assert of(vid, "GCS failsafe", t_pause) and of(vid, "failsafe cleared", t_pause), (vid, events)
    # usv4: the operator's MANUAL during its failsafe is never undone
    off4 = of("usv4", "hands-off")
    assert off4 and not of("usv4", "failsafe cleared"), events
    assert all("usv4" not in s["commands"] for s in steps if s["i"] >= off4[0][0])
    hands_off = [e[2] for e in events if "hands-off" in e[3]]
    assert hands_off == ["usv4"], events
    # the formation reached the goal and its boats keep station in their slots; nobody touched
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["at_goal"] and summary["links"]["usv4"]["phase"] == "hands-off"
    assert all(summary["links"][v]["phase"] == "active" for v in ("usv0", "usv1", "usv2", "usv3", "usv5"))
    emu_s = json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())
    assert emu_s["contacts_total"] == 0, emu_s["contacts"]
    final = {bt["id"]: bt["final"] for bt in emu_s["boats"]}
    # nothing went to usv4 after its hands-off but heartbeats (the tlog holds what we sent too)
    from pymavlink import mavutil

    tlog = mavutil.mavlink_connection(str(tmp_path / "run" / "tlogs" / "usv4.tlog"))
    sent_after = []
    while (m := tlog.recv_match(type=["COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT", "SET_MODE"])) is not None:
        if m._timestamp > off4[0][1]:
            sent_after.append(m.get_type())
    assert sent_after == [], sent_after
    last = steps[-1]
    for k, vid in enumerate(["usv0", "usv1", "usv2", "usv3", "usv5"]):
        k = int(vid[3])
        sx, sy = last["slots"][k]
        assert math.hypot(final[vid]["x_m"] - sx, final[vid]["y_m"] - sy) < NEAR_SLOT_M, (vid, final[vid], (sx, sy))
        assert final[vid]["mode"] == "HOLD"
