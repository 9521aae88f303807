"""Faults, from the config and injected at runtime (Python API and the JSON control port)."""
from __future__ import annotations

import json
import socket
import time

import pytest

from conftest import free_port, free_port_block
from emulator_harness import GcsClient, M, statustexts
from usvlink.config import ConfigError, EmulatorConfig, FaultConfig
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import LinkAddress

from usvlink_sim.faults import NO_FAULTS
from usvlink_sim.runner import Emulator, ServedBoat
from usvlink_sim.vehicle import GUIDED, HOLD, MANUAL, BoatSetup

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
        with pytest.raises(ConfigError) as err:
            e.inject({"kind": "ekf-fail", "variance": -1.0})
        assert err.value.path == "fault.variance"
    finally:
        e.finish()


def test_ekf_failsafe_parameters_are_checked_against_rovers_ranges():
    for name, value in (("FS_EKF_ACTION", 3), ("FS_EKF_THRESH", -0.1)):
        with pytest.raises(ConfigError) as err:
            emulator(params={name: value})
        assert err.value.path == f"emulator.params.{name}"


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


def _gpi_ms_before(msgs, text: str) -> int:
    """time_boot_ms of the last GLOBAL_POSITION_INT that arrived before the STATUSTEXT `text`."""
    last = None
    for m in msgs:
        if m.get_type() == "GLOBAL_POSITION_INT":
            last = m.time_boot_ms
        elif m.get_type() == "STATUSTEXT" and m.text == text:
            assert last is not None, f"no position report before {text!r}"
            return last
    raise AssertionError(f"no {text!r} in {statustexts(msgs)}")


def test_ekf_fail_from_config_is_rovers_ekf_failsafe_after_ten_checks_then_clears_and_stays_in_hold(emu):
    """ekf-fail on one boat at sim 32 s for 3 s (FS_EKF_ACTION 1, Rover's default): nothing at once;
    after 10 bad checks at 10 Hz (~1 s) "EKF variance" (its 30 s rate limit has run out: boot + 32 s),
    HOLD, "EKF failsafe", a CRITICAL heartbeat; GUIDED refused meanwhile; 10 good checks after the end,
    "EKF failsafe cleared", still HOLD. The other boat never had it."""
    e, base = emu(n=2, speedup=20.0, faults=(FaultConfig(kind="ekf-fail", at_s=32.0, duration_s=3.0, vessels=("b1",)),))
    c1, c2 = GcsClient(base, target=1), GcsClient(base + 1, target=2)
    ready(c1)
    ready(c2)
    assert c1.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10).result == M.MAV_RESULT_ACCEPTED
    c1.wait("GLOBAL_POSITION_INT", lambda m: m.time_boot_ms >= 31_000, timeout=5)
    c1.drain()
    hb = c1.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=4, keep=True)
    assert hb.system_status == M.MAV_STATE_CRITICAL and hb.base_mode & 128  # still armed
    on = list(c1.inbox)
    texts = c1.texts(on)
    ekf = [t for t in texts if t.startswith("EKF")]
    assert ekf == ["EKF variance", "EKF failsafe"], texts
    assert 32_700 <= _gpi_ms_before(on, "EKF failsafe") <= 33_200  # ~1 s after the fault began, not at once
    early = [m for m in on if m.get_type() == "HEARTBEAT" and m.custom_mode == GUIDED]
    assert early and all(m.system_status == M.MAV_STATE_ACTIVE for m in early)  # not CRITICAL before it acted
    c1.drain()
    assert c1.set_mode_ack(GUIDED).result == M.MAV_RESULT_FAILED  # a mode needing a position: refused
    assert "Flight mode change failed" in c1.texts()
    c1.drain()
    hb = c1.wait("HEARTBEAT", lambda m: m.system_status != M.MAV_STATE_CRITICAL, timeout=4, keep=True)
    off = list(c1.inbox)
    assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_STANDBY  # cleared; it stays in HOLD
    assert "EKF failsafe cleared" in c1.texts(off)
    assert 35_700 <= _gpi_ms_before(off, "EKF failsafe cleared") <= 36_300  # counted back down over ~1 s
    assert c1.set_mode_ack(GUIDED).result == M.MAV_RESULT_ACCEPTED  # a position is trusted again
    assert c2.wait("HEARTBEAT").custom_mode == GUIDED and not any(t.startswith("EKF f") for t in c2.texts())
    assert e.schedule.describe()[0] == {"kind": "ekf-fail", "start_s": 32.0, "end_s": 35.0, "vessels": ["b1"]}


