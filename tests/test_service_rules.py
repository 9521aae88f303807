"""`usvlink fleet` as a real process against three scripted pymavlink boats (real UDP on loopback):
start-up report and arm retry, the service's MAVLink identity and streams, garbage datagrams,
a sysid not in the config, hands-off, stale and rejoin, a lost follower, SIGTERM -> HOLD."""
from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import sys
import time

import pytest
import yaml

from conftest import REPO, free_port_block, stop_fleet_then_emulator
from mavboat import ScriptedBoat
from usvlink.mavlink.wire import new_mav
from usvlink.steering import lead_gain

MAV_CMD_DO_SET_MODE = 176
TARGET = "SET_POSITION_TARGET_GLOBAL_INT"
HOLD, GUIDED, MANUAL = 4, 15, 0


def fleet_yaml(tmp_path, base: int) -> str:
    cfg = {
        "fleet": "rules",
        "origin": {"lat_deg": -35.363261, "lon_deg": 149.165230},
        "control_rate_hz": 10,
        "planner": "paper",
        "formation": {"shape": "line-abreast", "spacing_m": 4.0},
        "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 60},
        "vessels": [{"id": f"usv{i}", "link": f"udpout:127.0.0.1:{base + i}", "sysid": i + 1} for i in range(3)],
        "mission": {"goal": {"x_m": 500.0, "y_m": 0.0}},
        "mavlink": {"telemetry_timeout_s": 1.0, "command_timeout_s": 0.3},
        "startup": {"wait_timeout_s": 30},
        "zenoh": {"enabled": False},
        "position_check": {"max_accel_mps2": 20.0},  # the scripted boats take a new velocity at once
    }
    p = tmp_path / "fleet.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return str(p)


def wait_for(cond, timeout, what):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def wait_vessel_seconds(status, seconds: float, what: str) -> None:
    """``seconds`` more on the boats' clock, as the service's status file counts them: under load the
    emulator's clock runs slower than its speed-up, so wall seconds would be a guess."""
    start = status()["vessel_s"]
    wait_for(lambda: status().get("vessel_s", start) >= start + seconds, 120, what)


