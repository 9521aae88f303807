"""Conformance: a plain pymavlink client drives emulated boats over real loopback sockets.

The emulator runs in-process (its event loop in a thread) for speed, sped up
so that sim-time timeouts pass quickly; everything crosses real UDP/TCP sockets.
"""
from __future__ import annotations

import math
import os
import random
import time

import pytest

from conftest import free_port, free_port_block
from emulator_harness import GcsClient, M
from usvlink.config import EmulatorConfig
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import LinkAddress, signing_timestamp

from usvlink_sim.runner import Emulator, ServedBoat
from usvlink_sim.vehicle import GUIDED, HOLD, LOITER, MANUAL, BoatSetup

FRAME = LocalFrame.from_degrees(-35.363261, 149.165230)
SPEEDUP = 10.0


def fast(**kw) -> EmulatorConfig:
    base = dict(speedup=SPEEDUP, boot_delay_s=0.2, gps_fix_delay_s=0.5, ekf_origin_delay_s=0.5)
    base.update(kw)
    return EmulatorConfig(**base)


@pytest.fixture
def make():
    started = []

    def _make(n=1, tcp=False, key=None, **emu_kw):
        base = free_port_block(n, 1 if tcp else 2)
        kind = "tcp" if tcp else "udp"
        boats = [ServedBoat(BoatSetup(f"b{i + 1}", i + 1, x_m=-5.0 * i), LinkAddress(kind, "127.0.0.1", base + i))
                 for i in range(n)]
        e = Emulator(boats, FRAME, fast(**emu_kw), key=key).start()
        started.append(e)
        return e, base

    yield _make
    for e in started:
        e.stop()
        assert e.internal_errors == 0


def ready(client: GcsClient, arm=True, mode=GUIDED):
    """Wait for the EKF origin (position in GLOBAL_POSITION_INT), then arm and set the mode."""
    client.heartbeat()
    client.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=5)
    if arm:
        assert client.arm_ack().result == M.MAV_RESULT_ACCEPTED
    if mode is not None:
        assert client.set_mode_ack(mode).result == M.MAV_RESULT_ACCEPTED


def hb_of(client, timeout=3.0):
    return client.wait("HEARTBEAT", lambda m: m.get_srcSystem() == client.target, timeout=timeout)


# ---------------------------------------------------------------- heartbeat, modes, arming

