"""Ports and clashes: --base-port for `usvlink emulate` and `usvlink fleet`, the demo's free ports,
and a port already taken named as such (exit 2), through real processes."""
from __future__ import annotations

import json
import socket
import subprocess
import sys

import pytest
import yaml

from usvlink.config import ConfigError, embedded_config_path, load_fleet
from usvlink.demo import demo_config
from usvlink.mavlink.wire import parse_link_url
from usvlink.ports import AddressInUse, ensure_free, free_ports, moved_links, with_base_port

from conftest import CONFIGS, REPO, free_port, free_port_block
from emulator_harness import GcsClient, stop_emulator, wait_for_boat

PY = [sys.executable, "-m", "usvlink.cli"]


def ports_of(cfg) -> list[int]:
    return [parse_link_url(v.link).port for v in cfg.vessels]


# ---------------------------------------------------------------- pure

def test_moved_links_keep_their_offsets_and_leave_serial_links():
    links = ["udpout:127.0.0.1:14551", "/dev/ttyUSB0,57600", "tcp:10.0.0.2:14560", "udpin:0.0.0.0:14552"]
    assert moved_links(links, 20000) == ["udpout:127.0.0.1:20000", "/dev/ttyUSB0,57600",
                                         "tcp:10.0.0.2:20009", "udpin:0.0.0.0:20001"]
    with pytest.raises(ConfigError) as e:
        moved_links(links, 65530)
    assert e.value.path == "--base-port" and "vessels[2]" in e.value.problem
    with pytest.raises(ConfigError):
        moved_links(["/dev/ttyAMA0,921600"], 15000)


def test_with_base_port_moves_the_shipped_fleet():
    cfg = load_fleet(CONFIGS / "fleet.yaml")
    assert ports_of(cfg) == list(range(14551, 14557))
    moved = with_base_port(cfg, 15551)
    assert ports_of(moved) == list(range(15551, 15557))
    assert [v.id for v in moved.vessels] == [v.id for v in cfg.vessels] and moved.mission == cfg.mission


def test_ensure_free_names_a_held_address():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        with pytest.raises(AddressInUse) as e:
            ensure_free("udp", "127.0.0.1", port)
        assert str(e.value) == f"address in use: 127.0.0.1:{port} (another emulator or service?)"
    ensure_free("udp", "127.0.0.1", port)   # released: free again
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen()
        with pytest.raises(AddressInUse):
            ensure_free("tcp", "127.0.0.1", listener.getsockname()[1])


def test_free_ports_are_distinct_and_avoid_held_ones():
    ports = free_ports(20)
    assert len(set(ports)) == 20
    held = []
    try:
        for p in ports:
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", p))
            held.append(s)
        assert not set(free_ports(20)) & set(ports)
    finally:
        for s in held:
            s.close()


def test_two_demos_get_different_ports_and_not_the_fixed_ones(tmp_path):
    a = load_fleet(demo_config(embedded_config_path("fleet.yaml"), tmp_path / "a.yaml"))
    held = []
    try:   # the first demo's emulator holds its ports while the second demo picks
        for p in ports_of(a):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", p))
            held.append(s)
        b = load_fleet(demo_config(embedded_config_path("fleet.yaml"), tmp_path / "b.yaml"))
    finally:
        for s in held:
            s.close()
    for cfg in (a, b):
        assert len(set(ports_of(cfg))) == 6 and not set(ports_of(cfg)) & set(range(14551, 14557))
        assert cfg.zenoh.listen[0] != "tcp/127.0.0.1:7447"
    assert not set(ports_of(a)) & set(ports_of(b))
    assert a.zenoh.listen != b.zenoh.listen


# ---------------------------------------------------------------- real processes