def test_operator_rules_against_scripted_boats(tmp_path):
    base = free_port_block(3)
    cfg = fleet_yaml(tmp_path, base)
    out = tmp_path / "run"
    err = (tmp_path / "stderr.txt").open("w")
    status = tmp_path / "status.json"
    svc = subprocess.Popen([sys.executable, "-m", "usvlink.cli", "fleet", "--config", cfg, "--out", str(out),
                            "--status-file", str(status)],
                           stderr=err, stdout=subprocess.DEVNULL, cwd=REPO)
    boats = []
    try:
        # no boat yet: the start-up report names what is missing
        wait_for(lambda: "usv0: no heartbeat" in (tmp_path / "stderr.txt").read_text(), 60, "the start-up report")
        # followers in their line-abreast slots, heading east (ATTITUDE yaw = 90 deg compass)
        boats = [ScriptedBoat(base, 1, 0, 0, refuse_arms=1, fix_after_s=3.0).start(),
                 ScriptedBoat(base + 1, 2, 0, 4, refuse_arms=0).start(),
                 ScriptedBoat(base + 2, 3, 0, -4, refuse_arms=0).start()]
        boats[1].intruder = new_mav(7, 1)  # a system not in the config, on usv1's link
        for b in boats:
            b.garbage = True
        wait_for(lambda: all(b.received("SET_POSITION_TARGET_GLOBAL_INT") for b in boats), 60, "velocity targets")
        assert svc.poll() is None

        # the health status for Docker's HEALTHCHECK (usvlink.health)
        time.sleep(1.1)
        health = subprocess.run([sys.executable, "-m", "usvlink.health", "--file", str(status), "--max-age-s", "3"],
                                capture_output=True, text=True, timeout=30)
        assert health.returncode == 0, health.stderr
        st = json.loads(status.read_text())
        assert st["state"] == "running" and st["vessels"]["usv0"]["phase"] == "active" and st["ticks"] > 0

        # the leader refused one normal arm ("EKF not ready"), the service retried; never forced
        arms = [m for m in boats[0].received("COMMAND_LONG") if m.command == 400]
        assert len(arms) >= 2 and all(m.param2 == 0 for m in arms)
        assert all(b.armed and b.mode == GUIDED for b in boats)
        # identity, heartbeat, message intervals
        hb = boats[0].received("HEARTBEAT")
        assert hb and all((m.get_srcSystem(), m.get_srcComponent()) == (255, 191) for m in hb)
        intervals = [m for m in boats[0].received("COMMAND_LONG") if m.command == 511]
        assert sorted({int(m.param1) for m in intervals}) == [30, 33] and all(m.param2 == 100_000 for m in intervals)

        # streaming: velocity-only targets at about the control rate
        t_a = time.monotonic()
        time.sleep(1.0)
        vel = [m for m in boats[0].received("SET_POSITION_TARGET_GLOBAL_INT", t_a)]
        assert 6 <= len(vel) <= 14 and all(m.type_mask == 3559 for m in vel)
        assert vel[-1].vy > 0.5  # the leader heads east (MAVLink vy is east)

        # hands-off: someone switches usv1 to MANUAL; it is never commanded again
        boats[1].mode = MANUAL
        boats[1].vx = boats[1].vy = 0.0
        t_takeover = time.monotonic()
        # stale: usv2 goes silent for 2.5 s, then comes back
        t_silent, t_back = boats[2].go_silent(2.5)
        time.sleep(2.0)
        after = boats[1].received("SET_POSITION_TARGET_GLOBAL_INT", t_takeover + 1.2)  # next heartbeat + a tick
        assert after == [], "a vessel taken over by the operator was commanded again"
        assert not [m for m in boats[1].received("COMMAND_LONG", t_takeover + 1.2)]
        # the stale follower: uncommanded while silent (after the 1 s timeout), commanded again when back
        assert boats[2].timed(TARGET, t_silent + 1.3, t_back) == [], "a stale vessel was commanded"
        assert len(boats[2].received("SET_POSITION_TARGET_GLOBAL_INT", t_back + 0.5)) >= 5, "did not rejoin"
        # a lost follower does not stop the others: the leader was steered all along
        gaps = [t for t, _ in boats[0].timed(TARGET, t_takeover)]
        assert len(gaps) > 30 and max(b - a for a, b in zip(gaps, gaps[1:])) < 0.5

        # the leader lost: the remaining follower holds station where it is (position targets), then resumes
        t_lost, t_found = boats[0].go_silent(2.0)
        time.sleep(1.0)
        assert any(m.type_mask == 3580 for _, m in boats[2].timed(TARGET, t_lost, t_found + 0.3))
        assert all(m.type_mask == 3580 for _, m in boats[2].timed(TARGET, t_lost + 1.3, t_found))  # no velocity
        resumed = boats[2].received("SET_POSITION_TARGET_GLOBAL_INT", t_found + 0.5)
        assert len(resumed) >= 3 and all(m.type_mask == 3559 for m in resumed)

        # SIGTERM: every commanded vessel to HOLD, exit 0 within 2 s; the hands-off one is left alone
        t_term = time.monotonic()
        svc.send_signal(signal.SIGTERM)
        rc = svc.wait(5)
        took = time.monotonic() - t_term
        assert rc == 0 and took < 2.0, (rc, took)
        for b in (boats[0], boats[2]):
            holds = [m for m in b.received("COMMAND_LONG", t_term) if m.command == MAV_CMD_DO_SET_MODE]
            assert holds and holds[0].param2 == HOLD
            assert b.mode == HOLD
        assert boats[1].mode == MANUAL and not boats[1].received("COMMAND_LONG", t_takeover + 1.2)
    finally:
        if svc.poll() is None:
            svc.kill()
        for b in boats:
            b.stop()
        err.close()
    stderr = (tmp_path / "stderr.txt").read_text()
    assert "usv0: no heartbeat" in stderr and "no GPS fix" in stderr, stderr[:2000]
    assert "Traceback" not in stderr

    # the sysid not in the config was never addressed, and its messages were counted and ignored
    for b in boats:
        for kind in ("COMMAND_LONG", "SET_POSITION_TARGET_GLOBAL_INT"):
            assert all(m.target_system == b.sysid for m in b.received(kind))
    summary = json.loads((out / "summary.json").read_text())
    links = summary["links"]
    assert links["usv1"]["foreign_messages"] > 10
    assert all(links[v]["bad_frames"] > 10 for v in ("usv0", "usv1", "usv2"))
    assert links["usv1"]["phase"] == "hands-off" and "MANUAL" in links["usv1"]["hands_off_reason"]
    events = " | ".join(e["event"] for e in summary["events"])
    assert "hands-off" in events and "stale" in events and "fresh again" in events
    assert "leader lost" in events and "leader back" in events

    # the run log: the hands-off boat is an obstacle at its position, the stale one while it was stale
    steps = [json.loads(line) for line in (out / "run.jsonl").read_text().splitlines()[1:]]
    steps = [s for s in steps if s["kind"] == "step"]
    late = steps[-5]
    assert late["status"]["usv1"] == "hands-off" and "usv1" not in late["commands"]
    obstacles = None
    for s in steps:
        if s.get("obstacles") is not None:
            obstacles = s["obstacles"]
        if s["status"]["usv1"] == "hands-off":
            break
    x1, y1 = late["positions"][1]
    assert any(abs(o[0] - x1) < 0.5 and abs(o[1] - y1) < 0.5 for o in obstacles)
    assert any(s["status"]["usv2"] == "stale" for s in steps)
    assert all("usv2" not in s["commands"] for s in steps if s["status"]["usv2"] == "stale")