def test_heartbeat_fields_and_lat_lon_zero_before_origin(make):
    e, port = make(gps_fix_delay_s=3.0)
    c = GcsClient(port)
    c.heartbeat()
    hb = hb_of(c)
    assert (hb.type, hb.autopilot, hb.custom_mode, hb.base_mode) == (11, 3, MANUAL, 1 | 64)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    gpi = c.wait("GLOBAL_POSITION_INT")
    assert gpi.lat == 0 and gpi.lon == 0
    ss = c.wait("SYS_STATUS")
    assert ss.onboard_control_sensors_present & M.MAV_SYS_STATUS_PREARM_CHECK
    assert not ss.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK  # not ready to arm
    ack = c.arm_ack()
    assert ack.result == M.MAV_RESULT_FAILED
    assert any(t.startswith("Arm: ") for t in c.texts() + c.texts(c.collect(0.2)))
    gpi = c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=5)
    lat, lon = FRAME.to_global(0, 0)
    assert (gpi.lat, gpi.lon) == (round(lat), round(lon))
    c.drain()
    assert c.wait("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert c.arm_ack().result == M.MAV_RESULT_ACCEPTED
    assert hb_of(c).base_mode & 128


def test_mode_state_machine_with_acks(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=True, mode=None)
    for mode, bits in ((GUIDED, 8), (HOLD, 0), (LOITER, 8), (MANUAL, 64), (11, 8), (12, 8)):
        ack = c.set_mode_ack(mode)
        assert ack.result == M.MAV_RESULT_ACCEPTED and ack.command == M.MAV_CMD_DO_SET_MODE
        hb = c.wait("HEARTBEAT", lambda m: m.custom_mode == mode, timeout=3)
        assert hb.base_mode == 1 | bits | 128
    c.drain()
    c.send(M.MAVLink_set_mode_message(1, 1, HOLD))
    ack = c.wait("COMMAND_ACK", lambda m: m.command == 11)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert c.set_mode_ack(10).result == M.MAV_RESULT_FAILED  # AUTO: refused
    assert c.set_mode_ack(2).result == M.MAV_RESULT_FAILED   # no such Rover mode
    assert c.arm_ack(False).result == M.MAV_RESULT_ACCEPTED
    assert not hb_of(c).base_mode & 128


def test_forced_arm_before_fix(make):
    e, port = make(gps_fix_delay_s=30.0)
    c = GcsClient(port)
    c.heartbeat()
    hb_of(c)
    assert c.arm_ack().result == M.MAV_RESULT_FAILED
    ack = c.arm_ack(force=True)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    early = c.texts()
    msgs = c.collect(0.3)
    assert "EKF failsafe" in early + c.texts(msgs)
    assert any(m.get_type() == "HEARTBEAT" and m.system_status == M.MAV_STATE_CRITICAL for m in msgs)


def test_commands_for_other_systems_are_ignored_and_unknown_commands_unsupported(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    c.drain()
    c.command(M.MAV_CMD_DO_SET_MODE, 1, HOLD, target=9)
    assert not [m for m in c.collect(0.3) if m.get_type() == "COMMAND_ACK"]
    assert c.command_ack(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_UNSUPPORTED
    assert c.command_ack(31337).result == M.MAV_RESULT_UNSUPPORTED


# ---------------------------------------------------------------- telemetry

def _rate(msgs, mtype):
    """Messages per sim second, from their own time_boot_ms."""
    t = [m.time_boot_ms for m in msgs if m.get_type() == mtype]
    assert len(t) >= 5, f"only {len(t)} {mtype}"
    return (len(t) - 1) / ((t[-1] - t[0]) / 1000.0)


def test_default_rates_are_1hz_and_set_message_interval_changes_them(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    c.drain()
    msgs = c.collect(1.0)  # 10 sim s at x10
    for t in ("GLOBAL_POSITION_INT", "ATTITUDE"):
        assert _rate(msgs, t) == pytest.approx(1.0, rel=0.15)
    types = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "SYS_STATUS", "GPS_RAW_INT", "VFR_HUD", "GLOBAL_POSITION_INT", "ATTITUDE"} <= types
    assert "NAV_CONTROLLER_OUTPUT" not in types and "POSITION_TARGET_GLOBAL_INT" not in types  # MANUAL
    for msgid in (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE):
        assert c.set_interval(msgid, 10).result == M.MAV_RESULT_ACCEPTED
    c.drain()
    msgs = c.collect(1.0)
    for t in ("GLOBAL_POSITION_INT", "ATTITUDE"):
        assert _rate(msgs, t) == pytest.approx(10.0, rel=0.15)
    assert c.command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1).result == M.MAV_RESULT_ACCEPTED
    c.drain()
    msgs = c.collect(0.5)
    assert not [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert c.command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1e5).result == M.MAV_RESULT_FAILED
    c.drain()
    c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    mi = c.wait("MESSAGE_INTERVAL")
    assert mi.interval_us == 100000


def test_frames_are_packed_whole_into_datagrams(make):
    # as ArduPilot packetises UDP: several frames to a datagram, never a frame cut across two
    from usvlink_sim.mavlink_io import MAX_DATAGRAM_BYTES
    from usvlink.mavlink.wire import FrameParser

    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    for msgid in (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE):
        assert c.set_interval(msgid, 10).result == M.MAV_RESULT_ACCEPTED
    parser = FrameParser(M.MAVLink(None, 255, 190))
    counts = []
    end = time.monotonic() + 1.0
    c.sock.settimeout(0.2)
    while time.monotonic() < end:
        data = c.sock.recv(65536)
        assert len(data) <= MAX_DATAGRAM_BYTES
        counts.append(len(parser.parse_datagram(data)))
    assert parser.truncated_datagrams == 0 and parser.bad_frames == 0
    assert min(counts) >= 1 and max(counts) >= 2


def test_request_data_stream_sets_a_group_rate(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    c.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_POSITION, 5, 1))
    time.sleep(0.05)  # no ack for REQUEST_DATA_STREAM: let it land before counting
    c.drain()
    msgs = c.collect(1.0)
    assert _rate(msgs, "GLOBAL_POSITION_INT") == pytest.approx(5.0, rel=0.2)
    c.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 0, 0))
    time.sleep(0.05)
    c.drain()
    msgs = c.collect(0.5)
    assert {m.get_type() for m in msgs} <= {"HEARTBEAT", "STATUSTEXT"}


