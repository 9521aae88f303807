"""The real `usvlink emulate` process, started as a user would, driven over loopback."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest
import yaml

from conftest import REPO, free_port, free_port_block
from emulator_harness import GcsClient, M, wait_for_boat
from emulator_harness import start_emulator as start, stop_emulator as stop
from usvlink.geo import LocalFrame

ORIGIN = (-35.363261, 149.165230)


def test_boats_on_consecutive_ports_with_distinct_sysids_and_sigint_summary(tmp_path):
    base = free_port_block(3)
    cport = free_port()
    proc = start("--boats", "3", "--base-port", str(base), "--speedup", "10", "--control-port", str(cport),
                 out=tmp_path)
    try:
        for i in range(3):
            wait_for_boat(base + i)
        seen = []
        for i in range(3):
            c = GcsClient(base + i, target=i + 1)
            c.heartbeat()
            seen.append(c.wait("HEARTBEAT").get_srcSystem())
            c.close()
        assert seen == [1, 2, 3]
        s = __import__("socket").socket(2, 2)
        s.settimeout(3)
        s.sendto(b'{"cmd": "status"}', ("127.0.0.1", cport))
        status = json.loads(s.recv(65536))
        s.close()
        assert [b["id"] for b in status["boats"]] == ["boat1", "boat2", "boat3"]
        assert [b["x_m"] for b in status["boats"]] == [0.0, -5.0, -10.0]  # the documented default column
    finally:
        err = stop(proc, signal.SIGINT)
    assert "Traceback" not in err
    summary = json.loads((tmp_path / "emulator-summary.json").read_text())
    assert summary["schema"] == "usvlink-emulator-summary/1"
    assert [b["sysid"] for b in summary["boats"]] == [1, 2, 3]
    assert summary["boats"][0]["min_boat_clearance_m"] == pytest.approx(4.0)  # 5 m apart, 1 m hulls
    assert summary["sim_time_s"] > 0 and summary["contacts_total"] == 0


def test_fleet_config_boat_driven_into_an_obstacle_is_logged(tmp_path):
    ports = free_port_block(2)
    tcp_port = free_port(kind=1)
    fleet = {
        "fleet": "t",
        "origin": {"lat_deg": ORIGIN[0], "lon_deg": ORIGIN[1]},
        "vessels": [
            {"id": "lead", "link": f"udpout:127.0.0.1:{ports}", "sysid": 1,
             "start": {"x_m": 0.0, "y_m": 0.0, "heading_deg": 0.0}},
            {"id": "wing", "link": f"tcp:127.0.0.1:{tcp_port}", "sysid": 2,
             "start": {"x_m": 0.0, "y_m": -10.0, "heading_deg": 90.0}},
        ],
        "mission": {"goal": {"x_m": 50.0, "y_m": 0.0}},
        "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 30.0},
        "obstacles": [{"x_m": 12.0, "y_m": 0.0, "radius_m": 2.0}],
        "emulator": {"speedup": 10.0, "boot_delay_s": 0.2, "gps_fix_delay_s": 0.3, "ekf_origin_delay_s": 0.3},
    }
    cfg = tmp_path / "fleet.yaml"
    cfg.write_text(yaml.safe_dump(fleet))
    proc = start("--config", str(cfg), out=tmp_path / "out")
    try:
        wait_for_boat(ports)
        wait_for_boat(tcp_port, tcp=True)
        wing = GcsClient(tcp_port, tcp=True, target=2)
        wing.heartbeat()
        assert wing.wait("HEARTBEAT").get_srcSystem() == 2
        c = GcsClient(ports, target=1)
        c.heartbeat()
        c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=5)
        assert c.arm_ack().result == M.MAV_RESULT_ACCEPTED
        assert c.set_mode_ack(15).result == M.MAV_RESULT_ACCEPTED
        frame = LocalFrame.from_degrees(*ORIGIN)
        lat, lon = frame.to_global(12.0, 0.0)  # straight into the obstacle's centre
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            c.goto(round(lat), round(lon))
            c.poll(0.1)
            if (tmp_path / "out" / "contacts.jsonl").exists() and (tmp_path / "out" / "contacts.jsonl").read_text():
                break
    finally:
        err = stop(proc)
    assert "CONTACT" in err and "lead with obstacles[0]" in err
    summary = json.loads((tmp_path / "out" / "emulator-summary.json").read_text())
    lead, wing_s = summary["boats"]
    assert lead["obstacle_contacts"] >= 1 and lead["min_obstacle_clearance_m"] < 0
    assert wing_s["obstacle_contacts"] == 0 and wing_s["endpoint"] == f"tcp:127.0.0.1:{tcp_port}"
    c0 = summary["contacts"][0]
    assert c0["boat"] == "lead" and c0["with"] == "obstacles[0]" and c0["kind"] == "obstacle"
    assert math.hypot(c0["x_m"] - 12.0, c0["y_m"]) < 2.0 + math.hypot(0.5, 0.4) + 0.2
    line = json.loads((tmp_path / "out" / "contacts.jsonl").read_text().splitlines()[0])
    assert line["boat"] == "lead"


@pytest.mark.parametrize("args,field", [
    (["--boats", "0"], "--boats"),
    ([], "--boats"),
    (["--boats", "1", "--home", "91,0"], "--home"),
    (["--boats", "1", "--speedup", "-1"], "--speedup"),
    (["--boats", "1", "--weather", "stock"], "--weather"),  # stock weather needs a SITL-faithful model
])
def test_bad_arguments_exit_2_with_one_line(args, field):
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "emulate", *args], cwd=REPO,
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_fleet_with_serial_link_is_a_config_error_and_a_busy_port_is_named(tmp_path):
    busy = __import__("socket").socket(2, 2)
    busy.bind(("127.0.0.1", 0))
    port = busy.getsockname()[1]
    base = {"fleet": "t", "mission": {"goal": {"x_m": 1.0, "y_m": 0.0}},
            "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 30.0}}
    for link, field in (("/dev/ttyUSB0,57600", "config error: vessels[0].link"),
                        (f"udpout:127.0.0.1:{port}", f"emulate: address in use: 127.0.0.1:{port}")):
        cfg = tmp_path / "f.yaml"
        cfg.write_text(yaml.safe_dump({**base, "vessels": [{"id": "a", "link": link, "sysid": 1}]}))
        r = subprocess.run([sys.executable, "-m", "usvlink.cli", "emulate", "--config", str(cfg)], cwd=REPO,
                           capture_output=True, text=True, timeout=30)
        assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr, r.stderr
    busy.close()


def test_rudder_model_in_stock_weather_over_real_sockets(tmp_path):
    """`usvlink emulate --model rudder --weather stock`: SITL's motorboat. A velocity target from rest
    gets it to 2 m/s (overshooting a little, as SITL does), the waves roll and pitch it, and a heading
    target at zero speed barely turns it (a rudder needs way on)."""
    port = free_port()
    proc = start("--boats", "1", "--base-port", str(port), "--speedup", "5", "--model", "rudder",
                 "--weather", "stock", "--quiet", out=tmp_path)
    try:
        wait_for_boat(port)
        c = GcsClient(port)
        c.heartbeat()
        c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=10)
        for _ in range(20):
            if c.arm_ack().result == M.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.1)
        assert c.set_mode_ack(15).result == M.MAV_RESULT_ACCEPTED
        assert c.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10).result == M.MAV_RESULT_ACCEPTED
        assert c.set_interval(M.MAVLINK_MSG_ID_ATTITUDE, 10).result == M.MAV_RESULT_ACCEPTED
        t0 = t = c.wait("GLOBAL_POSITION_INT").time_boot_ms
        speeds, tilt = [], 0.0
        while t < t0 + 8000:  # east at 2 m/s, 10 Hz of vehicle time
            c.velocity(0.0, 2.0)
            m = c.wait("GLOBAL_POSITION_INT", timeout=2)
            t = m.time_boot_ms
            speeds.append(math.hypot(m.vx, m.vy) / 100)
            tilt = max([tilt] + [max(abs(a.roll), abs(a.pitch)) for a in c.inbox if a.get_type() == "ATTITUDE"])
        assert 2.05 < max(speeds) < 2.6 and abs(speeds[-1] - 2.0) < 0.1, speeds[::10]
        assert tilt > math.radians(2), tilt
        yaw0 = c.wait("ATTITUDE").yaw
        t0 = t
        while t < t0 + 12000:  # no targets for 6 s (it stops), then a heading 90 deg to port at zero speed
            if t > t0 + 6000:
                c.velocity(0.0, 0.0, mask=2559, yaw=yaw0 - math.pi / 2)
            t = c.wait("GLOBAL_POSITION_INT", timeout=2).time_boot_ms
        dyaw = c.wait("ATTITUDE").yaw - yaw0
        assert abs(math.degrees(math.atan2(math.sin(dyaw), math.cos(dyaw)))) < 30, dyaw
    finally:
        stop(proc)
    summary = json.loads((tmp_path / "emulator-summary.json").read_text())
    assert summary["internal_errors"] == 0


def test_done_when_pymavlink_drives_a_real_process_through_the_whole_story(tmp_path):
    """Arm, GUIDED, a velocity target (moves that way, stops after GUID_TIMEOUT), a position target
    (arrives, loiters), HOLD, disarm: against `usvlink emulate`, paced by the boat's time_boot_ms."""
    port = free_port()
    proc = start("--boats", "1", "--base-port", str(port), f"--home={ORIGIN[0]},{ORIGIN[1]}", "--speedup", "5",
                 "--quiet", out=tmp_path)
    frame = LocalFrame.from_degrees(*ORIGIN)
    try:
        wait_for_boat(port)
        c = GcsClient(port)
        c.heartbeat()
        c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=10)
        for _ in range(20):  # a normal arm, retried until the EKF is ready (as a client must)
            if c.arm_ack().result == M.MAV_RESULT_ACCEPTED:
                break
            time.sleep(0.1)
        assert c.set_mode_ack(15).result == M.MAV_RESULT_ACCEPTED
        assert c.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10).result == M.MAV_RESULT_ACCEPTED

        def local(m):
            return frame.to_local(m.lat, m.lon)

        # velocity target north-east at 1.4 m/s, streamed at 10 Hz of vehicle time for 6 s
        start_t = c.wait("GLOBAL_POSITION_INT").time_boot_ms
        t = start_t
        while t < start_t + 6000:
            c.velocity(1.0, 1.0)
            t = c.wait("GLOBAL_POSITION_INT", timeout=2).time_boot_ms
        moving = c.wait("GLOBAL_POSITION_INT")
        x, y = local(moving)
        assert x > 2.0 and y > 2.0 and abs(x - y) < 1.5, (x, y)  # it went that way
        assert math.hypot(moving.vx, moving.vy) > 120, moving
        last_target_t = moving.time_boot_ms
        texts = []
        stopped = None
        while stopped is None:
            m = c.wait("GLOBAL_POSITION_INT", timeout=3)
            texts += c.texts()
            if math.hypot(m.vx, m.vy) < 5:
                stopped = m
        texts += c.texts()
        assert "target not received last 3secs, stopping" in texts, texts
        assert 3000 <= stopped.time_boot_ms - last_target_t <= 6000, (last_target_t, stopped)  # GUID_TIMEOUT, brake
        # position target 10 m west of where it stopped: arrives once, then loiters
        sx, sy = local(stopped)
        lat, lon = frame.to_global(sx - 10.0, sy)
        reached = 0
        t0 = stopped.time_boot_ms
        while True:
            c.goto(round(lat), round(lon))
            m = c.wait("GLOBAL_POSITION_INT", timeout=2)
            reached += sum(1 for x_ in c.inbox if x_.get_type() == "MISSION_ITEM_REACHED")
            c.inbox = [x_ for x_ in c.inbox if x_.get_type() != "MISSION_ITEM_REACHED"]
            if m.time_boot_ms - t0 > 20000:
                break
        px, py = local(m)
        assert reached == 1 and math.hypot(px - (sx - 10.0), py - sy) <= 2.0, (reached, px, py, sx, sy)
        assert c.set_mode_ack(4).result == M.MAV_RESULT_ACCEPTED
        assert c.arm_ack(False).result == M.MAV_RESULT_ACCEPTED
        hb = c.wait("HEARTBEAT", lambda m: m.custom_mode == 4)
        assert not hb.base_mode & 128
    finally:
        stop(proc)
    summary = json.loads((tmp_path / "emulator-summary.json").read_text())
    assert summary["boats"][0]["final"]["mode"] == "HOLD" and summary["internal_errors"] == 0