def steer_until(cfg, out, boats: list, until, what: str, timeout: float = 90) -> None:
    """`usvlink fleet` on cfg against the scripted boats (started here) until ``until()``; then SIGTERM,
    which must end it with status 0; the boats are stopped, keeping what they received."""
    svc = subprocess.Popen([sys.executable, "-m", "usvlink.cli", "fleet", "--config", str(cfg), "--out", str(out),
                            "--quiet"], stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL, cwd=REPO)
    for b in boats:
        b.start()
    try:
        wait_for(until, timeout, what)
        svc.send_signal(signal.SIGTERM)
        assert svc.wait(10) == 0
    finally:
        svc.kill()
        for b in boats:
            b.stop()


def run_to_goal(cfg, out, base: int, follower_xy) -> list:
    """`usvlink fleet --exit-at-goal` against a scripted leader at (0, 0) and follower at ``follower_xy``;
    asserts exit 0 and returns the (stopped) boats with what they received."""
    boats = [ScriptedBoat(base, 1, 0, 0, refuse_arms=0).start(), ScriptedBoat(base + 1, 2, *follower_xy, refuse_arms=0).start()]
    try:
        r = subprocess.run([sys.executable, "-m", "usvlink.cli", "fleet", "--config", str(cfg), "--out", str(out),
                            "--exit-at-goal", "--quiet"], capture_output=True, text=True, timeout=90, cwd=REPO)
    finally:
        for b in boats:
            b.stop()
    assert r.returncode == 0, r.stderr
    return boats


@pytest.mark.parametrize("station_keeping,mode", [("loiter", 5), ("hold", HOLD)])
def test_station_keeping_by_mode_at_the_goal(tmp_path, station_keeping, mode):
    """At the final goal with station_keeping: loiter (or hold), every boat is put in LOITER (HOLD), our
    own hand: not hands-off; --exit-at-goal then stops the service, which puts them in HOLD."""
    base = free_port_block(2)
    data = yaml.safe_load(open(fleet_yaml(tmp_path, base)))
    data["vessels"] = data["vessels"][:2]
    data["mission"] = {"goal": {"x_m": 4.0, "y_m": 0.0}, "station_keeping": station_keeping, "arrival_radius_m": 1.0}
    cfg = tmp_path / "loiter.yaml"
    cfg.write_text(yaml.safe_dump(data))
    boats = run_to_goal(cfg, tmp_path / "run", base, follower_xy=(0, 4))
    for b in boats:
        modes = [int(m.param2) for m in b.received("COMMAND_LONG") if m.command == MAV_CMD_DO_SET_MODE]
        assert modes[-2:] == [mode, HOLD], modes  # LOITER/HOLD at the goal, HOLD at the stop
        # after the station mode nothing but the stop's HOLD: no targets in LOITER or HOLD
        t_station = next(t for t, m in b.timed("COMMAND_LONG") if m.command == MAV_CMD_DO_SET_MODE and m.param2 == mode)
        assert not b.timed(TARGET, t_station + 0.05)
        assert b.received("SET_POSITION_TARGET_GLOBAL_INT")
    assert boats[0].x > 2.5  # the leader did drive towards the goal
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["at_goal"] and summary["stop_reason"] == "at goal"
    assert all(v["phase"] == "station" for v in summary["links"].values())


