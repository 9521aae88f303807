"""The vessel link against a tiny pymavlink boat over real loopback sockets."""
from __future__ import annotations

import math
import select
import socket
import struct
import subprocess
import sys
import time

import pytest

from conftest import free_port
from mavboat import HOME, TinyBoat
from usvlink.config import MavlinkConfig, VesselConfig
from usvlink.mavlink.link import (FORCE_ARM_MAGIC, GUIDED, TYPE_MASK_HEADING, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY,
                                  VesselLink)
from usvlink.mavlink.wire import FrameParser, mavlink, new_mav, read_signing_key, signing_timestamp


def make_link(port, sysid=1, speedup=1.0, **kw):
    v = VesselConfig(id="usv0", link=f"udpout:127.0.0.1:{port}", sysid=sysid)
    cfg = MavlinkConfig(**kw.pop("mav", {}))
    return VesselLink(v, cfg, speedup=speedup, frame=HOME, **kw)


def pump(link, secs=0.2):
    end = time.monotonic() + secs
    while time.monotonic() < end:
        r, _, _ = select.select([link.fileno()], [], [], 0.02)
        if r:
            link.on_readable()


@pytest.fixture
def boat_and_link():
    port = free_port()
    boat = TinyBoat(port)
    link = make_link(port)
    link.send_heartbeat()  # the service speaks first (udpout); the boat learns our address
    assert boat.recv_all()[0].get_type() == "HEARTBEAT"
    yield boat, link
    link.close()
    boat.close()


def test_telemetry_in_local_enu_and_our_heartbeat_identity(boat_and_link):
    boat, link = boat_and_link
    hb = boat.received[0]
    assert (hb.get_srcSystem(), hb.get_srcComponent(), hb.type) == (255, 191, mavlink.MAV_TYPE_GCS)
    assert hb.get_header().mlen > 0 and hb._header.incompat_flags == 0 and hb.get_msgbuf()[0] == 0xFD  # MAVLink 2
    boat.heartbeat(mode=GUIDED, armed=True)
    boat.position(1234, north=12.0, east=-7.5, vn=1.0, ve=-0.5, hdg=27000)
    boat.send(boat.mav.attitude_encode(1250, 0, 0, 3.14159 / 2, 0, 0, 0))
    pump(link)
    t = link.telemetry
    assert t.x_m == pytest.approx(-7.5, abs=0.02) and t.y_m == pytest.approx(12.0, abs=0.02)
    assert (t.vx_mps, t.vy_mps) == pytest.approx((-0.5, 1.0))
    assert t.course_rad == pytest.approx(3.14159, abs=1e-3)  # 270 deg compass = west = pi in ENU
    assert link.yaw_rad == pytest.approx(0.0, abs=1e-4)  # compass east = ENU 0
    assert link.in_guided and link.armed and link.has_gps_fix


def test_garbage_datagrams_are_dropped_and_counted_valid_ones_survive(boat_and_link):
    boat, link = boat_and_link
    good = boat.position(1000, north=1.0)
    boat.send_raw(good[:9])  # a truncated frame: would eat the next one without a parser reset
    boat.send_raw(b"\xfd\xff" + bytes(range(200)))
    boat.send_raw(bytes(good[:-1]) + bytes([good[-1] ^ 0xFF]))  # bad CRC
    boat.position(1100, north=2.0)
    pump(link)
    assert link.telemetry.time_boot_ms == 1100 and link.telemetry.y_m == pytest.approx(2.0, abs=0.02)
    assert link.bad_frames >= 2
    assert link.counters.rx_messages == 2


def test_other_systems_and_components_are_ignored_and_counted(boat_and_link):
    boat, link = boat_and_link
    boat.position(500, north=5.0, mav=new_mav(7, 1))  # a boat not in the config
    boat.heartbeat(mode=GUIDED, mav=new_mav(1, 191))  # another component on our boat's system
    pump(link)
    assert link.telemetry is None and link.custom_mode is None
    assert link.counters.foreign_messages == 2


