"""The emulator as an attacker finds it (issue 14 item 4): real `usvlink emulate` processes and
real sockets for the flood, in-process boats over real loopback sockets for the rest.

- a flood of 65 KB datagrams at one boat's port does not slow any boat's clock;
- one-byte senders from many source ports never become clients, and strangers sending valid
  MAVLink cannot evict a ground station that is talking;
- with signing on, a sender whose packets fail signing is never a client (gets no telemetry);
- target checks as ArduRover makes them: a broadcast (target 0) COMMAND_LONG disarm is obeyed
  from any sysid without signing (as ArduRover does), refused with signing, and refused from a
  sysid other than SYSID_MYGCS with SYSID_ENFORCE.
"""
from __future__ import annotations

import json
import os
import socket
import threading
import time

from conftest import free_port, free_port_block
from emulator_harness import GcsClient, M, start_emulator, stop_emulator, wait_for_boat
from test_emulator_conformance import make, ready  # noqa: F401  (the in-process emulator fixture)

from usvlink_sim.mavlink_io import MAX_RX_DATAGRAM_BYTES, MAX_UDP_CLIENTS
from usvlink_sim.vehicle import GUIDED


def _boot_ms(client: GcsClient, timeout: float = 3.0) -> int:
    client.drain()
    return client.wait("GLOBAL_POSITION_INT", timeout=timeout).time_boot_ms


def test_oversized_datagram_flood_at_one_boat_keeps_every_boats_clock(tmp_path):
    """65 KB of zeros (the costliest garbage to parse: 14 ms each) at 50 a second at boat 1's port,
    for 4 s at 20x: each of the three boats' time_boot_ms advances at the speed-up (within 15 %; parsed,
    the flood held them to 15x)."""
    base = free_port_block(3)
    speedup = 20.0
    proc = start_emulator("--boats", "3", "--base-port", str(base), "--speedup", str(speedup), "--quiet",
                          out=tmp_path)
    clients = []
    try:
        for i in range(3):
            wait_for_boat(base + i)
        clients = [GcsClient(base + i, target=i + 1) for i in range(3)]
        for c in clients:
            c.heartbeat()
            c.wait("GLOBAL_POSITION_INT")
        stop = threading.Event()
        sent = [0]

        def flood():
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            junk = bytes(65000)
            next_t = time.monotonic()
            while not stop.is_set():
                s.sendto(junk, ("127.0.0.1", base))
                sent[0] += 1
                next_t += 0.02
                time.sleep(max(0.0, next_t - time.monotonic()))
            s.close()

        t = threading.Thread(target=flood, daemon=True)
        start_ms = [_boot_ms(c) for c in clients]
        wall0 = time.monotonic()
        t.start()
        time.sleep(4.0)
        for c in clients:
            c.heartbeat()
        end_ms = [_boot_ms(c) for c in clients]
        wall = time.monotonic() - wall0
        stop.set()
        t.join()
        assert sent[0] >= 150  # the flood ran (50/s for 4 s, give or take a loaded machine)
        for i, (a, b) in enumerate(zip(start_ms, end_ms)):
            rate = (b - a) / 1000.0 / wall
            assert rate >= 0.85 * speedup, f"boat{i + 1}: sim clock at {rate:.2f}x under the flood, not {speedup}x"
    finally:
        for c in clients:
            c.close()
        err = stop_emulator(proc)
    assert "Traceback" not in err
    summary = json.loads((tmp_path / "emulator-summary.json").read_text())
    assert summary["boats"][0]["link"]["oversized"] >= 150


def test_a_datagram_of_several_whole_frames_up_to_the_bound_is_still_read(make):
    e, port = make()
    c = GcsClient(port)
    ready(c, arm=False, mode=None)
    frames = b""
    cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                                         0, 0, 0, 0, 0, 0)
    while len(frames) + 41 <= MAX_RX_DATAGRAM_BYTES:
        frames += cmd.pack(c.mav)
        c.mav.seq = (c.mav.seq + 1) % 256
    c.drain()
    c.send_raw(frames)
    got = [m for m in c.collect(0.5) if m.get_type() == "AUTOPILOT_VERSION"]
    assert len(got) >= 40  # every frame of it acted on
    c.send_raw(frames + bytes(MAX_RX_DATAGRAM_BYTES))  # one byte over: dropped whole, unparsed
    assert not [m for m in c.collect(0.5) if m.get_type() == "AUTOPILOT_VERSION"]
    assert e.link("b1").stats["oversized"] == 1