def serve_two_boats_in_process(tmp_path, max_duration_s: float) -> tuple:
    """`usvlink.service.main` in this process (a test may patch the planner) on the rules config's first
    two vessels, against scripted boats at (0, 0) and (0, 4); (exit status, the stopped boats)."""
    import argparse

    from usvlink import service

    base = free_port_block(2)
    data = yaml.safe_load(open(fleet_yaml(tmp_path, base)))
    data["vessels"] = data["vessels"][:2]
    cfg = tmp_path / "two.yaml"
    cfg.write_text(yaml.safe_dump(data))
    boats = [ScriptedBoat(base, 1, 0, 0, refuse_arms=0).start(), ScriptedBoat(base + 1, 2, 0, 4, refuse_arms=0).start()]
    args = argparse.Namespace(config=str(cfg), vessels=None, out=str(tmp_path / "run"), speedup=1.0, quiet=True,
                              exit_at_goal=False, max_duration_s=max_duration_s, status_file=None,
                              zenoh_listen=None, zenoh_connect=None)
    try:
        return service.main(args), boats
    finally:
        for b in boats:
            b.stop()


def test_fatal_error_still_puts_every_commanded_vessel_in_hold(tmp_path, monkeypatch, caplog):
    """A crash inside the control loop (here: the planner raises) ends with HOLD to every boat, exit 1."""
    from usvlink import planner

    calls = {"n": 0}
    real_step = planner.step

    def failing_step(*a, **kw):
        calls["n"] += 1
        if calls["n"] > 10:
            raise RuntimeError("planner bug")
        return real_step(*a, **kw)

    monkeypatch.setattr(planner, "step", failing_step)
    rc, boats = serve_two_boats_in_process(tmp_path, 30.0)
    assert rc == 1 and calls["n"] == 11
    assert "planner bug" in caplog.text and any(r.levelname == "CRITICAL" for r in caplog.records)
    for b in boats:
        assert b.received("SET_POSITION_TARGET_GLOBAL_INT")
        modes = [int(m.param2) for m in b.received("COMMAND_LONG") if m.command == MAV_CMD_DO_SET_MODE]
        assert modes[-1] == HOLD and b.mode == HOLD
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stop_reason"].startswith("fatal error: RuntimeError")


def test_a_follower_far_from_its_station_is_steered_there_not_sent_a_position_target(tmp_path):
    """ArduRover drives to a position target in a straight line, through anything: at the goal a
    follower still far from its station keeps getting the planner's velocity targets, and a position
    target only once it can coast to a stop half a metre inside its hold disc (boat.hold_radius_m: 1.5 m
    for these skid boats)."""
    base = free_port_block(2)
    data = yaml.safe_load(open(fleet_yaml(tmp_path, base)))
    data["vessels"] = data["vessels"][:2]
    data["mission"] = {"goal": {"x_m": 3.0, "y_m": 0.0}, "station_keeping": "position", "arrival_radius_m": 1.0}
    cfg = tmp_path / "far.yaml"
    cfg.write_text(yaml.safe_dump(data))
    # the follower starts 12 m behind its slot (line-abreast: 4 m to the leader's left)
    boats = run_to_goal(cfg, tmp_path / "run", base, follower_xy=(-12, 4))
    steps = [json.loads(line) for line in (tmp_path / "run" / "run.jsonl").read_text().splitlines()[1:]]
    at_goal = [s for s in steps if s["kind"] == "step" and s["phase"] == "at-goal" and s["positions"][1][0] is not None]
    far = [s for s in at_goal if math.dist(s["positions"][1], s["slots"][1]) > 3.5]
    assert far, "the follower was not far from its station at the leader's arrival"
    assert all(s["commands"]["usv1"][0] == "velocity" for s in far)  # every tick, never a straight-line drive
    held = next(k for k, s in enumerate(at_goal) if s["commands"].get("usv1", ["?"])[0] == "position")
    s = at_goal[held]
    run_out = s["speeds"][1] ** 2 / 2.0  # brake_decel_mps2 1
    assert math.dist(s["positions"][1], s["slots"][1]) + run_out <= 1.0 + 1e-6  # it stops 0.5 m inside its disc
    assert not any(s["commands"].get("usv1", ["?"])[0] == "velocity" for s in at_goal[held:])  # and stays held
    # the leader is held at the goal too, once it has come to a stop inside its disc, and stays held
    kinds = [s["commands"]["usv0"][0] for s in at_goal if "usv0" in s["commands"]]
    first = kinds.index("position")
    assert set(kinds[first:]) == {"position"}
    assert math.dist((boats[1].x, boats[1].y), at_goal[-1]["slots"][1]) < 3.0