def test_ekf_fail_report_only_keeps_the_mode_and_is_critical(emu):
    """FS_EKF_ACTION 2: "EKF failsafe" (no "EKF variance" in the first 30 s after boot), the mode stays
    GUIDED, the heartbeat is CRITICAL; other modes needing a position are refused, HOLD is not."""
    e, port = emu(params={"FS_EKF_ACTION": 2})
    c = GcsClient(port)
    ready(c)
    c.collect(0.05)  # 0.5 sim s: Rover's check acts only once it has passed while armed
    e.inject({"kind": "ekf-fail", "duration_s": 3.0})
    hb = c.wait("HEARTBEAT", lambda m: m.system_status == M.MAV_STATE_CRITICAL, timeout=3)
    assert hb.custom_mode == GUIDED and e.now < 30
    assert [t for t in c.texts() if t.startswith("EKF")] == ["EKF failsafe"]
    assert c.set_mode_ack(GUIDED).result == M.MAV_RESULT_ACCEPTED  # the mode it is in
    assert c.set_mode_ack(5).result == M.MAV_RESULT_FAILED  # LOITER
    assert c.set_mode_ack(HOLD).result == M.MAV_RESULT_ACCEPTED
    assert c.set_mode_ack(GUIDED).result == M.MAV_RESULT_FAILED
    c.wait("HEARTBEAT", lambda m: m.system_status != M.MAV_STATE_CRITICAL, timeout=3)
    assert "EKF failsafe cleared" in c.texts()


def test_ekf_fail_with_action_0_says_only_the_clearance_and_under_the_threshold_nothing(emu):
    """FS_EKF_ACTION 0: failsafe.ekf is set (CRITICAL heartbeat) but neither HOLD nor "EKF failsafe"
    (Rover returns before the text); its clearance is still announced. Variances under FS_EKF_THRESH
    (b2) are no failsafe at all."""
    e, base = emu(n=2, params={"FS_EKF_ACTION": 0})
    c1, c2 = GcsClient(base, target=1), GcsClient(base + 1, target=2)
    ready(c1)
    ready(c2)
    c1.collect(0.05)  # 0.5 sim s: Rover's check acts only once it has passed while armed
    c2.drain()
    e.inject({"kind": "ekf-fail", "duration_s": 3.0, "vessels": ["b1"]})
    e.inject({"kind": "ekf-fail", "duration_s": 3.0, "variance": 0.7, "vessels": ["b2"]})
    hb = c1.wait("HEARTBEAT", lambda m: m.system_status == M.MAV_STATE_CRITICAL, timeout=3)
    assert hb.custom_mode == GUIDED
    c1.wait("HEARTBEAT", lambda m: m.system_status != M.MAV_STATE_CRITICAL, timeout=3)
    texts = c1.texts()
    assert "EKF failsafe cleared" in texts and "EKF failsafe" not in texts and "EKF variance" not in texts
    seen = c2.collect(0.1)
    assert all(m.system_status == M.MAV_STATE_ACTIVE and m.custom_mode == GUIDED
               for m in seen if m.get_type() == "HEARTBEAT")
    assert not any(t.startswith("EKF f") for t in c2.texts(seen))


