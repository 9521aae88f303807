"""Faults, from the config and injected at runtime (Python API and the JSON control port)."""
from __future__ import annotations

import json
import socket
import time

import pytest

from conftest import free_port, free_port_block
from emulator_harness import GcsClient, M
from usvlink.config import ConfigError, EmulatorConfig, FaultConfig
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import LinkAddress

from sim.runner import Emulator, ServedBoat
from sim.vehicle import GUIDED, HOLD, MANUAL, BoatSetup

FRAME = LocalFrame.from_degrees(-35.363261, 149.165230)


def emulator(n=1, control_port=None, **kw):
    base = free_port_block(n)
    cfg = dict(speedup=10.0, boot_delay_s=0.2, gps_fix_delay_s=0.3, ekf_origin_delay_s=0.3)
    cfg.update(kw)
    boats = [ServedBoat(BoatSetup(f"b{i + 1}", i + 1, x_m=-5.0 * i), LinkAddress("udp", "127.0.0.1", base + i))
             for i in range(n)]
    return Emulator(boats, FRAME, EmulatorConfig(**cfg), control_port=control_port), base


@pytest.fixture
def emu():
    made = []

    def _make(**kw):
        e, base = emulator(**kw)
        made.append(e.start())
        return e, base

    yield _make
    for e in made:
        e.stop()
        assert e.internal_errors == 0


def ready(c: GcsClient, mode=GUIDED):
    c.heartbeat()
    c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=5)
    assert c.arm_ack().result == M.MAV_RESULT_ACCEPTED
    assert c.set_mode_ack(mode).result == M.MAV_RESULT_ACCEPTED


def test_link_drop_silences_both_ways_and_guided_times_out_behind_it(emu):
    e, port = emu()
    c = GcsClient(port)
    ready(c)
    for _ in range(5):
        c.velocity(1.0, 0.0)
        c.poll(0.02)
    e.inject({"kind": "link-drop", "duration_s": 6.0})
    c.drain()
    end = time.monotonic() + 0.45  # 4.5 sim s: the client keeps streaming, nothing gets through
    while time.monotonic() < end:
        c.velocity(1.0, 0.0)
        assert c.poll(0.02) == []
    assert e.boat("b1").guided_kind == "loiter"  # GUID_TIMEOUT ran out behind the dead link
    assert e.link("b1").stats["lost_in"] > 5 and e.link("b1").stats["lost_out"] > 0
    c.heartbeat()
    hb = c.wait("HEARTBEAT", timeout=3)  # the link comes back by itself
    texts = c.texts(c.collect(0.1))
    assert hb.custom_mode == GUIDED and "target not received last 3secs, stopping" not in texts  # lost while down


def test_packet_loss_loses_about_that_fraction(emu):
    e, port = emu()
    c = GcsClient(port)
    ready(c, mode=HOLD)
    assert c.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10).result == M.MAV_RESULT_ACCEPTED
    e.inject({"kind": "packet-loss", "probability": 0.5, "duration_s": 10.0})
    c.drain()
    msgs = [m for m in c.collect(0.95) if m.get_type() == "GLOBAL_POSITION_INT"]
    assert 20 <= len(msgs) <= 75  # 95 sent at 10 Hz for 9.5 sim s, half lost
    assert e.link("b1").stats["lost_out"] > 20


def test_latency_delays_each_way(emu):
    e, port = emu()
    c = GcsClient(port)
    ready(c, mode=HOLD)
    t0 = time.monotonic()
    c.command_ack(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    fast = time.monotonic() - t0
    e.inject({"kind": "latency", "latency_s": 2.0, "duration_s": 30.0})
    t0 = time.monotonic()
    c.command_ack(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    slow = time.monotonic() - t0
    assert fast < 0.2 and 0.35 < slow < 1.5  # 4 sim s round trip = 0.4 s wall at x10


def test_gps_jump_moves_the_reported_position(emu):
    e, port = emu()
    c = GcsClient(port)
    ready(c, mode=HOLD)
    before = c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0)
    e.inject({"kind": "gps-jump", "north_m": 20.0, "duration_s": 5.0})
    c.drain()
    after = c.wait("GLOBAL_POSITION_INT")
    assert (after.lat - before.lat) * 0.011131884502145034 == pytest.approx(20.0, abs=0.5)
    assert e.boat("b1").hull.y_m == pytest.approx(0.0, abs=0.01)  # the hull itself did not move


def test_dead_autopilot_stops_sending_and_answering_then_returns(emu):
    e, port = emu()
    c = GcsClient(port)
    ready(c, mode=HOLD)
    e.inject({"kind": "dead-autopilot", "duration_s": 4.0})
    time.sleep(0.05)
    c.drain()
    c.command(M.MAV_CMD_DO_SET_MODE, 1, MANUAL)
    assert c.collect(0.3) == []
    assert e.boat("b1").mode == HOLD
    hb = c.wait("HEARTBEAT", timeout=2)
    assert hb.custom_mode == HOLD


def test_operator_takeover_from_config_and_at_runtime(emu):
    e, port = emu(faults=(FaultConfig(kind="takeover", at_s=3.0, mode="MANUAL", vessels=("b1",)),))
    c = GcsClient(port)
    ready(c)
    hb = c.wait("HEARTBEAT", lambda m: m.custom_mode == MANUAL, timeout=3)
    assert e.now >= 3.0 and hb.base_mode & 128  # still armed: the operator has the sticks
    assert c.set_mode_ack(GUIDED).result == M.MAV_RESULT_ACCEPTED
    e.inject({"kind": "takeover", "mode": "HOLD"})
    c.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=3)