def test_emulate_base_port_moves_the_fleet_config_boats(tmp_path):
    base = free_port_block(6)
    proc = subprocess.Popen(PY + ["emulate", "--config", "configs/fleet.yaml", "--base-port", str(base),
                                  "--speedup", "5"], cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_boat(base + 3, timeout=30)
        c = GcsClient(base + 3)
        try:
            c.heartbeat()
            hb = c.wait("HEARTBEAT", timeout=10)
            assert hb.get_srcSystem() == 4     # usv3, sysid 4, on the first port + 3 as in the config
        finally:
            c.close()
    finally:
        err = stop_emulator(proc)
    assert f"usv0 sysid 1 on udp:127.0.0.1:{base}" in err and f"usv5 sysid 6 on udp:127.0.0.1:{base + 5}" in err


@pytest.mark.parametrize("how", ["config", "boats", "tcp"])
def test_emulate_on_a_taken_port_says_address_in_use(tmp_path, how):
    base = free_port_block(6)
    kind = socket.SOCK_STREAM if how == "tcp" else socket.SOCK_DGRAM
    with socket.socket(socket.AF_INET, kind) as held:
        held.bind(("127.0.0.1", base + 2))
        if how == "tcp":
            held.listen()
            args = ["--boats", "3", "--tcp", "--base-port", str(base)]
        elif how == "boats":
            args = ["--boats", "3", "--base-port", str(base)]
        else:
            args = ["--config", str(CONFIGS / "fleet.yaml"), "--base-port", str(base)]
        r = subprocess.run(PY + ["emulate", *args, "--duration", "5"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == \
        f"usvlink emulate: address in use: 127.0.0.1:{base + 2} (another emulator or service?)"
    assert "config error" not in r.stderr and "Traceback" not in r.stderr


def test_fleet_base_port_drives_an_emulator_moved_the_same_way(tmp_path):
    """Two users' fleets side by side: the second moves emulator and service with --base-port."""
    base = free_port_block(6)
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    emu = subprocess.Popen(PY + ["emulate", "--config", "configs/fleet.yaml", "--base-port", str(base),
                                 "--speedup", "5", "--quiet"], cwd=tmp_path, stderr=subprocess.PIPE, text=True)
    try:
        wait_for_boat(base + 5, timeout=30)
        r = subprocess.run(PY + ["fleet", "--config", "configs/fleet.yaml", "--base-port", str(base),
                                 "--speedup", "5", "--max-duration-s", "15", "--zenoh-listen", zenoh,
                                 "--out", "run"], cwd=tmp_path, capture_output=True, text=True, timeout=180)
    finally:
        stop_emulator(emu)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "using the bundled config fleet" in r.stderr          # run outside the repository
    assert f"--base-port {base}: usv0 udpout:127.0.0.1:{base}, usv1 udpout:127.0.0.1:{base + 1}" in r.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    for vid in ("usv0", "usv1", "usv2", "usv3", "usv4", "usv5"):
        link = summary["links"][vid]
        assert link["rx_messages"] > 50 and link["phase"] in ("active", "station"), (vid, link)
        assert link["mode"] in ("GUIDED", "HOLD")   # the boats boot in MANUAL: the service drove these


def test_fleet_with_a_taken_udpin_port_says_address_in_use(tmp_path):
    data = yaml.safe_load((CONFIGS / "fleet.yaml").read_text())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as held:
        held.bind(("127.0.0.1", 0))
        port = held.getsockname()[1]
        data["vessels"][1]["link"] = f"udpin:127.0.0.1:{port}"
        data["zenoh"]["enabled"] = False
        (tmp_path / "f.yaml").write_text(yaml.safe_dump(data))
        r = subprocess.run(PY + ["fleet", "--config", "f.yaml", "--out", "run"], cwd=tmp_path,
                           capture_output=True, text=True, timeout=60)
        # a process driving only the other vessel does not open that link, so no clash
        ok = subprocess.run(PY + ["fleet", "--config", "f.yaml", "--vessels", "usv0", "--out", "run2",
                                  "--max-duration-s", "1", "--quiet"], cwd=tmp_path, capture_output=True,
                            text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == \
        f"usvlink fleet: address in use: 127.0.0.1:{port} (another emulator or service?)"
    assert "address in use" not in ok.stderr


def test_fleet_with_a_taken_zenoh_port_says_address_in_use(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as held:   # another user's service
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        r = subprocess.run(PY + ["fleet", "--config", "fleet", "--zenoh-listen", f"tcp/127.0.0.1:{port}",
                                 "--out", "run"], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "Traceback" not in r.stderr and "config error" not in r.stderr
    assert r.stderr.strip().splitlines()[-1] == \
        f"usvlink fleet: address in use: 127.0.0.1:{port} (another emulator or service?)"
