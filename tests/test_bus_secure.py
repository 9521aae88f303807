"""The secured bus with real processes and real Zenoh sessions on 127.0.0.1: mutual TLS refuses a
process without the fleet's certificate, and the access control lets each identity publish only its
own keys, in a peer mesh and through `usvlink router`."""
from __future__ import annotations

import dataclasses
import logging
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from conftest import REPO, free_port
from usvlink.bus import FleetBus, keys
from usvlink.bus import session as bus_session
from usvlink.bus.access import access_for, identities, policy
from usvlink.certs import write_certs
from usvlink.config import ZenohConfig, load_fleet

PY = [sys.executable, "-m", "usvlink.cli"]
PEER = [sys.executable, str(REPO / "tests" / "secure_peer.py")]
WAIT_S = 30.0  # a loaded machine: processes start in seconds, not milliseconds
SETTLE_S = 2.0  # after the positive control arrived: what was refused had 40 puts to get through


def fleet_yaml(tmp_path: Path, port: int, **zenoh) -> Path:
    data = {
        "fleet": "sec",
        "origin": {"lat_deg": -35.363261, "lon_deg": 149.165230},
        "vessels": [{"id": f"usv{i}", "link": f"udpout:127.0.0.1:{free_port()}", "sysid": i + 1} for i in range(3)],
        "mission": {"goal": {"x_m": 60.0, "y_m": 0.0}},
        "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 45},
        "zenoh": {"listen": [f"tls/127.0.0.1:{port}"],
                  "tls": {"certs_dir": str(tmp_path / "certs"), "obstacle_sources": ["cli", "radar"]}, **zenoh},
    }
    path = tmp_path / "fleet.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.fixture
def secured(tmp_path):
    port = free_port(socket.SOCK_STREAM)
    path = fleet_yaml(tmp_path, port)
    cfg = load_fleet(path)
    write_certs(identities(cfg), cfg.fleet, tmp_path / "certs")
    return path, cfg, port