def test_heartbeat_is_paced_by_the_vehicle_clock():
    port = free_port()
    boat = TinyBoat(port)
    link = make_link(port, speedup=10.0)
    try:
        link.poll()
        boat.recv_all(0.1)
        # the boat's clock runs 10x: 3 vehicle seconds in 0.3 s of wall time must give ~3 heartbeats
        t0 = time.monotonic()
        n0 = link.counters.heartbeats_sent
        tbm = 0
        while time.monotonic() - t0 < 0.3:
            tbm = int((time.monotonic() - t0) * 10_000)
            boat.position(tbm)
            pump(link, 0.01)
            link.poll()
        sent = link.counters.heartbeats_sent - n0
        assert 2 <= sent <= 5, sent
    finally:
        link.close()
        boat.close()


def test_freshness_by_vehicle_clock(boat_and_link):
    boat, link = boat_and_link
    link.speedup = 10.0
    boat.position(10_000)
    pump(link, 0.05)
    now = time.monotonic()
    assert link.is_fresh(now)
    # 1.5 s of vehicle time is 0.15 s of wall time at 10x
    assert not link.is_fresh(now + 0.2)
    boat.position(12_000)
    pump(link, 0.05)
    assert link.is_fresh(time.monotonic())


def test_command_ack_retry_and_timeout(boat_and_link):
    boat, link = boat_and_link
    link.cfg = MavlinkConfig(command_timeout_s=0.1, command_retries=2)
    pc = link.arm()
    first = [m for m in boat.recv_all(0.05) if m.get_type() == "COMMAND_LONG"]
    assert first and first[0].command == 400 and first[0].param1 == 1 and first[0].param2 == 0
    time.sleep(0.12)
    link.poll()  # no ack: retried with confirmation 1
    again = [m for m in boat.recv_all(0.05) if m.get_type() == "COMMAND_LONG"]
    assert again and again[0].confirmation == 1
    boat.send(boat.mav.command_ack_encode(400, mavlink.MAV_RESULT_ACCEPTED))
    pump(link, 0.05)
    assert pc.result == "accepted" and pc.attempts == 2
    # a command nobody answers times out after its retries
    pc2 = link.set_mode(GUIDED)
    for _ in range(4):
        time.sleep(0.11)
        link.poll()
    assert pc2.result == "timeout" and pc2.attempts == 3
    modes = [m for m in boat.recv_all(0.05) if m.get_type() == "COMMAND_LONG" and m.command == 176]
    assert len(modes) == 3 and modes[0].param2 == GUIDED
    # a refusal is reported as such, and a forced arm carries the magic number
    pc3 = link.arm(force=True)
    m = [m for m in boat.recv_all(0.05) if m.get_type() == "COMMAND_LONG"][-1]
    assert m.param2 == FORCE_ARM_MAGIC
    boat.send(boat.mav.command_ack_encode(400, mavlink.MAV_RESULT_DENIED))
    pump(link, 0.05)
    assert pc3.result == "rejected"


def test_cancelled_commands_are_never_retried(boat_and_link):
    """A vessel gone hands-off: what was in flight (a GUIDED request, queued telemetry rates) is dropped."""
    boat, link = boat_and_link
    link.cfg = MavlinkConfig(command_timeout_s=0.1, command_retries=3)
    pc = link.set_mode(GUIDED)
    link.request_telemetry(10.0)
    assert len([m for m in boat.recv_all(0.05) if m.get_type() == "COMMAND_LONG"]) == 2
    link.cancel_commands()
    for _ in range(3):
        time.sleep(0.11)
        link.poll()
    assert not [m for m in boat.recv_all(0.05) if m.get_type() == "COMMAND_LONG"]
    assert pc.result == "cancelled" and not link.telemetry_request_pending()


