"""Real Zenoh sessions on loopback: two processes, liveliness, malformed samples, `usvlink obstacle add`."""
from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import free_port
from usvlink.bus import FleetBus, VesselState
from usvlink.bus.session import build_config, open_session
from usvlink.config import ConfigError, ZenohConfig

HERE = Path(__file__).resolve().parent
pytestmark = pytest.mark.timeout(60)  # a blocked readline on a hung child must not hang CI
FLEET = "bustest"


def tcp_port() -> int:
    return free_port(socket.SOCK_STREAM)


def listening_cfg(port: int) -> ZenohConfig:
    return ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",))


def wait_for(pred, bus: FleetBus, timeout_s: float = 5.0):
    """Poll ``bus`` until ``pred(snapshot)`` holds; the last snapshot either way."""
    deadline = time.monotonic() + timeout_s
    while True:
        snap = bus.poll(time.monotonic())
        if pred(snap) or time.monotonic() > deadline:
            return snap
        time.sleep(0.02)


@contextlib.contextmanager
def peer_process(port: int, *extra: str):
    """tests/bus_peer.py driving usv2 and usv3, connected to ``port``; always killed at the end."""
    proc = subprocess.Popen(
        [sys.executable, str(HERE / "bus_peer.py"), "--fleet", FLEET, "--connect", f"tcp/127.0.0.1:{port}",
         "--own", "usv2,usv3", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        assert line.strip() == "ready", proc.stderr.read() if proc.poll() is not None else line
        yield proc
    finally:
        proc.kill()
        proc.wait(10)


def own_state(vid: str = "usv0") -> VesselState:
    return VesselState(id=vid, lat_deg=-35.0, lon_deg=149.0, heading_deg=0.0, speed_mps=1.0, mode="GUIDED")


def test_two_processes_exchange_states_obstacles_formation_and_drop_garbage():
    port = tcp_port()
    with FleetBus(listening_cfg(port), FLEET, ["usv0"]) as bus:
        with peer_process(port, "--garbage", "--obstacle") as proc:
            snap = wait_for(lambda s: {"usv2", "usv3"} <= set(s.peers) and s.obstacles and s.formation
                            and s.counters.get("dropped", 0) >= 5, bus)
            assert snap.peers["usv2"].alive and snap.peers["usv3"].alive
            assert snap.peers["usv3"].state.lat_deg == pytest.approx(-34.99999)
            assert snap.peers["usv2"].state.mode == "GUIDED" and snap.peers["usv2"].state.commanded
            (obs,) = snap.obstacles
            assert obs.key == ("peer", "buoy") and obs.obstacle.radius_m == 6.0
            assert snap.formation.leader_id == "usv2" and snap.formation.heading_deg == 90.0
            # the malformed samples were dropped and counted by reason, and made nothing up
            for reason in ("not_json", "bad_version", "key_mismatch", "too_large", "unknown_key"):
                assert snap.counters.get(f"dropped.{reason}", 0) >= 1, (reason, dict(snap.counters))
            assert set(snap.peers) == {"usv2", "usv3"}
            # and the other way: the peer process sees our vessel alive once we publish
            bus.publish_state(own_state())
            deadline = time.monotonic() + 5
            line = ""
            while time.monotonic() < deadline and not line.startswith("peer usv0"):
                bus.publish_state(own_state())
                line = proc.stdout.readline()
            assert line.strip() == "peer usv0"


def test_liveliness_token_vanishes_when_the_peer_is_killed():
    port = tcp_port()
    with FleetBus(listening_cfg(port), FLEET, ["usv0"]) as bus:
        with peer_process(port) as proc:
            snap = wait_for(lambda s: {"usv2", "usv3"} <= s.alive and "usv2" in s.peers, bus)
            assert {"usv2", "usv3"} <= snap.alive
            proc.send_signal(signal.SIGKILL)
            t_kill = time.monotonic()
            snap = wait_for(lambda s: not ({"usv2", "usv3"} & s.alive), bus, timeout_s=5.0)
            assert not ({"usv2", "usv3"} & snap.alive), "token outlived a killed process"
            assert time.monotonic() - t_kill < 3.0  # a dead TCP link, not the 10 s lease
            assert not snap.peers["usv2"].alive and snap.peers["usv2"].state.id == "usv2"  # last state kept
            assert "usv0" in snap.alive  # our own token is still up


def test_sigterm_closes_the_session_and_the_process_exits():
    """A process with callback subscribers must not hang at exit (the session is closed in `with`)."""
    port = tcp_port()
    with FleetBus(listening_cfg(port), FLEET, ["usv0"]) as bus:
        with peer_process(port) as proc:
            wait_for(lambda s: "usv2" in s.alive, bus)
            proc.send_signal(signal.SIGTERM)
            assert proc.wait(5) == 0
            snap = wait_for(lambda s: "usv2" not in s.alive, bus, timeout_s=2.0)
            assert "usv2" not in snap.alive


def test_clients_reach_each_other_through_a_router_session():
    """There is no zenohd: a Python session in router mode relays for clients that do not listen."""
    port = tcp_port()
    router = open_session(ZenohConfig(mode="router", listen=(f"tcp/127.0.0.1:{port}",)))
    try:
        client = ZenohConfig(mode="client", listen=(), connect=(f"tcp/127.0.0.1:{port}",))
        with FleetBus(client, FLEET, ["usv0"]) as a, FleetBus(client, FLEET, ["usv1"]) as b:
            deadline = time.monotonic() + 5
            snap = b.poll(0.0)
            while "usv0" not in snap.peers and time.monotonic() < deadline:
                a.publish_state(own_state())  # fire and forget: re-send until the route is up
                snap = wait_for(lambda s: "usv0" in s.peers, b, timeout_s=0.1)
            assert "usv0" in snap.peers and snap.peers["usv0"].alive
            assert "usv1" in wait_for(lambda s: "usv1" in s.alive, a).alive
    finally:
        router.close()


def test_busy_listen_port_is_a_config_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError) as e:
            FleetBus(listening_cfg(port), FLEET, ["usv0"]).open()
    assert e.value.path == "zenoh.listen" and "Address already in use" in e.value.problem


def test_publishing_after_close_is_counted_not_raised():
    bus = FleetBus(ZenohConfig(), FLEET, ["usv0"])
    with bus:
        assert bus.publish_state(own_state())
        assert not bus.publish_state(own_state("usv5"))  # not ours to publish
    assert not bus.publish_state(own_state())
    assert bus.counters["publish_errors"] == 2


# ---------------------------------------------------------------- `usvlink obstacle add` as a user runs it

def fleet_file(tmp_path: Path, port: int) -> Path:
    p = tmp_path / "fleet.yaml"
    p.write_text(textwrap.dedent(f"""\
        fleet: {FLEET}
        vessels:
          - {{id: usv0, link: "udpout:127.0.0.1:14551", sysid: 1}}
        mission:
          goal: {{x_m: 50, y_m: 0}}
        limits: {{leader_speed_mps: 1.5, follower_max_speed_mps: 2.0, max_turn_rate_dps: 30}}
        zenoh:
          listen: ["tcp/127.0.0.1:{port}"]
        """))
    return p


def usvlink(*args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "usvlink.cli", *args], capture_output=True, text=True,
                          timeout=timeout)