def test_a_boat_held_still_is_told_a_heading_turned_from_its_measured_one(tmp_path):
    """A follower facing away from its slot turns on the spot (safe planner: speed 0). A zero velocity
    target would turn it north (Rover's atan2(0, 0)), so it gets heading-only targets; and the planner
    turns from the heading the boat reports, not from the one it planned last tick: this boat never
    turns, so every heading asked for stays within one step's turn (6 deg), led for the autopilot's
    heading controller (x 5.5 at ATC_STR_ANG_P 2.0: 33 deg), of east; planned from the last plan
    it would walk round by 6 deg a tick."""
    base = free_port_block(2)
    data = yaml.safe_load(open(fleet_yaml(tmp_path, base)))
    data["vessels"] = data["vessels"][:2]
    data["planner"] = "safe"
    cfg = tmp_path / "turn.yaml"
    cfg.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    # the follower 6 m ahead of its slot (4 m left of the leader), both heading east
    boats = [ScriptedBoat(base, 1, 0, 0, refuse_arms=0), ScriptedBoat(base + 1, 2, 6, 4, refuse_arms=0)]
    steer_until(cfg, out, boats, lambda: len(boats[1].received(TARGET)) >= 15, "15 targets to the follower")
    headings = [m for m in boats[1].received(TARGET) if m.type_mask == 2559]
    assert len(headings) >= 5
    east = math.pi / 2  # compass
    led = math.radians(6.0) * lead_gain(2.0, 0.1)
    assert all(abs(m.yaw - east) <= led + 1e-5 for m in headings), [m.yaw for m in headings]
    assert any(abs(m.yaw - east) > math.radians(6.0) + 1e-3 for m in headings)  # it asks for a turn, led
    for b in boats:  # no zero-velocity target ever
        assert all(math.hypot(m.vx, m.vy) >= 1e-3 for m in b.received(TARGET) if m.type_mask == 3559)
    steps = [json.loads(line) for line in (out / "run.jsonl").read_text().splitlines()[1:]]
    assert any(s["kind"] == "step" and s["commands"].get("usv1", [""])[0] == "heading" for s in steps)