def test_rc_loss_from_config_is_the_radio_failsafe_over_mavlink(emu):
    """rc-loss scheduled in the config, on one boat, for a while: what a ground station sees of it."""
    e, base = emu(n=2, faults=(FaultConfig(kind="rc-loss", at_s=3.0, duration_s=4.0, vessels=("b2",)),))
    c1, c2 = GcsClient(base, target=1), GcsClient(base + 1, target=2)
    ready(c1)
    ready(c2)
    hb = c2.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=3)
    assert e.now >= 4.5 and hb.system_status == M.MAV_STATE_CRITICAL and hb.base_mode & 128
    assert "Radio Failsafe" in c2.texts()
    hb = c2.wait("HEARTBEAT", lambda m: m.system_status != M.MAV_STATE_CRITICAL, timeout=3)
    assert e.now >= 7.0 and hb.custom_mode == HOLD and "Radio Failsafe Cleared" in c2.texts()  # stays in HOLD
    assert c1.wait("HEARTBEAT").custom_mode == GUIDED  # the other boat never had it
    assert "Radio Failsafe" not in c1.texts()
    assert e.schedule.describe()[0] == {"kind": "rc-loss", "start_s": 3.0, "end_s": 7.0, "vessels": ["b2"]}


def test_battery_low_at_runtime(emu):
    e, port = emu(params={"BATT_LOW_VOLT": 10.5, "BATT_LOW_TIMER": 2, "BATT_FS_LOW_ACT": 1})
    c = GcsClient(port)
    ready(c)
    e.inject({"kind": "battery-low", "voltage_v": 10.1})
    hb = c.wait("HEARTBEAT", lambda m: m.custom_mode == 11, timeout=3)  # RTL
    assert hb.system_status != M.MAV_STATE_CRITICAL
    assert any(t.startswith("Battery 1 is low 10.10V used ") for t in c.texts())
    assert c.wait("SYS_STATUS", timeout=3).voltage_battery == 10100


def test_fault_hits_only_the_named_vessel(emu):
    e, base = emu(n=2)
    e.inject({"kind": "dead-autopilot", "vessels": ["b2"], "duration_s": 100})
    c1, c2 = GcsClient(base, target=1), GcsClient(base + 1, target=2)
    c1.heartbeat()
    c2.heartbeat()
    assert c1.wait("HEARTBEAT").get_srcSystem() == 1
    assert c2.collect(0.3) == []


def test_bad_faults_are_config_errors_naming_the_field():
    with pytest.raises(ConfigError) as err:
        emulator(faults=(FaultConfig(kind="link-drop", vessels=("nobody",)),))
    assert err.value.path == "emulator.faults[0].vessels[0]"
    e, _ = emulator()
    try:
        with pytest.raises(ConfigError) as err:
            e.inject({"kind": "meteor"})
        assert err.value.path == "fault.kind"
    finally:
        e.finish()


def test_control_port_status_fault_speedup_and_garbage(emu):
    cport = free_port()
    e, port = emu(control_port=cport)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(2)

    def ask(payload: bytes) -> dict:
        s.sendto(payload, ("127.0.0.1", cport))
        return json.loads(s.recv(65536))

    st = ask(b'{"cmd": "status"}')
    assert st["ok"] and st["boats"][0]["id"] == "b1" and st["boats"][0]["sysid"] == 1
    r = ask(json.dumps({"cmd": "fault", "fault": {"kind": "takeover", "mode": "HOLD"}}).encode())
    assert r["ok"] and r["fault"]["kind"] == "takeover"
    time.sleep(0.1)
    assert ask(b'{"cmd": "status"}')["boats"][0]["mode"] == "HOLD"
    for junk in (b"\xff\xfe", b"[1, 2]", b'{"cmd": "launch"}', b'{"cmd": "fault", "fault": {"kind": 3}}'):
        r = ask(junk)
        assert r["ok"] is False and r["error"]
    assert e.control_errors == 4
    assert ask(b'{"cmd": "speedup", "value": 20}')["speedup"] == 20
    t0 = e.sim_time()
    time.sleep(0.2)
    assert e.sim_time() - t0 == pytest.approx(4.0, abs=1.0)
    s.close()