def test_guided_adds_position_target_and_nav_controller_output(make):
    e, port = make()
    c = GcsClient(port)
    ready(c)
    msgs = c.collect(0.5)
    pt = [m for m in msgs if m.get_type() == "POSITION_TARGET_GLOBAL_INT"]
    assert pt and pt[0].type_mask == 0xFDF8
    assert any(m.get_type() == "NAV_CONTROLLER_OUTPUT" for m in msgs)


def test_request_message_autopilot_version_home(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    assert c.command_ack(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == M.MAV_RESULT_ACCEPTED
    av = c.wait("AUTOPILOT_VERSION", keep=True)
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert av.flight_sw_version >> 24 == 4
    assert c.command_ack(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1).result == M.MAV_RESULT_ACCEPTED
    assert c.command_ack(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
    home = c.wait("HOME_POSITION", keep=True)
    lat, lon = FRAME.to_global(0, 0)
    assert (home.latitude, home.longitude) == (round(lat), round(lon))
    assert c.command_ack(M.MAV_CMD_REQUEST_MESSAGE, 12345).result == M.MAV_RESULT_FAILED


def test_parameter_protocol(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    c.drain()
    c.send(M.MAVLink_param_request_list_message(1, 1))
    msgs = [m for m in c.collect(0.5) if m.get_type() == "PARAM_VALUE"]
    names = {m.param_id for m in msgs}
    assert {"WP_SPEED", "WP_RADIUS", "LOIT_RADIUS", "GUID_TIMEOUT", "FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "FS_ACTION",
            "SYSID_THISMAV", "SYSID_MYGCS", "MAV_SYSID", "MAV_GCS_SYSID", "ARMING_CHECK", "FS_TIMEOUT",
            "FS_THR_ENABLE", "BATT_LOW_VOLT", "BATT_LOW_TIMER", "BATT_FS_LOW_ACT", "FS_EKF_ACTION", "FS_EKF_THRESH",
            "SCHED_LOOP_RATE", "SERVO1_FUNCTION", "SERVO3_FUNCTION", "SYSID_ENFORCE"} == names
    assert all(m.param_count == len(names) for m in msgs)
    assert sorted(m.param_index for m in msgs) == list(range(len(names)))
    sysid = next(m for m in msgs if m.param_id == "MAV_SYSID")
    assert sysid.param_value == 1 and sysid.param_type == M.MAV_PARAM_TYPE_INT16
    c.send(M.MAVLink_param_set_message(1, 1, b"MAV_GCS_SYSID", 200, M.MAV_PARAM_TYPE_INT16))
    pv = c.wait("PARAM_VALUE", lambda m: m.param_id == "MAV_GCS_SYSID")
    assert pv.param_value == 200
    c.send(M.MAVLink_param_request_read_message(1, 1, b"SYSID_MYGCS", -1))
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "SYSID_MYGCS").param_value == 200
    c.send(M.MAVLink_param_request_read_message(1, 1, b"", 0))
    assert c.wait("PARAM_VALUE", lambda m: m.param_index == 0).param_id == "WP_SPEED"
    c.send(M.MAVLink_param_request_read_message(1, 1, b"NO_SUCH", -1))
    assert not [m for m in c.collect(0.3) if m.get_type() == "PARAM_VALUE"]


# ---------------------------------------------------------------- GUIDED over the wire

def test_velocity_target_moves_then_stops_after_guid_timeout(make):
    e, port = make()
    c = GcsClient(port)
    ready(c)
    c.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 10)
    end = time.monotonic() + 0.5  # 5 sim s of targets at 20 Hz sim
    while time.monotonic() < end:
        c.velocity(0.0, 1.5)  # east
        c.poll(0.005)
    c.drain()
    gpi = c.wait("GLOBAL_POSITION_INT")  # within 0.1 sim s of the last target
    assert gpi.vy > 100 and abs(gpi.vx) < 30  # moving east, not north
    t_last = gpi.time_boot_ms
    text = c.wait("STATUSTEXT", lambda m: "target not received" in m.text, timeout=2)
    assert text.text == "target not received last 3secs, stopping"
    stopped = c.wait("GLOBAL_POSITION_INT", lambda m: abs(m.vy) < 5 and m.time_boot_ms > t_last, timeout=3)
    assert stopped.time_boot_ms - t_last < 6000
    s = e.boat("b1").status()
    assert s["mode"] == "GUIDED" and s["guided"] == "loiter" and s["x_m"] > 4.0


def test_position_target_arrives_once_and_loiters(make):
    e, port = make(speedup=20.0)
    c = GcsClient(port)
    ready(c)
    lat, lon = FRAME.to_global(12.0, -6.0)
    reached = []
    end = time.monotonic() + 1.5  # 30 sim s
    while time.monotonic() < end:
        c.goto(round(lat), round(lon))
        reached += [m for m in c.poll(0.05) if m.get_type() == "MISSION_ITEM_REACHED"]
    assert len(reached) == 1
    b = e.boat("b1")
    assert math.hypot(b.hull.x_m - 12.0, b.hull.y_m + 6.0) <= 2.0
    c.drain()
    pt = c.wait("POSITION_TARGET_GLOBAL_INT")
    assert (pt.lat_int, pt.lon_int) == (round(lat), round(lon))


def test_target_without_acc_ignore_refused_and_outside_guided_ignored(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, mode=HOLD)
    c.velocity(1.0, 0.0)
    time.sleep(0.2)
    assert e.boat("b1").hull.speed_mps == 0.0
    assert c.set_mode_ack(GUIDED).result == M.MAV_RESULT_ACCEPTED
    c.drain()
    c.velocity(1.0, 0.0, mask=0b110000111111 & ~0b11000000 & ~0b11000)
    assert any("Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in mask" == t
               for t in c.texts(c.collect(0.3)))


def test_do_reposition_command_int(make):
    e, port = make(speedup=20.0)
    c = GcsClient(port)
    ready(c, mode=HOLD)
    lat, lon = FRAME.to_global(0.0, 10.0)
    c.drain()
    c.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0, 0,
                                         round(lat), round(lon), 0))
    assert c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_DENIED
    c.send(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1,
                                         M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0, round(lat), round(lon), 0))
    assert c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_DO_REPOSITION).result == M.MAV_RESULT_ACCEPTED
    c.wait("MISSION_ITEM_REACHED", timeout=3)
    assert hb_of(c).custom_mode == GUIDED