def test_ekf_check_disarmed_armed_during_the_fault_and_in_manual():
    """The boat's own check, without sockets: disarmed, the failsafe clears at the next check (and says
    so); until then a normal arm is refused; a boat armed while its variances are bad never trips until
    they have once been good (has_ever_passed); in MANUAL it trips silently (no position needed)."""
    from usvlink_sim.faults import ActiveFaults
    from usvlink_sim.vehicle import Boat

    bad = ActiveFaults(ekf_variance=1.0)
    emu_cfg = EmulatorConfig(boot_delay_s=0.2, gps_fix_delay_s=0.3, ekf_origin_delay_s=0.3)
    b = Boat(BoatSetup("b", 1), FRAME, emu_cfg)
    b.advance(1.0)
    assert b.arm(False) and b.set_mode(GUIDED)
    b.advance(1.5)
    b.faults = bad
    b.advance(2.35)
    assert b.mode == GUIDED and b.ekf_fail_count >= 8  # 9 or 10 checks of 10 so far
    b.advance(2.6)
    assert b.mode == HOLD and b.ekf_failsafe and b.system_status() == M.MAV_STATE_CRITICAL
    b.outbox.clear()
    b.disarm()
    assert not b.arm(False) and "Arm: EKF failsafe" in statustexts(b.outbox)  # before the next check
    b.advance(b.t + 0.11)
    assert not b.ekf_failsafe and b.ekf_fail_count == 0 and "EKF failsafe cleared" in statustexts(b.outbox)
    assert b.arm(False) and b.set_mode(GUIDED)  # the fault is still on, but the count starts again
    b.advance(b.t + 1.5)
    assert b.mode == HOLD

    fresh = Boat(BoatSetup("c", 2), FRAME, emu_cfg)
    fresh.faults = bad
    fresh.advance(1.0)
    assert fresh.arm(False) and fresh.set_mode(GUIDED)
    fresh.advance(4.0)
    assert fresh.mode == GUIDED and not fresh.ekf_failsafe  # its checks have never passed
    fresh.faults = NO_FAULTS
    fresh.advance(4.2)
    fresh.faults = bad
    fresh.advance(5.3)
    assert fresh.mode == HOLD and fresh.ekf_failsafe

    manual = Boat(BoatSetup("d", 3), FRAME, emu_cfg)
    manual.advance(1.0)
    assert manual.arm(False)
    manual.advance(1.5)
    manual.faults = bad
    manual.outbox.clear()
    manual.advance(3.0)
    assert manual.mode == MANUAL and manual.ekf_failsafe and manual.system_status() == M.MAV_STATE_CRITICAL
    assert not any(t.startswith("EKF") for t in statustexts(manual.outbox))


def test_ekf_status_report_streams_its_flags_and_the_ekf_fail_faults_test_ratios(emu):
    """EKF_STATUS_REPORT in the EXTRA3 group at SITL's 1 Hz, as NavEKF3 sends it: no absolute position
    before the EKF origin (constant-position mode), then the absolute-position flags; its velocity,
    position and compass ratios are the ekf-fail fault's variance while it lasts."""
    e, port = emu(ekf_origin_delay_s=2.0)
    c = GcsClient(port)
    c.heartbeat()
    first = c.wait("EKF_STATUS_REPORT", timeout=3)
    assert first.flags & M.EKF_CONST_POS_MODE and not first.flags & M.EKF_POS_HORIZ_ABS
    ok = c.wait("EKF_STATUS_REPORT", lambda m: m.flags & M.EKF_POS_HORIZ_ABS, timeout=5)
    assert not ok.flags & M.EKF_CONST_POS_MODE and ok.pos_horiz_variance == 0.0
    e.inject({"kind": "ekf-fail", "duration_s": 3.0, "variance": 1.5})
    bad = c.wait("EKF_STATUS_REPORT", lambda m: m.pos_horiz_variance > 0, timeout=3)
    assert (bad.velocity_variance, bad.pos_horiz_variance, bad.compass_variance) == (1.5, 1.5, 1.5)
    assert c.set_interval(M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, 5).result == M.MAV_RESULT_ACCEPTED
    assert sum(m.get_type() == "EKF_STATUS_REPORT" for m in c.collect(0.2)) >= 5  # 2 sim s at 5 Hz