def test_the_emulator_never_imports_the_planner():
    code = ("import sys, usvlink_sim.cli, usvlink_sim.runner, usvlink_sim.vehicle, usvlink_sim.mavlink_io, usvlink_sim.faults, usvlink_sim.motion, usvlink_sim.params, "
            "usvlink_sim.physics, usvlink_sim.rover_control; "
            "print(sorted(m for m in sys.modules if m == 'usvlink' or m.startswith('usvlink.')))")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=30)
    loaded = set(eval(r.stdout))
    assert loaded <= {"usvlink", "usvlink.config", "usvlink.geo", "usvlink.hull", "usvlink.logs", "usvlink.mavlink",
                      "usvlink.mavlink.wire", "usvlink.ports"}, loaded


def test_status_of_many_boats_is_answered_in_one_datagram():
    n = 120
    base, cport = free_port_block(n), free_port()
    proc = start("--boats", str(n), "--base-port", str(base), "--quiet", "--control-port", str(cport))
    try:
        wait_for_boat(base + n - 1)
        s = __import__("socket").socket(2, 2)
        s.settimeout(3)
        s.sendto(b'{"cmd": "status"}', ("127.0.0.1", cport))
        status = json.loads(s.recv(65536))
        s.close()
        assert [b["id"] for b in status["boats"]] == [f"boat{i + 1}" for i in range(n)]
        assert status.get("link_counters_dropped") is True  # what made it fit, said so
    finally:
        err = stop(proc)
    assert "Traceback" not in err