def test_obstacle_add_and_remove_reach_a_fleet_subscriber(tmp_path):
    port = tcp_port()
    cfg_file = fleet_file(tmp_path, port)
    with FleetBus(listening_cfg(port), FLEET, ["usv0"]) as bus:
        r = usvlink("obstacle", "add", "--config", str(cfg_file), "--lat", "-35.0002", "--lon", "149.0003",
                    "--radius-m", "7.5", "--ttl-s", "30", "--id", "rock1", "--repeat-s", "0.3")
        assert r.returncode == 0, r.stderr
        assert "usvlink/bustest/obstacles/cli/rock1" in r.stdout and "usv0" in r.stdout
        snap = wait_for(lambda s: s.counters.get("obstacles.received", 0) >= 2, bus)  # re-sent for late peers
        assert snap.counters["obstacles.received"] >= 2
        (obs,) = snap.obstacles
        o = obs.obstacle
        assert (o.source, o.id, o.lat_deg, o.lon_deg, o.radius_m) == ("cli", "rock1", -35.0002, 149.0003, 7.5)
        assert 28.0 < o.ttl_s <= 30.0 and obs.expires_s == pytest.approx(obs.received_s + o.ttl_s)
        assert bus.poll(obs.received_s + 30.0).obstacles == ()   # it expires by the TTL on our clock

        r = usvlink("obstacle", "add", "--config", str(cfg_file), "--lat", "-35.0", "--lon", "149.0",
                    "--radius-m", "3", "--id", "rock2", "--repeat-s", "0")
        assert r.returncode == 0, r.stderr
        snap = wait_for(lambda s: s.obstacles, bus)
        assert [a.obstacle.id for a in snap.obstacles] == ["rock2"]
        r = usvlink("obstacle", "remove", "--config", str(cfg_file), "--id", "rock2", "--repeat-s", "0")
        assert r.returncode == 0 and "withdrawn" in r.stdout, r.stderr
        snap = wait_for(lambda s: not s.obstacles, bus)
        assert snap.obstacles == () and snap.counters["obstacles.withdrawn"] == 1