def radio_failsafe_config(tmp_path, base: int):
    data = yaml.safe_load(open(fleet_yaml(tmp_path, base)))
    data["mission"] = {"goal": {"x_m": 300.0, "y_m": 0.0}}
    data["mavlink"]["telemetry_timeout_s"] = 1.5
    data["vessels"].append({"id": "usv3", "link": f"udpout:127.0.0.1:{base + 3}", "sysid": 4})
    for v, y in zip(data["vessels"], (0.0, 4.0, -4.0, 8.0)):
        v["start"] = {"x_m": 0.0, "y_m": y, "heading_deg": 90.0}
    data["emulator"] = {"params": {"BATT_LOW_VOLT": 10.5, "BATT_LOW_TIMER": 2, "BATT_FS_LOW_ACT": 2}, "faults": [
        # usv1: its safety pilot's RC link lost for 6 s (FS_TIMEOUT 1.5 s later: "Radio Failsafe", HOLD)
        {"kind": "rc-loss", "at_s": 12.0, "duration_s": 6.0, "vessels": ["usv1"]},
        # usv2: the same, but its telemetry link is down when the failsafe acts, so its "Radio Failsafe"
        # is lost: the service sees HOLD and a CRITICAL heartbeat after a link loss, like a GCS failsafe
        {"kind": "link-drop", "at_s": 11.0, "duration_s": 4.0, "vessels": ["usv2"]},
        {"kind": "rc-loss", "at_s": 12.0, "duration_s": 8.0, "vessels": ["usv2"]},
        # usv3: its battery reads 10.1 V (BATT_LOW_VOLT 10.5): 2 s later the battery failsafe, HOLD
        {"kind": "battery-low", "at_s": 12.0, "voltage_v": 10.1, "vessels": ["usv3"]},
    ]}
    p = tmp_path / "radio.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def guided_requests(tlog) -> list[float]:
    """Unix times at which the service asked this vessel for GUIDED (its tlog holds what it sent)."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    out = []
    while (m := log.recv_match(type=["COMMAND_LONG", "SET_MODE"])) is not None:
        if m.get_srcSystem() == 255 and (getattr(m, "command", None) == MAV_CMD_DO_SET_MODE and int(m.param2) == GUIDED
                                         or getattr(m, "custom_mode", None) == GUIDED):
            out.append(m._timestamp)
    return out


@contextlib.contextmanager
def emulate_and_fleet(cfg, tmp_path):
    """`usvlink emulate` and `usvlink fleet` at x10 on one config, as a user starts them: (emulator,
    service, a reader of the service's status file ({} until it is written)); killed on the way out
    if still running."""
    status = tmp_path / "status.json"
    emu = subprocess.Popen([sys.executable, "-m", "usvlink.cli", "emulate", "--config", str(cfg), "--speedup", "10",
                            "--quiet", "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL, cwd=REPO)
    svc = subprocess.Popen([sys.executable, "-m", "usvlink.cli", "fleet", "--config", str(cfg), "--speedup", "10",
                            "--out", str(tmp_path / "run"), "--quiet", "--status-file", str(status)],
                           stderr=open(tmp_path / "svc.err", "w"), cwd=REPO)

    def st():
        try:
            return json.loads(status.read_text())
        except (OSError, ValueError):
            return {}

    try:
        yield emu, svc, st
    finally:
        for p in (svc, emu):
            if p.poll() is None:
                p.kill()


def test_a_radio_failsafe_is_hands_off_naming_it_and_never_asked_for_guided_again(tmp_path):
    """The boats' own radio failsafe is not ours to undo: the follower is hands-off for good with a
    reason that names it (not "another hand"), even when its STATUSTEXT was lost with the link and
    only a CRITICAL heartbeat in HOLD was seen (usv2: the service waits as for a GCS failsafe, and
    "Radio Failsafe Cleared" tells it whose failsafe it was); the leader goes on; after the failsafes
    clear, neither follower is asked for GUIDED, and both are still in HOLD at the end. A battery
    failsafe (usv3) is hands-off too, its reason quoting the boat's own words."""
    base = free_port_block(4)
    cfg = radio_failsafe_config(tmp_path, base)
    with emulate_and_fleet(cfg, tmp_path) as (emu, svc, st):
        wait_for(lambda: st().get("vessels", {}).get("usv2", {}).get("phase") == "hands-off", 90, "usv2 hands-off")
        t_clear = time.time()  # both rc-loss faults are over (sim 18 and 20 s) once usv2 is hands-off
        wait_vessel_seconds(st, 10.0, "10 vessel seconds after the clearance")
        assert svc.poll() is None and st()["vessels"]["usv0"]["phase"] == "active"
        stop_fleet_then_emulator(svc, emu, tmp_path / "svc.err")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    events = [e["event"] for e in summary["events"]]
    for vid in ("usv1", "usv2"):
        link = summary["links"][vid]
        assert link["phase"] == "hands-off" and link["hands_off_reason"] == "Radio failsafe put it in HOLD", link
        assert not any("another hand" in e for e in events if vid in e)
    assert not any(e["vessel"] == "usv1" and "GCS failsafe" in e["event"] for e in summary["events"] if "vessel" in e)
    assert any(e.get("vessel") == "usv2" and "GCS failsafe" in e["event"] for e in summary["events"])  # seen as one
    assert summary["links"]["usv0"]["phase"] == "active"
    reason = summary["links"]["usv3"]["hands_off_reason"]
    assert reason.startswith("Battery failsafe put it in HOLD: Battery 1 is low 10.10V used "), reason
    final = {b["id"]: b["final"] for b in json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())["boats"]}
    assert final["usv1"]["mode"] == final["usv2"]["mode"] == final["usv3"]["mode"] == "HOLD"
    assert not final["usv1"]["radio_failsafe"] and final["usv3"]["battery_failsafe"]
    assert final["usv0"]["mode"] == "HOLD" and final["usv0"]["x_m"] > 20  # driven on, HOLD at the stop
    for vid in ("usv1", "usv2", "usv3"):
        asked = guided_requests(tmp_path / "run" / "tlogs" / f"{vid}.tlog")
        assert asked and all(t < t_clear - 0.5 for t in asked), (vid, asked, t_clear)  # only at start-up
    # the leader was steered all along, the hands-off followers not after their failsafe
    steps = [json.loads(x) for x in (tmp_path / "run" / "run.jsonl").read_text().splitlines()[1:]]
    steps = [s for s in steps if s["kind"] == "step"]
    off = [s for s in steps if s["status"]["usv1"] == "hands-off"]
    assert len(off) > 50 and all("usv1" not in s["commands"] and "usv0" in s["commands"] for s in off[:-1])