# ---------------------------------------------------------------- failsafe

def test_gcs_failsafe_by_sim_time(make):
    e, port = make(params={"FS_GCS_ENABLE": 1, "FS_GCS_TIMEOUT": 5})
    c = GcsClient(port)
    ready(c)
    end = time.monotonic() + 0.8  # heartbeats every 1 sim s (0.1 s wall at x10)
    while time.monotonic() < end:
        c.heartbeat()
        c.poll(0.1)
    assert hb_of(c).custom_mode == GUIDED
    c.drain()
    last = time.monotonic()
    hb = c.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD, timeout=3)
    assert 0.5 < time.monotonic() - last < 1.2  # FS_GCS_TIMEOUT 5 + FS_TIMEOUT 1.5 sim s
    assert hb.system_status == M.MAV_STATE_CRITICAL
    for _ in range(5):
        c.heartbeat()
        c.poll(0.1)
    hb = hb_of(c)
    assert hb.custom_mode == HOLD and hb.system_status == M.MAV_STATE_STANDBY  # cleared, stays in HOLD


# ---------------------------------------------------------------- signing

KEY = bytes(range(32))


def test_signing_accepts_signed_rejects_unsigned_and_wrong_key(make):
    e, port = make(key=KEY)
    c = GcsClient(port, key=KEY)
    c.heartbeat()
    hb = hb_of(c)
    ready(c, arm=False, mode=None)
    assert c.set_mode_ack(HOLD).result == M.MAV_RESULT_ACCEPTED
    unsigned = GcsClient(port)
    unsigned.heartbeat()
    unsigned.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    wrong = GcsClient(port, key=bytes(32 * [7]))
    wrong.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED)
    time.sleep(0.3)
    assert not [m for m in unsigned.poll(0.1) + wrong.poll(0.1) if m.get_type() == "COMMAND_ACK"]
    assert hb_of(c).custom_mode == HOLD
    stats = e.link("b1").stats
    assert stats["signing_rejected"] >= 3 and stats["bad_frames"] == 0
    # what the boat sends is signed with the key
    assert c.mav.signing.goodsig_count > 0