def test_guided_targets_and_message_intervals(boat_and_link):
    boat, link = boat_and_link
    link.request_telemetry(10.0)
    link.send_velocity(0.6, -0.8)  # ENU: east 0.6, south 0.8
    link.send_position(10.0, 20.0)
    link.send_heading(math.radians(-30.0))  # ENU: 30 deg south of east, compass 120 deg
    msgs = boat.recv_all(0.1)
    # the message intervals one at a time: COMMAND_ACK names only the command
    intervals = [m for m in msgs if m.get_type() == "COMMAND_LONG" and m.command == 511]
    assert [(m.param1, m.param2) for m in intervals] == [(33, 100_000)] and link.telemetry_request_pending()
    boat.send(boat.mav.command_ack_encode(511, mavlink.MAV_RESULT_ACCEPTED))
    pump(link, 0.05)
    second = [m for m in boat.recv_all(0.1) if m.get_type() == "COMMAND_LONG" and m.command == 511]
    assert [(m.param1, m.param2) for m in second] == [(30, 100_000)]
    boat.send(boat.mav.command_ack_encode(511, mavlink.MAV_RESULT_ACCEPTED))
    pump(link, 0.05)
    assert not link.telemetry_request_pending()
    targets = [m for m in msgs if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    vel, pos, hdg = targets
    # heading only (velocity, position, acceleration and yaw rate ignored): a turn on the spot
    assert hdg.type_mask == TYPE_MASK_HEADING == 0x9FF and hdg.yaw == pytest.approx(math.radians(120.0))
    assert link.counters.heading_targets == 1 and link.counters.velocity_targets == 1
    assert vel.type_mask == TYPE_MASK_VELOCITY == 3559 and (vel.vx, vel.vy) == pytest.approx((-0.8, 0.6))
    assert vel.type_mask & 0x1C0 == 0x1C0 and pos.type_mask & 0x1C0 == 0x1C0  # acceleration ignored
    assert vel.target_system == 1 and vel.target_component == 1
    assert pos.type_mask == TYPE_MASK_POSITION
    x, y = HOME.to_local(pos.lat_int, pos.lon_int)
    assert (x, y) == pytest.approx((10.0, 20.0), abs=0.02)


def test_signing_both_ways(tmp_path):
    key = bytes(range(32))
    keyfile = tmp_path / "key.hex"
    keyfile.write_text(key.hex() + "\n")
    assert read_signing_key(keyfile) == key
    port = free_port()
    boat = TinyBoat(port)
    boat.parser.mav.signing.secret_key = key  # the boat verifies our signatures
    boat.parser.mav.signing.timestamp = signing_timestamp(time.time())
    link = make_link(port, signing_key=key)
    try:
        link.send_heartbeat()
        link.send_heartbeat()
        got = boat.recv_all()
        assert len(got) == 2 and all(m._signed for m in got)
        assert boat.parser.bad_frames == 0
        assert 0 < got[1]._header.incompat_flags and got[0].get_msgbuf()[-13] == 0  # link id 0
        # the boat signs; unsigned or wrongly signed input is dropped and counted
        bmav = new_mav(1, 1)
        bmav.signing.secret_key, bmav.signing.sign_outgoing = key, True
        bmav.signing.timestamp = signing_timestamp(time.time())
        boat.position(100, north=1.0, mav=bmav)
        boat.position(200, north=2.0)  # unsigned
        wrong = new_mav(1, 1)
        wrong.signing.secret_key, wrong.signing.sign_outgoing = bytes(32), True
        wrong.signing.timestamp = signing_timestamp(time.time())
        boat.position(300, north=3.0, mav=wrong)
        pump(link)
        assert link.telemetry.time_boot_ms == 100
        assert link.bad_frames == 2
    finally:
        link.close()
        boat.close()


def test_tlog_is_readable_by_mavlogdump(tmp_path, boat_and_link):
    boat, _ = boat_and_link
    port = boat.sock.getsockname()[1]
    tlog = tmp_path / "usv0.tlog"
    link = make_link(port, tlog_path=tlog)
    link.send_heartbeat()
    boat.recv_all(0.1)
    boat.heartbeat(mode=GUIDED)
    boat.position(777, north=3.0)
    pump(link)
    link.send_velocity(1.0, 0.0)
    link.close()
    r = subprocess.run([sys.executable, "-m", "pymavlink.tools.mavlogdump", str(tlog)],
                       capture_output=True, text=True, timeout=60)
    if r.returncode != 0 or not r.stdout:  # older pymavlink installs the tool as a script only
        import shutil
        r = subprocess.run([shutil.which("mavlogdump.py") or "mavlogdump.py", str(tlog)],
                           capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for t in ("HEARTBEAT", "GLOBAL_POSITION_INT", "SET_POSITION_TARGET_GLOBAL_INT"):
        assert t in r.stdout
    assert "time_boot_ms : 777" in r.stdout or "'time_boot_ms': 777" in r.stdout or "777" in r.stdout
    # each record: an 8-byte big-endian timestamp near now, then a MAVLink 2 frame
    raw = tlog.read_bytes()
    (us,) = struct.unpack(">Q", raw[:8])
    assert abs(us / 1e6 - time.time()) < 60 and raw[8] == 0xFD


def test_udpin_answers_the_autopilot_it_heard_and_tcp_reconnects():
    port = free_port()
    v = VesselConfig(id="usv0", link=f"udpin:127.0.0.1:{port}", sysid=1)
    link = VesselLink(v, MavlinkConfig(), frame=HOME)
    try:
        assert not link.transport.send(b"x")  # nobody to talk to yet
        boat_mav = new_mav(1, 1)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind(("127.0.0.1", 0))
        s.sendto(boat_mav.heartbeat_encode(11, 3, 1, GUIDED, 4).pack(boat_mav), ("127.0.0.1", port))
        pump(link, 0.1)
        assert link.in_guided
        link.send_heartbeat()
        s.settimeout(1)
        data = s.recv(1000)
        assert FrameParser(new_mav(1, 1)).parse_datagram(data)[0].get_type() == "HEARTBEAT"
        s.close()
    finally:
        link.close()
    # tcp: a link to a port nobody listens on does not raise, and connects once somebody does
    tport = free_port(socket.SOCK_STREAM)
    v = VesselConfig(id="usv0", link=f"tcp:127.0.0.1:{tport}", sysid=1)
    link = VesselLink(v, MavlinkConfig(), frame=HOME)
    try:
        assert link.fileno() == -1
        link.send_heartbeat()  # dropped and counted
        assert link.transport.send_errors == 1
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(("127.0.0.1", tport))
        srv.listen(1)
        time.sleep(1.05)
        link.poll()
        assert link.fileno() >= 0
        c, _ = srv.accept()
        boat_mav = new_mav(1, 1)
        frames = b"".join(boat_mav.heartbeat_encode(11, 3, 129, GUIDED, 4).pack(boat_mav) for _ in range(3))
        c.sendall(frames[:7])
        c.sendall(frames[7:])  # a stream: frames split across reads still parse
        pump(link, 0.1)
        assert link.in_guided and link.armed and link.counters.rx_messages == 3
        c.close()
        srv.close()
    finally:
        link.close()


def test_serial_link_over_a_pseudo_terminal():
    """A serial link (device,baud) through termios, against a pty standing in for the autopilot's UART."""
    import os

    master, slave = os.openpty()
    path = os.ttyname(slave)
    v = VesselConfig(id="usv0", link=f"{path},115200", sysid=1)
    link = VesselLink(v, MavlinkConfig(), frame=HOME)
    try:
        assert link.fileno() >= 0 and not link.transport.datagram
        boat_mav = new_mav(1, 1)
        lat, lon = HOME.to_global(3.0, 4.0)
        hb = boat_mav.heartbeat_encode(11, 3, 129, GUIDED, 4).pack(boat_mav)
        gpi = boat_mav.global_position_int_encode(500, int(lat), int(lon), 0, 0, 0, 0, 0, 0).pack(boat_mav)
        os.write(master, hb[:5])  # a byte stream: a frame split across reads still parses,
        os.write(master, hb[5:] + b"\x00garbage" + gpi)  # and junk between frames is skipped
        pump(link, 0.2)
        assert link.in_guided and link.armed
        assert link.telemetry.x_m == pytest.approx(3.0, abs=0.02) and link.telemetry.y_m == pytest.approx(4.0, abs=0.02)
        link.send_velocity(1.0, 0.0)
        time.sleep(0.05)
        got = FrameParser(new_mav(1, 1)).parse_stream(os.read(master, 4096))
        assert got and got[-1].get_type() == "SET_POSITION_TARGET_GLOBAL_INT" and got[-1].vy == pytest.approx(1.0)
    finally:
        link.close()
        os.close(master)
        os.close(slave)


def test_tcpin_waits_for_a_client_and_takes_the_next_one_after_a_drop():
    """tcpin: the service listens; no client is not an error; each (re)connecting autopilot is served."""
    port = free_port(socket.SOCK_STREAM)
    v = VesselConfig(id="usv0", link=f"tcpin:127.0.0.1:{port}", sysid=1)
    link = VesselLink(v, MavlinkConfig(), frame=HOME)
    boat_mav = new_mav(1, 1)
    try:
        for mode in (GUIDED, 4):  # a first client, then another after the first dropped
            link.poll()  # nobody connected: nothing to do, nothing raised
            assert not link.transport.send(b"x")
            c = socket.create_connection(("127.0.0.1", port), timeout=1)
            frames = b"".join(boat_mav.heartbeat_encode(11, 3, 129, mode, 4).pack(boat_mav) for _ in range(2))
            c.sendall(frames[:9])
            time.sleep(0.05)
            c.sendall(frames[9:])
            pump(link, 0.2)
            link.poll()
            assert link.custom_mode == mode and link.armed
            link.send_heartbeat()
            c.settimeout(1)
            got = FrameParser(new_mav(1, 1)).parse_stream(c.recv(1000))
            beats = [m for m in got if m.get_type() == "HEARTBEAT"]  # (beside the autopilot parameters asked)
            assert beats and beats[0].get_srcSystem() == 255
            c.close()
            pump(link, 0.2)  # the peer closed: dropped, back to listening
            assert link.transport.fd == -1
    finally:
        link.close()


def test_pymavlink_uses_the_fast_crc():
    # fastcrc is a dependency: without it pymavlink falls back to a pure-Python CRC, 4x slower to pack
    assert mavlink.x25crc.__name__ == "_x25crc_fast"
    frame = new_mav(1, 1).heartbeat_encode(10, 8, 0, 0, 0).pack(new_mav(1, 1))
    assert [m.get_type() for m in FrameParser(new_mav(255, 191)).parse_datagram(frame)] == ["HEARTBEAT"]


def test_pose_is_carried_forward_from_its_reports_with_their_velocity_and_yaw_rate(boat_and_link):
    boat, link = boat_and_link
    boat.position(1000, north=10.0, east=0.0, vn=1.0, ve=2.0)
    boat.send(boat.mav.attitude_encode(1000, 0, 0, math.pi / 2, 0, 0, 0.5))  # compass east, turning right
    pump(link)
    _, at = link._clock_ref  # when the vessel's clock read 1.000 s
    x, y, heading = link.pose_now(at)
    assert (x, y) == pytest.approx((0.0, 10.0), abs=0.02) and heading == pytest.approx(0.0, abs=1e-6)
    x, y, heading = link.pose_now(at + 0.2)
    assert (x, y) == pytest.approx((0.4, 10.2), abs=0.02)
    assert heading == pytest.approx(-0.1, abs=1e-6)  # right turn: clockwise, negative in ENU
    x, y, _ = link.pose_now(at + 30.0)  # never further than the telemetry timeout (1.5 s)
    assert (x, y) == pytest.approx((3.0, 11.5), abs=0.02)
    x, y, heading = link.pose_now(at + 0.2, carry=False)  # a stale vessel: where it last said it was
    assert (x, y) == pytest.approx((0.0, 10.0), abs=0.02) and heading == pytest.approx(0.0, abs=1e-6)