def test_obstacle_add_without_a_fleet_fails_plainly(tmp_path):
    cfg_file = fleet_file(tmp_path, tcp_port())  # nobody listens there
    r = usvlink("obstacle", "add", "--config", str(cfg_file), "--lat", "-35", "--lon", "149",
                "--radius-m", "3", "--wait-s", "0.5")
    assert r.returncode == 1 and "no fleet subscriber" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("bad, field", [(["--radius-m", "0"], "--radius-m"), (["--radius-m", "nan"], "--radius-m"),
                                        (["--radius-m", "1", "--lat", "91"], "--lat"),
                                        (["--radius-m", "1", "--id", "a/b"], "--id")])
def test_obstacle_add_bad_arguments_exit_2(tmp_path, bad, field):
    cfg_file = fleet_file(tmp_path, tcp_port())
    args = ["--lat", "-35", "--lon", "149", *bad]
    r = usvlink("obstacle", "add", "--config", str(cfg_file), *args)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr


def test_obstacle_add_reaches_a_fleet_process_it_only_learns_of_through_gossip(tmp_path):
    """The two-process split: `obstacle add` connects to process A only, and process B (connected to A)
    still gets the obstacle, because peers learn of each other and the command re-sends for a while."""
    port = tcp_port()
    cfg_file = fleet_file(tmp_path, port)
    b_cfg = ZenohConfig(listen=(f"tcp/127.0.0.1:{tcp_port()}",), connect=(f"tcp/127.0.0.1:{port}",))
    with FleetBus(listening_cfg(port), FLEET, ["usv0"]) as a, FleetBus(b_cfg, FLEET, ["usv1"]) as b:
        assert "usv0" in wait_for(lambda s: "usv0" in s.alive, b).alive
        r = usvlink("obstacle", "add", "--config", str(cfg_file), "--lat", "-35.0", "--lon", "149.0",
                    "--radius-m", "4", "--id", "rock3")
        assert r.returncode == 0, r.stderr
        assert "usv0, usv1" in r.stdout
        for bus in (a, b):
            snap = wait_for(lambda s: s.obstacles, bus)
            assert [o.obstacle.id for o in snap.obstacles] == ["rock3"]


def test_cli_session_ids_are_ids_zenoh_accepts():
    # a sixteenth of plain hash prefixes start with 0, which zenoh refuses; obstacle ids are often random
    from usvlink.bus.inject import cli_session_id

    ids = {cli_session_id(FLEET, "cli", f"rock{i}") for i in range(64)}
    assert len(ids) == 64
    for zid in ids:
        assert len(zid) == 32
        build_config(ZenohConfig(), zid=zid)