def test_failsafe_texts_are_parsed_into_kind_and_clearance():
    """ArduRover's failsafe STATUSTEXTs (failsafe.cpp, ekf_check.cpp, AP_BattMonitor.cpp); nothing else."""
    from usvlink.mavlink.link import parse_failsafe_text

    assert parse_failsafe_text("Radio Failsafe") == ("Radio", False)
    assert parse_failsafe_text("Radio Failsafe Cleared") == ("Radio", True)
    assert parse_failsafe_text("GCS Failsafe") == ("GCS", False)
    assert parse_failsafe_text("GCS Failsafe Cleared") == ("GCS", True)
    assert parse_failsafe_text("EKF failsafe") == ("EKF", False)
    assert parse_failsafe_text("EKF failsafe cleared") == ("EKF", True)
    assert parse_failsafe_text("Battery 1 is low 10.20V used 1234 mAh") == ("Battery", False)
    assert parse_failsafe_text("Battery 2 is critical 9.80V used 2000 mAh") == ("Battery", False)
    for other in ("Failsafe - Continuing Auto Mode", "EKF variance", "Arm: EKF not ready", "Radio Failsafe!",
                  "target not received last 3secs, stopping", ""):
        assert parse_failsafe_text(other) is None, other


def test_telemetry_rates_are_asked_for_again_when_positions_come_slowly(tmp_path):
    """A follower streaming at 1 Hz (its autopilot's default) whose first SET_MESSAGE_INTERVAL and all
    its retries are lost: the service sees positions come at ~1 Hz, asks again, and gets 10 Hz."""
    base = free_port_block(2)
    data = yaml.safe_load(open(fleet_yaml(tmp_path, base)))
    data["vessels"] = data["vessels"][:2]
    cfg = tmp_path / "slow.yaml"
    cfg.write_text(yaml.safe_dump(data))
    out = tmp_path / "run"
    slow = ScriptedBoat(base + 1, 2, 0, 4, refuse_arms=0)
    slow.telemetry_period_s = 1.0
    slow.lose_interval_requests = 8  # GLOBAL_POSITION_INT and ATTITUDE, each sent 1 + 3 retries
    boats = [ScriptedBoat(base, 1, 0, 0, refuse_arms=0), slow]
    steer_until(cfg, out, boats, lambda: slow.telemetry_period_s == 0.1, "the follower's stream at 10 Hz")
    asked = [m for m in slow.received("COMMAND_LONG") if m.command == 511 and int(m.param1) == 33]
    assert len(asked) >= 5 and all(m.param2 == 100_000 for m in asked)
    lead = [m for m in boats[0].received("COMMAND_LONG") if m.command == 511]
    assert len(lead) == 2  # the leader's were answered: asked once
    steps = [json.loads(line) for line in (out / "run.jsonl").read_text().splitlines()[1:]]
    events = [e for s in steps for e in s.get("events", [])]
    assert any(e.get("vessel") == "usv1" and "telemetry rates asked for again" in e["event"] for e in events)