def test_one_byte_senders_from_many_ports_never_evict_the_ground_station(make):
    e, port = make()
    gcs = GcsClient(port)
    ready(gcs, arm=False, mode=None)
    strangers = []
    for _ in range(40):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.sendto(b"\x00", ("127.0.0.1", port))
        strangers.append(s)
    time.sleep(0.3)
    link = e.link("b1")
    assert len(link.udp_clients) == 1  # garbage never makes a client
    gcs.drain()
    gcs.heartbeat()
    gcs.wait("GLOBAL_POSITION_INT")  # still served
    for s in strangers:
        s.setblocking(False)
        try:
            assert not s.recv(65536), "a one-byte sender got telemetry"
        except BlockingIOError:
            pass
        s.close()


def test_strangers_with_valid_mavlink_cannot_evict_a_talking_ground_station(make):
    e, port = make()
    gcs = GcsClient(port)
    ready(gcs, arm=False, mode=None)
    strangers = [GcsClient(port, sysid=100 + i) for i in range(MAX_UDP_CLIENTS + 24)]
    for s in strangers:
        s.heartbeat()
    time.sleep(0.3)
    link = e.link("b1")
    assert len(link.udp_clients) == MAX_UDP_CLIENTS
    assert link.stats["clients_refused"] >= 24
    assert gcs.sock.getsockname() in link.udp_clients
    gcs.drain()
    gcs.heartbeat()
    gcs.wait("GLOBAL_POSITION_INT")
    for s in strangers:
        s.close()


def test_with_signing_a_sender_whose_packets_fail_signing_gets_no_telemetry(make):
    key = os.urandom(32)
    e, port = make(key=key)
    bad = GcsClient(port)  # unsigned
    wrong = GcsClient(port, key=os.urandom(32))
    for c in (bad, wrong):
        for _ in range(3):
            c.heartbeat()
            c.send(M.MAVLink_radio_status_message(0, 0, 0, 0, 0, 0, 0))  # unsigned RADIO_STATUS passes
        assert not c.collect(0.5), "a sender whose packets fail signing got telemetry"
    good = GcsClient(port, key=key)
    good.heartbeat()
    good.wait("GLOBAL_POSITION_INT")
    assert len(e.link("b1").udp_clients) == 1
    assert e.link("b1").stats["signing_rejected"] >= 6


def _broadcast_disarm(c: GcsClient) -> None:
    c.send(M.MAVLink_command_long_message(0, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))


def test_broadcast_disarm_is_obeyed_from_any_sysid_as_ardurover_does(make):
    """MAVLink_routing takes target_system 0 as addressed to every system and accept_packet takes
    any sysid unless SYSID_ENFORCE: the boat disarms. (The service's defence is signing.)"""
    e, port = make()
    gcs = GcsClient(port)
    ready(gcs, arm=True, mode=GUIDED)
    attacker = GcsClient(port, sysid=77, compid=1)
    _broadcast_disarm(attacker)
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=3)
    assert not e.boat("b1").armed
    attacker.close()


def test_broadcast_disarm_is_refused_with_signing(make):
    key = os.urandom(32)
    e, port = make(key=key)
    gcs = GcsClient(port, key=key)
    ready(gcs, arm=True, mode=GUIDED)
    attacker = GcsClient(port, sysid=255, compid=190)  # even with the GCS's own sysid
    _broadcast_disarm(attacker)
    gcs.collect(0.5)
    assert e.boat("b1").armed
    assert e.link("b1").stats["signing_rejected"] >= 1
    attacker.close()


def test_sysid_enforce_refuses_a_broadcast_disarm_from_another_sysid(make):
    e, port = make(params={"SYSID_ENFORCE": 1})
    gcs = GcsClient(port)
    ready(gcs, arm=True, mode=GUIDED)
    attacker = GcsClient(port, sysid=77)
    _broadcast_disarm(attacker)
    attacker.collect(0.5)
    assert e.boat("b1").armed and e.boat("b1").counters["not_from_gcs"] >= 1
    _broadcast_disarm(gcs)  # from SYSID_MYGCS it is obeyed
    gcs.wait("HEARTBEAT", lambda m: not m.base_mode & 128, timeout=3)
    attacker.close()


def test_commands_to_another_component_are_not_acted_on(make):
    e, port = make()
    gcs = GcsClient(port)
    ready(gcs, arm=True, mode=GUIDED)
    gcs.send(M.MAVLink_command_long_message(1, 154, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    gcs.send(M.MAVLink_command_long_message(0, 154, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0))
    gcs.collect(0.5)
    assert e.boat("b1").armed