def start_peer(*args: str) -> subprocess.Popen:
    p = subprocess.Popen(PEER + list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = p.stdout.readline()
    assert line.strip() == "ready", p.stderr.read()
    return p


def stop(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=20)
    return out + err


def wait_for(bus: FleetBus, cond, what: str, timeout_s: float = WAIT_S):
    deadline = time.monotonic() + timeout_s
    while True:
        snap = bus.poll(time.monotonic())
        if cond(snap):
            return snap
        assert time.monotonic() < deadline, f"{what}: {dict(snap.counters)}"
        time.sleep(0.02)


def settle(bus: FleetBus):
    time.sleep(SETTLE_S)
    return bus.poll(time.monotonic())


def receiver(cfg, identity: str, **zenoh) -> FleetBus:
    zcfg = dataclasses.replace(cfg.zenoh, **zenoh) if zenoh else cfg.zenoh
    return FleetBus(zcfg, cfg.fleet, [identity], access=access_for(cfg, identity))


def test_a_vessel_publishes_its_own_state_and_nobody_elses(secured):
    path, cfg, port = secured
    with receiver(cfg, "usv2") as bus:
        # a follower's companion (usv1's certificate) also puts the leader's state, and an obstacle
        p = start_peer("--config", str(path), "--identity", "usv1", "--connect", f"tls/127.0.0.1:{port}",
                       "--state", "usv1", "--state", "usv0", "--obstacle", "cli/fake")
        try:
            wait_for(bus, lambda s: "usv1" in s.peers, "usv1's own state never arrived")
            snap = settle(bus)
        finally:
            stop(p)
    assert "usv0" not in snap.peers and not snap.obstacles, (snap.peers.keys(), snap.obstacles)
    assert snap.counters.get("dropped", 0) == 0  # refused by Zenoh, not by our own checks


def test_an_obstacle_source_publishes_only_its_own_obstacles(secured, tmp_path):
    path, cfg, port = secured
    with receiver(cfg, "usv0") as bus:
        p = start_peer("--config", str(path), "--identity", "radar", "--connect", f"tls/127.0.0.1:{port}",
                       "--obstacle", "radar/buoy", "--obstacle", "cli/buoy", "--state", "usv1")
        try:
            wait_for(bus, lambda s: s.obstacles, "radar's own obstacle never arrived")
            snap = settle(bus)
        finally:
            stop(p)
        assert [a.key for a in snap.obstacles] == [("radar", "buoy")] and not snap.peers
        # the CLI shows --source's certificate: radar's obstacle is taken, a source without one is refused
        common = ["--config", str(path), "--lat", "-35.3625", "--lon", "149.1665", "--radius-m", "2",
                  "--ttl-s", "30", "--id", "rock", "--repeat-s", "0.3", "--wait-s", "20"]
        ok = subprocess.run(PY + ["obstacle", "add", "--source", "radar"] + common,
                            capture_output=True, text=True, timeout=60)
        assert ok.returncode == 0, ok.stderr
        wait_for(bus, lambda s: ("radar", "rock") in [a.key for a in s.obstacles], "the CLI's obstacle")
        gone = subprocess.run(PY + ["obstacle", "remove", "--config", str(path), "--source", "radar", "--id", "rock",
                                    "--repeat-s", "0.3", "--wait-s", "20"], capture_output=True, text=True, timeout=60)
        assert gone.returncode == 0, gone.stderr
        wait_for(bus, lambda s: ("radar", "rock") not in [a.key for a in s.obstacles], "the withdrawal")
        bad = subprocess.run(PY + ["obstacle", "add", "--source", "lidar"] + common,
                             capture_output=True, text=True, timeout=60)
        assert bad.returncode == 2 and "--source" in bad.stderr and "Traceback" not in bad.stderr, bad.stderr


def test_a_process_without_the_fleets_certificate_is_refused(secured, tmp_path):
    path, cfg, port = secured
    # the same identities under another CA: a valid-looking certificate the fleet never issued
    write_certs(identities(cfg), cfg.fleet, tmp_path / "other")
    with receiver(cfg, "usv2") as bus:
        peers = [start_peer("--config", str(path), "--identity", "usv0", "--connect", f"tls/127.0.0.1:{port}",
                            "--certs-dir", str(tmp_path / "other"), "--state", "usv0"),
                 start_peer("--config", str(path), "--connect", f"tcp/127.0.0.1:{port}", "--plain",
                            "--state", "usv0"),
                 # the positive control: the fleet's own certificate gets through the same listener
                 start_peer("--config", str(path), "--identity", "usv1", "--connect", f"tls/127.0.0.1:{port}",
                            "--state", "usv1")]
        try:
            wait_for(bus, lambda s: "usv1" in s.peers, "the fleet's own certificate was refused")
            snap = settle(bus)
        finally:
            for p in peers:
                stop(p)
    assert "usv0" not in snap.peers, snap.peers.keys()


def test_the_operator_reads_and_a_taken_tls_port_is_reported(secured, tmp_path):
    path, cfg, port = secured
    zcfg = dataclasses.replace(cfg.zenoh, listen=("tls/127.0.0.1:0",), connect=(f"tls/127.0.0.1:{port}",))
    with receiver(cfg, "usv0") as bus, FleetBus(zcfg, cfg.fleet, read_only=True,
                                               access=access_for(cfg, "operator")) as view:
        p = start_peer("--config", str(path), "--identity", "usv1", "--connect", f"tls/127.0.0.1:{port}",
                       "--state", "usv1")
        try:
            wait_for(view, lambda s: "usv1" in s.peers, "the operator (usvlink view) never read usv1's state")
            wait_for(bus, lambda s: "usv1" in s.peers, "usv1's state never reached usv0")
        finally:
            stop(p)
        # the fleet's own session holds the tls/ port: a second `usvlink fleet` on it says so before it opens
        r = subprocess.run(PY + ["fleet", "--config", str(path), "--vessels", "usv1", "--quiet",
                                 "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and "in use" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_missing_certificate_is_a_config_error(secured, tmp_path):
    path, cfg, port = secured
    (tmp_path / "certs" / "usv1.key").unlink()
    r = subprocess.run(PY + ["fleet", "--config", str(path), "--vessels", "usv1", "--quiet",
                             "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "zenoh.tls.certs_dir" in r.stderr and "usv1.key" in r.stderr and "Traceback" not in r.stderr
    # one certificate per process: a secured process drives one vessel
    r = subprocess.run(PY + ["fleet", "--config", str(path), "--vessels", "usv0,usv2", "--quiet",
                             "--out", str(tmp_path / "run2")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--vessels" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_clients_through_the_router(secured, tmp_path):
    path, cfg, _ = secured
    rport = free_port(socket.SOCK_STREAM)
    router = subprocess.Popen(PY + ["router", "--config", str(path), "--listen", f"tls/127.0.0.1:{rport}"],
                              stderr=subprocess.PIPE, text=True)
    try:
        assert "router listening on" in router.stderr.readline()
        via = f"tls/127.0.0.1:{rport}"
        with receiver(cfg, "usv2", mode="client", listen=(), connect=(via,)) as bus:
            p = start_peer("--config", str(path), "--identity", "usv1", "--mode", "client", "--connect", via,
                           "--state", "usv1", "--state", "usv0")
            try:
                wait_for(bus, lambda s: "usv1" in s.peers, "usv1's state never came through the router")
                snap = settle(bus)
            finally:
                stop(p)
        assert "usv0" not in snap.peers  # the router refused the spoof on its ingress
        router.send_signal(signal.SIGINT)
        _, err = router.communicate(timeout=20)
        assert router.returncode == 0, err
        assert "usv2 alive" in err and "usv2 gone" in err  # the router saw the client's token come and go
    finally:
        if router.poll() is None:
            router.kill()
            router.wait()
    r = subprocess.run(PY + ["router", "--config", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--listen" in r.stderr


def test_policy_generated_from_the_key_space(secured):
    _, cfg, _ = secured
    p = policy(cfg)
    assert p["default_permission"] == "deny"
    rules = {r["id"]: r for r in p["rules"]}
    for v in ("usv0", "usv1", "usv2"):
        assert rules[f"publish {v}"]["key_exprs"] == keys.vessel_publications("sec", v, "usv0")
        assert rules[f"token {v}"]["key_exprs"] == [keys.alive_key("sec", v)]
    # any vessel may come to lead (failover): each may put the formation, and only its own state
    assert all(keys.formation_key("sec") in rules[f"publish {v}"]["key_exprs"] for v in ("usv0", "usv1", "usv2"))
    assert keys.state_key("sec", "usv0") not in rules["publish usv1"]["key_exprs"]
    assert rules["obstacles radar"]["key_exprs"] == ["usvlink/sec/obstacles/radar/*"]
    assert {s["id"] for s in p["subjects"]} == {"usv0", "usv1", "usv2", "cli", "radar", "router", "operator"}
    # every ingress rule is an allow inside the fleet's key space
    assert all(r["permission"] == "allow" and all(k.startswith("usvlink/sec/") for k in r["key_exprs"])
               for r in p["rules"])


def test_plain_bus_off_loopback_is_warned_about(monkeypatch, caplog):
    opened = []
    monkeypatch.setattr(bus_session.zenoh, "open", lambda conf: opened.append(conf) or "session")
    with caplog.at_level(logging.WARNING, logger="usvlink.bus.session"):
        bus_session.open_session(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=("tcp/[::1]:7447",)))
        assert not caplog.records
        bus_session.open_session(ZenohConfig(listen=("tcp/0.0.0.0:7447",), connect=("tcp/192.168.2.10:7447",)))
    assert len(opened) == 2
    (rec,) = caplog.records
    assert "tcp/0.0.0.0:7447" in rec.getMessage() and "tcp/192.168.2.10:7447" in rec.getMessage()
    assert "zenoh.tls" in rec.getMessage()
    assert bus_session.exposed_endpoints(["tcp/localhost:1", "udp/127.0.0.2:5", "tcp/10.0.0.1:7447"]) == \
        ["tcp/10.0.0.1:7447"]


@pytest.mark.parametrize("change, field", [
    ({"listen": ["tcp/127.0.0.1:7447"]}, "zenoh.listen[0]"),
    ({"tls": None}, "zenoh.listen[0]"),  # a tls/ endpoint without the certificates
    ({"tls": {"certs_dir": "c", "obstacle_sources": ["usv1"]}}, "zenoh.tls.obstacle_sources[0]"),
    ({"tls": {"certs_dir": "c", "obstacle_sources": ["router"]}}, "zenoh.tls.obstacle_sources[0]"),
    ({"tls": {"certs_dir": "", "obstacle_sources": []}}, "zenoh.tls.certs_dir"),
    ({"tls": {"certs_dir": "c", "cert": "x"}}, "zenoh.tls.cert"),
])
def test_bad_zenoh_tls_fields_name_the_field(tmp_path, change, field):
    path = fleet_yaml(tmp_path, 7447, **change)
    r = subprocess.run(PY + ["fleet", "--config", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr, r.stderr