def test_an_ekf_failsafe_is_hands_off_naming_it_an_obstacle_and_never_asked_for_guided_again(tmp_path):
    """A follower's EKF variances go bad (the emulator's ekf-fail, sim 12-17 s): about 1 s later Rover's
    EKF failsafe puts it in HOLD ("EKF failsafe", CRITICAL heartbeat). The service puts it hands-off
    with a reason naming the EKF failsafe, never asks it for GUIDED again (not after "EKF failsafe
    cleared" either), and steers the leader and the other follower on, round it as an obstacle."""
    base = free_port_block(3)
    data = yaml.safe_load(radio_failsafe_config(tmp_path, base).read_text())
    data["vessels"] = data["vessels"][:3]  # the leader and two followers, without the radio test's faults
    data["emulator"] = {"faults": [{"kind": "ekf-fail", "at_s": 12.0, "duration_s": 5.0, "vessels": ["usv1"]}]}
    cfg = tmp_path / "ekf.yaml"
    cfg.write_text(yaml.safe_dump(data))
    with emulate_and_fleet(cfg, tmp_path) as (emu, svc, st):
        wait_for(lambda: st().get("vessels", {}).get("usv1", {}).get("phase") == "hands-off", 90, "usv1 hands-off")
        wait_vessel_seconds(st, 10.0, "10 vessel seconds: the fault over (sim 17 s), the failsafe cleared (~18 s)")
        assert svc.poll() is None
        assert st()["vessels"]["usv0"]["phase"] == "active" and st()["vessels"]["usv2"]["phase"] == "active"
        stop_fleet_then_emulator(svc, emu, tmp_path / "svc.err")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    link = summary["links"]["usv1"]
    assert link["phase"] == "hands-off" and link["hands_off_reason"] == "EKF failsafe put it in HOLD", link
    assert not any("another hand" in e["event"] or "GCS failsafe" in e["event"]
                   for e in summary["events"] if e.get("vessel") == "usv1")
    assert summary["links"]["usv0"]["phase"] == summary["links"]["usv2"]["phase"] == "active"
    final = {b["id"]: b["final"] for b in json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())["boats"]}
    assert final["usv1"]["mode"] == "HOLD" and not final["usv1"]["ekf_failsafe"]  # cleared, left in HOLD
    assert final["usv0"]["x_m"] > 15 and final["usv2"]["x_m"] > 15 and final["usv1"]["x_m"] < final["usv0"]["x_m"] - 5
    steps = [json.loads(x) for x in (tmp_path / "run" / "run.jsonl").read_text().splitlines()[1:]]
    steps = [s for s in steps if s["kind"] == "step"]
    idx = next(i for i, s in enumerate(steps) if s["status"]["usv1"] == "hands-off")
    off = steps[idx:-1]  # the last step is the shutdown's
    assert len(off) > 50 and all(s["status"]["usv1"] == "hands-off" for s in off)
    # the others steered on, usv1 never commanded
    assert all("usv1" not in s["commands"] and {"usv0", "usv2"} <= set(s["commands"]) for s in off)
    # usv1 is an obstacle where it is, in every step since (the log repeats the list only when it changes)
    current = next(s["obstacles"] for s in reversed(steps[:idx + 1]) if "obstacles" in s)
    for s in off:
        current = s.get("obstacles", current)
        x, y = s["positions"][1]
        assert any(abs(o[0] - x) < 0.01 and abs(o[1] - y) < 0.01 and o[2] > 0 for o in current), (s["i"], current)
    asked = guided_requests(tmp_path / "run" / "tlogs" / "usv1.tlog")
    assert asked and all(t < off[0]["wall_unix"] for t in asked), (asked, off[0]["wall_unix"])  # start-up only