def test_setup_signing_turns_signing_on_and_zero_key_off(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    ts = signing_timestamp(time.time())
    c.send(M.MAVLink_setup_signing_message(1, 1, list(KEY), ts))
    time.sleep(0.1)
    assert e.link("b1").signing
    c.command(M.MAV_CMD_DO_SET_MODE, 1, HOLD)
    time.sleep(0.2)
    assert e.boat("b1").mode == MANUAL  # unsigned now refused
    c.sign_with(KEY)
    assert c.set_mode_ack(HOLD).result == M.MAV_RESULT_ACCEPTED
    c.send(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))
    time.sleep(0.1)
    assert not e.link("b1").signing


# ---------------------------------------------------------------- transport and garbage

def _frame(msg, sysid=255):
    mav = M.MAVLink(None, sysid, 190)
    return msg.pack(mav)


def garbage_datagrams(rng: random.Random) -> list[bytes]:
    good = _frame(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, HOLD, 0, 0, 0, 0, 0))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0xFF
    oversize = bytearray(good)
    oversize[1] = 255  # length byte claims 255 payload bytes
    return [bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300))) for _ in range(30)] + [
        good[: len(good) // 2], good[:3], bytes(bad_crc), bytes(oversize), b"\xfd", b"\xfe\xff", b"",
        bytes([0xFD]) * 280, good[: len(good) - 1] + good,  # truncated frame glued to a valid one
    ]


def test_garbage_never_crashes_a_boat_nor_swallows_the_next_valid_packet(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    rng = random.Random(3)
    acks = 0
    for junk in garbage_datagrams(rng):
        if junk:
            c.send_raw(junk)
        c.drain()
        c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        ack = c.wait("COMMAND_ACK", lambda m: m.command == M.MAV_CMD_REQUEST_MESSAGE, timeout=2)
        acks += ack.result == M.MAV_RESULT_ACCEPTED
    assert acks == len(garbage_datagrams(random.Random(3)))
    assert e.link("b1").stats["bad_frames"] > 20
    assert e.boat("b1").status()["mode"] in ("MANUAL", "HOLD")


def test_two_clients_both_served_and_distinct_sysids(make):
    e, base = make(n=2)
    service = GcsClient(base, sysid=255, target=1)
    gcs = GcsClient(base, sysid=254, target=1)
    other = GcsClient(base + 1, target=2)
    for cl in (service, gcs, other):
        cl.heartbeat()
    assert hb_of(service).get_srcSystem() == 1
    assert hb_of(gcs).get_srcSystem() == 1
    assert hb_of(other).get_srcSystem() == 2
    ready(service, arm=False, mode=None)
    gcs.drain()
    assert service.set_mode_ack(HOLD).result == M.MAV_RESULT_ACCEPTED
    assert gcs.wait("HEARTBEAT", lambda m: m.custom_mode == HOLD).get_srcSystem() == 1


def test_tcp_server_several_clients(make):
    e, port = make(tcp=True)
    a = GcsClient(port, tcp=True)
    b = GcsClient(port, tcp=True, sysid=254)
    a.heartbeat()
    assert hb_of(a).type == 11 and hb_of(b).type == 11
    ready(a, arm=False, mode=None)
    assert a.set_mode_ack(HOLD).result == M.MAV_RESULT_ACCEPTED
    noise = bytes(x for x in os.urandom(300) if x not in (0xFD, 0xFE))
    a.send_raw(noise)  # noise between frames is skipped
    assert a.set_mode_ack(MANUAL, timeout=1.0).result == M.MAV_RESULT_ACCEPTED
    frame = _frame(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, HOLD, 0, 0, 0, 0, 0))
    a.send_raw(frame[:20])  # a truncated frame costs at most the frame it runs into, as on a real autopilot
    for attempt in range(3):
        try:
            assert a.set_mode_ack(LOITER, timeout=0.5).result == M.MAV_RESULT_ACCEPTED
            break
        except AssertionError:
            assert attempt < 2
    assert e.link("b1").stats["bad_frames"] >= 1
    a.close()
    time.sleep(0.2)
    assert b.set_mode_ack(HOLD).result == M.MAV_RESULT_ACCEPTED  # one client leaving does not hurt the other


def test_fixed_output_gets_telemetry_unasked(make):
    gcs_port = free_port()
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", gcs_port))
    s.settimeout(3)
    e, port = make(outputs=(f"udpout:127.0.0.1:{gcs_port}",))
    data, addr = s.recvfrom(65536)
    mav = M.MAVLink(None, 255, 190)
    msgs = mav.parse_buffer(data)
    assert msgs and msgs[0].get_srcSystem() == 1
    assert addr[1] == port  # sent from the boat's own port, so the ground station can answer it
    s.close()


def test_udpin_vessel_link_the_emulator_sends_to_the_service(make):
    """A fleet link udpin:H:P means the service binds P: the boat sends there and answers on the same socket."""
    import socket

    svc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    svc.bind(("127.0.0.1", 0))
    svc.settimeout(3)
    e = Emulator([ServedBoat(BoatSetup("b1", 1), LinkAddress("udpout", "127.0.0.1", svc.getsockname()[1]))],
                 FRAME, fast()).start()
    try:
        mav = M.MAVLink(None, 255, 190)
        data, boat_addr = svc.recvfrom(65536)
        assert mav.parse_buffer(data)[0].get_srcSystem() == 1
        svc.sendto(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, HOLD, 0, 0, 0, 0, 0).pack(mav),
                   boat_addr)
        end = time.monotonic() + 3
        acked = False
        while time.monotonic() < end and not acked:
            data, _ = svc.recvfrom(65536)
            acked = any(m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_DO_SET_MODE
                        for m in mav.parse_buffer(data) or [])
        assert acked
    finally:
        e.stop()
        svc.close()


