"""What a vessel link believes (issue 14 item 3), against pymavlink senders on real loopback sockets:
a udpin link talks only to its autopilot's address, spoofed datagrams from any other are dropped
unread and counted, and a reboot is seen in the autopilot's clock."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from conftest import REPO, free_port
from mavboat import HOME, TinyBoat
from test_link_mavlink import boat_and_link, pump  # noqa: F401  (the fixture)
from usvlink.config import ConfigError, MavlinkConfig, VesselConfig, load_fleet
from usvlink.mavlink.link import GUIDED, HOLD, VesselLink
from usvlink.mavlink.wire import FrameParser, mavlink, new_mav, read_signing_key


class Sender:
    """A UDP socket that speaks MAVLink 2 as ``sysid``/1 to 127.0.0.1:port, and hears answers."""

    def __init__(self, port: int, sysid: int = 1):
        self.port = port
        self.mav = new_mav(sysid, 1)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.3)

    @property
    def address(self) -> tuple:
        return self.sock.getsockname()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), ("127.0.0.1", self.port))
        self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self, mode: int, armed: bool = True) -> None:
        self.send(self.mav.heartbeat_encode(11, 3, 1 | 8 | (128 if armed else 0), mode, 4))

    def position(self, tbm: int, east: float = 0.0) -> None:
        lat, lon = HOME.to_global(east, 0.0)
        self.send(self.mav.global_position_int_encode(tbm, int(lat), int(lon), 0, 0, 0, 0, 0, 9000))

    def answers(self) -> list:
        out = []
        try:
            while True:
                out += FrameParser(new_mav(0, 0)).parse_datagram(self.sock.recv(65535))
        except (socket.timeout, BlockingIOError):
            return out

    def close(self) -> None:
        self.sock.close()


def udpin_link(port: int, **vessel) -> VesselLink:
    return VesselLink(VesselConfig(id="usv0", link=f"udpin:127.0.0.1:{port}", sysid=1, **vessel), MavlinkConfig(),
                      frame=HOME)


def test_udpin_never_answers_junk_and_locks_onto_the_first_autopilot_endpoint():
    port = free_port()
    link = udpin_link(port)
    junk, boat, spoof = Sender(port), Sender(port), Sender(port)
    try:
        junk.sock.sendto(b"\x00", ("127.0.0.1", port))  # one junk byte first: pymavlink's udpin would answer it
        pump(link, 0.1)
        link.send_heartbeat()
        assert link.transport.peer is None and not junk.answers()
        boat.heartbeat(GUIDED)
        pump(link, 0.1)
        assert link.transport.peer == boat.address and link.in_guided
        spoof.heartbeat(HOLD)  # the boat's own sysid, from another address: dropped unread
        spoof.position(999_999, east=30.0)
        junk.sock.sendto(b"\x00", ("127.0.0.1", port))
        pump(link, 0.1)
        assert link.in_guided and link.telemetry is None
        assert link.counters.foreign_datagrams == 4
        link.send_heartbeat()
        assert [m.get_type() for m in boat.answers()] == ["HEARTBEAT"]
        assert not spoof.answers() and not junk.answers()
    finally:
        for s in (junk, boat, spoof):
            s.close()
        link.close()


def test_udpin_with_an_autopilot_address_hears_no_one_else_even_first():
    port = free_port()
    boat = Sender(port)
    link = udpin_link(port, autopilot_address=f"127.0.0.1:{boat.address[1]}")
    spoof = Sender(port)
    try:
        spoof.heartbeat(HOLD)  # speaks as the autopilot, and first: still not heard
        pump(link, 0.1)
        assert link.heartbeat is None and link.counters.foreign_datagrams == 1
        boat.heartbeat(GUIDED)
        pump(link, 0.1)
        assert link.in_guided
        link.send_heartbeat()
        assert boat.answers() and not spoof.answers()
    finally:
        for s in (boat, spoof):
            s.close()
        link.close()


@pytest.mark.parametrize("vessel, field", [
    ({"link": "udpout:127.0.0.1:14550", "autopilot_address": "127.0.0.1:1"}, "autopilot_address"),
    ({"link": "udpin:0.0.0.0:14550", "autopilot_address": "0.0.0.0:5"}, "autopilot_address"),
    ({"link": "udpin:0.0.0.0:14550", "autopilot_address": "host"}, "autopilot_address"),
])
def test_autopilot_address_is_checked(vessel, field):
    from usvlink.config import load_dataclass

    with pytest.raises(ConfigError) as e:
        load_dataclass(VesselConfig, {"id": "usv0", "sysid": 1, **vessel}, "vessels[0]")
    assert e.value.path == f"vessels[0].{field}"


def test_udpout_hears_only_its_boat_a_spoofed_heartbeat_from_another_port_is_never_read(boat_and_link):
    boat, link = boat_and_link
    boat.heartbeat(mode=GUIDED, armed=True)
    pump(link, 0.1)
    assert link.in_guided
    spoof = Sender(link.transport.sock.getsockname()[1])
    spoof.heartbeat(HOLD)
    pump(link, 0.1)
    assert link.in_guided and link.counters.rx_datagrams == 1  # a connected socket: the kernel drops it
    spoof.close()


def test_a_reboot_is_seen_in_the_clock_and_the_old_position_is_stale(boat_and_link):
    boat, link = boat_and_link
    boat.position(812_300, north=5.0)
    pump(link, 0.1)
    assert link.is_fresh(time.monotonic()) and link.reboots == 0
    boat.position(812_000)  # 0.3 s older: a reordered datagram, dropped
    pump(link, 0.1)
    assert link.reboots == 0 and link.telemetry.time_boot_ms == 812_300
    boat.send(boat.mav.attitude_encode(1_200, 0, 0, 0, 0, 0, 0))  # its clock started again
    pump(link, 0.1)
    assert link.reboots == 1 and link.reboot_text == "its clock went back from 812.3 s to 1.2 s"
    assert not link.is_fresh(time.monotonic())  # the position from before the reboot is no news
    assert link.telemetry.y_m == pytest.approx(5.0, abs=0.01)  # but still where it was
    boat.position(1_300)
    pump(link, 0.1)
    assert link.is_fresh(time.monotonic()) and link.reboots == 1


def test_heard_again_after_a_silence_its_clock_is_unknown_until_a_time_boot_ms_says(boat_and_link):
    boat, link = boat_and_link
    boat.position(50_000)
    pump(link, 0.1)
    boat.recv_all(0.05)
    time.sleep(link.cfg.telemetry_timeout_s + 0.2)
    boat.heartbeat(mode=0, armed=False)
    pump(link, 0.1)
    assert link.clock_unknown
    link.request_clock()  # as the rules decide (test_vessel_rules)
    asked = [m for m in boat.recv_all() if m.get_type() == "COMMAND_LONG"]
    assert [(m.command, int(m.param1)) for m in asked] == [(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                                            mavlink.MAVLINK_MSG_ID_SYSTEM_TIME)]
    boat.send(boat.mav.system_time_encode(0, 900))
    pump(link, 0.1)
    assert not link.clock_unknown and link.reboots == 1


def test_keygen_writes_a_key_the_service_reads_owner_only_and_never_overwrites(tmp_path):
    key = tmp_path / "mavlink.key"

    def keygen(*extra):
        return subprocess.run([sys.executable, "-m", "usvlink.cli", "keygen", str(key), *extra], cwd=REPO,
                              capture_output=True, text=True, timeout=30)

    r = keygen()
    assert r.returncode == 0, r.stderr
    first = read_signing_key(key)
    assert len(first) == 32 and os.stat(key).st_mode & 0o777 == 0o600
    r = keygen()
    assert r.returncode == 2 and "exists" in r.stderr and read_signing_key(key) == first
    assert keygen("--force").returncode == 0 and read_signing_key(key) != first


def test_the_companion_config_signs():
    cfg = load_fleet(REPO / "configs" / "companion.yaml")
    assert cfg.mavlink.signing_key_file


def test_unsigned_links_beyond_loopback_are_named_for_the_start_up_warning():
    from dataclasses import replace
    from types import SimpleNamespace

    from usvlink.links import unsigned_exposed_links

    cfg = load_fleet(REPO / "configs" / "companion.yaml")
    vessels = [SimpleNamespace(id=v.id, member=SimpleNamespace(index=i)) for i, v in enumerate(cfg.vessels)]
    assert unsigned_exposed_links(cfg, vessels) == []  # signed
    unsigned = replace(cfg, mavlink=replace(cfg.mavlink, signing_key_file=None))
    assert unsigned_exposed_links(unsigned, vessels) == ["usv2 udpin:0.0.0.0:14550"]  # the UARTs are wires
    demo = load_fleet(REPO / "configs" / "fleet.yaml")
    demo_vessels = [SimpleNamespace(id=v.id, member=SimpleNamespace(index=i)) for i, v in enumerate(demo.vessels)]
    assert unsigned_exposed_links(demo, demo_vessels) == []  # loopback only
