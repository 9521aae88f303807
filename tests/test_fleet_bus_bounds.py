"""The bus within bounds with real processes (issue 14 item 5): `usvlink fleet` driving emulated boats,
`usvlink obstacle add|remove`, and a plain Zenoh session in the test as any other participant: a 10 km
obstacle and one covering the boats are refused (an event, exit 1 for `obstacle add`) and the fleet
keeps going; a refusal repeated twelve times is one event with a count; a foreign session cannot
withdraw the CLI's obstacle, the CLI can; `"v": 1.0` is dropped and logged; and with 1000 far
obstacles held, one on the fleet's path still gets in (the farthest goes)."""
from __future__ import annotations

import json
import socket
import subprocess
import time
from pathlib import Path

import yaml

from conftest import REPO, free_port, free_port_block, stop_fleet_then_emulator
from test_service_restart import PY, small_fleet, wait_status
from usvlink.bus import keys
from usvlink.bus.schema import Obstacle, encode
from usvlink.bus.session import open_session
from usvlink.config import ZenohConfig
from usvlink.geo import LocalFrame

FRAME = LocalFrame.from_degrees(-35.363261, 149.165230)


def bus_fleet(tmp_path: Path) -> tuple[Path, Path, str]:
    """The fleet's config (its bus on a fixed port) and the CLI's copy of it, whose own radius limit is
    the wire's 10 km, so that the fleet's refusal is what is tested."""
    base = free_port_block(3)
    cfg = small_fleet(tmp_path, base)
    data = yaml.safe_load(cfg.read_text())
    endpoint = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    data["fleet"] = "bounds"
    data["zenoh"] = {"enabled": True, "listen": [endpoint]}
    cfg.write_text(yaml.safe_dump(data))
    data["bus"] = {"max_obstacle_radius_m": 10_000}
    cli = tmp_path / "cli.yaml"
    cli.write_text(yaml.safe_dump(data))
    return cfg, cli, endpoint


def start(cfg: Path, tmp_path: Path):
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--speedup", "5", "--quiet",
                                 "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL, cwd=REPO)
    status, err = tmp_path / "status.json", tmp_path / "svc.err"
    svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg), "--speedup", "5", "--out", str(tmp_path / "run"),
                                 "--status-file", str(status)], stderr=err.open("w"), cwd=REPO)
    wait_status(status, lambda s: s["state"] == "running" and s["ticks"] > 20, "formation control", svc)
    return emu, svc, status, err


def obstacle_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(PY + ["obstacle", *args], capture_output=True, text=True, timeout=60, cwd=REPO)


def at(x_m: float, y_m: float) -> list[str]:
    lat, lon = FRAME.to_global(x_m, y_m)
    return ["--lat", f"{lat * 1e-7:.8f}", "--lon", f"{lon * 1e-7:.8f}"]


def participant(endpoint: str):
    return open_session(ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(endpoint,)))


def wire_obstacle(oid: str, x_m: float, y_m: float, radius_m: float, source: str = "test") -> bytes:
    lat, lon = FRAME.to_global(x_m, y_m)
    return encode(Obstacle(source=source, id=oid, lat_deg=lat * 1e-7, lon_deg=lon * 1e-7, radius_m=radius_m,
                           ttl_s=120.0))