def test_tcpin_vessel_link_the_emulator_connects_and_reconnects(make):
    """A fleet link tcpin:H:P means the service listens: the boat connects, and again after a drop."""
    import socket

    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    srv.settimeout(5)
    e = Emulator([ServedBoat(BoatSetup("b1", 1), LinkAddress("tcpout", "127.0.0.1", srv.getsockname()[1]))],
                 FRAME, fast()).start()
    try:
        for _ in range(2):
            conn, _ = srv.accept()
            conn.settimeout(3)
            mav = M.MAVLink(None, 255, 190)
            mav.robust_parsing = True
            msgs = []
            while not any(m.get_type() == "HEARTBEAT" for m in msgs):
                msgs += mav.parse_buffer(conn.recv(65536)) or []
            conn.close()  # the boat reconnects within a second or so
    finally:
        e.stop()
        srv.close()


def test_signing_key_from_config_file(tmp_path):
    from types import SimpleNamespace

    import yaml

    from usvlink_sim.cli import build

    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex() + "\n")
    port = free_port()
    cfg = {"fleet": "t", "vessels": [{"id": "a", "link": f"udpout:127.0.0.1:{port}", "sysid": 1}],
           "mission": {"goal": {"x_m": 1.0, "y_m": 0.0}},
           "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 30.0},
           "mavlink": {"signing_key_file": str(key_file)}, "emulator": {"speedup": 10.0}}
    (tmp_path / "f.yaml").write_text(yaml.safe_dump(cfg))
    args = SimpleNamespace(config=str(tmp_path / "f.yaml"), boats=None, base_port=0, home="-35,149", tcp=False,
                           speedup=None, out=None, control_port=None, duration=None, quiet=True, output=None)
    e = build(args)
    try:
        assert e.links[0].signing and e.links[0].mav.signing.secret_key == KEY
    finally:
        e.finish()
    key_file.write_bytes(b"short")
    from usvlink.config import ConfigError

    with pytest.raises(ConfigError) as err:
        build(args)
    assert err.value.path == "mavlink.signing_key_file"


def test_nan_and_infinity_in_valid_frames_never_move_or_break_a_boat(make):
    e, port = make()
    c = GcsClient(port)
    ready(c)
    nan, inf = float("nan"), float("inf")
    bad = [
        M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 3559, 0, 0, 0, nan, 1.0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 2535, 0, 0, 0, 1.0, 0.0, 0, 0, 0, 0, inf, 0),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 3580, nan, 1.0, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, nan, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0, nan, inf, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, nan, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, nan, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(1, 1, b"WP_SPEED", nan, M.MAV_PARAM_TYPE_REAL32),
    ]
    for m in bad:
        c.send(m)
    time.sleep(0.3)
    b = e.boat("b1")
    assert b.hull.speed_mps == 0.0 and math.isfinite(b.hull.x_m) and b.params["WP_SPEED"] == 2.0
    assert b.counters["malformed"] >= 4
    c.drain()
    assert c.set_interval(M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 5).result == M.MAV_RESULT_ACCEPTED
    assert c.wait("GLOBAL_POSITION_INT").lat != 0  # still streaming, still answering