def test_refused_obstacles_foreign_removal_and_strict_json_against_a_running_fleet(tmp_path):
    cfg, cli, endpoint = bus_fleet(tmp_path)
    emu, svc, status, err = start(cfg, tmp_path)
    session = participant(endpoint)
    try:
        before = json.loads(status.read_text())["leader_to_goal_m"]
        r = obstacle_cli("add", "--config", str(cli), *at(0, 0), "--radius-m", "10000", "--id", "huge")
        assert r.returncode == 1, r.stderr
        assert ("bounds/obstacles/cli/huge refused by the fleet (the process driving usv0,usv1,usv2): "
                "radius 10000 m is over bus.max_obstacle_radius_m 300 m") in r.stderr
        r = obstacle_cli("add", "--config", str(cfg), *at(0, 0), "--radius-m", "10000", "--id", "huge")
        assert r.returncode == 2 and "--radius-m" in r.stderr  # the fleet's own config says so before sending

        r = obstacle_cli("add", "--config", str(cli), *at(0, 0), "--radius-m", "150", "--id", "blanket")
        assert r.returncode == 1 and "it covers usv0, usv1, usv2" in r.stderr, r.stderr

        key = keys.obstacle_key("bounds", "test", "blanket2")
        for _ in range(12):  # a refused obstacle re-sent 4 times a second
            session.put(key, wire_obstacle("blanket2", 0, 0, 150.0))
            time.sleep(0.25)

        r = obstacle_cli("add", "--config", str(cfg), *at(0, 120), "--radius-m", "2", "--ttl-s", "120",
                         "--id", "rock")
        assert r.returncode == 0, r.stderr
        rock = keys.obstacle_key("bounds", "cli", "rock")
        for _ in range(3):
            session.delete(rock)  # any other participant: refused
            time.sleep(0.1)
        session.put(keys.obstacle_key("bounds", "test", "v10"),
                    wire_obstacle("v10", 0, 200, 2.0).replace(b'"v":1,', b'"v":1.0,'))
        time.sleep(0.5)
        r = obstacle_cli("remove", "--config", str(cfg), "--id", "rock")
        assert r.returncode == 0, r.stderr
        time.sleep(0.5)
        after = wait_status(status, lambda s: True, "status", svc)["leader_to_goal_m"]
        assert after < before - 5  # the fleet kept going: nothing held it still
        stop_fleet_then_emulator(svc, emu, err)
    finally:
        session.close()
        for p in (svc, emu):
            if p.poll() is None:
                p.kill()
    text = err.read_text()
    bus = json.loads((tmp_path / "run" / "summary.json").read_text())["bus"]
    assert bus["dropped.obstacle_radius"] >= 1 and bus["dropped.obstacle_covers_vessel"] >= 13
    assert "bus: obstacle cli/huge refused: radius 10000 m is over bus.max_obstacle_radius_m 300 m" in text
    covering = [line for line in text.splitlines() if "refused: it covers" in line]
    assert len(covering) == 1, covering  # thirteen refusals in 3.5 s: one line ...
    assert any("more samples dropped as obstacle_covers_vessel" in line for line in text.splitlines())  # ... + count
    assert bus["dropped.foreign_source"] == 3 and bus["obstacles.withdrawn"] >= 1
    assert "withdrawal of cli/rock from another publisher than its own" in text
    assert bus["dropped.bad_version"] == 1 and "bad_version: 1.0" in text


def test_a_full_obstacle_table_still_takes_one_on_the_fleets_path(tmp_path):
    cfg, cli, endpoint = bus_fleet(tmp_path)
    emu, svc, status, err = start(cfg, tmp_path)
    session = participant(endpoint)
    try:
        for i in range(1000):  # a flood of small obstacles 1-2 km south of the route
            session.put(keys.obstacle_key("bounds", "flood", f"f{i}"),
                        wire_obstacle(f"f{i}", (i % 50) * 20.0, -1000.0 - (i // 50) * 50.0, 1.0, source="flood"))
        time.sleep(2.0)
        x = wait_status(status, lambda s: True, "status", svc)
        lead_x = 300.0 - x["leader_to_goal_m"]
        r = obstacle_cli("add", "--config", str(cfg), *at(lead_x + 60.0, 0.0), "--radius-m", "2", "--ttl-s", "60",
                         "--id", "onpath")
        assert r.returncode == 0, r.stderr
        session.put(keys.obstacle_key("bounds", "flood", "farthest"),
                    wire_obstacle("farthest", 0.0, -5000.0, 1.0, source="flood"))
        time.sleep(0.5)
        stop_fleet_then_emulator(svc, emu, err)
    finally:
        session.close()
        for p in (svc, emu):
            if p.poll() is None:
                p.kill()
    text = err.read_text()
    bus = json.loads((tmp_path / "run" / "summary.json").read_text())["bus"]
    assert bus["obstacles.received"] >= 1001 and bus["dropped.obstacle_evicted"] == 1
    assert "m from the fleet's path) dropped for cli/onpath" in text
    assert "obstacle flood/farthest refused: 1000 obstacles held, all nearer the fleet's path" in text
