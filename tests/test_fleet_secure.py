"""The peer spoof of issue 15 against a secured fleet, end to end over loopback with real processes:
`usvlink emulate`, one `usvlink fleet` per boat on a mutual-TLS Zenoh mesh (or as clients of
`usvlink router`), and a second process
holding a follower's valid certificate that republishes the leader's state 7 m ahead of it (on a
plain bus this made followers ram the leader). The access control refuses every spoofed sample:
no follower ever sees the leader jump, and the run ends at the goal without contact."""
from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import REPO, free_port
from test_fleet_e2e import steps_of
from usvlink.bus.access import identities
from usvlink.certs import write_certs
from usvlink.config import embedded_config_path, load_fleet
from usvlink.demo import demo_config

PY = [sys.executable, "-m", "usvlink.cli"]
SPEEDUP = "10"
JUMP_M = 2.0  # the leader moves ~0.15 m a control step; a spoofed state would be a 7 m jump


def secured_config(tmp_path: Path, topology: str) -> tuple[Path, list[int]]:
    """The demo fleet's first three boats, a straight run east, a secured bus: a peer mesh (one fixed port
    per process) or clients through a router (the first port, the router's)."""
    path = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    data = yaml.safe_load(path.read_text())
    data["vessels"] = data["vessels"][:3]
    data["formation"] = {"shape": "wedge", "spacing_m": 6.0}
    data["mission"] = {"goal": {"x_m": 40.0, "y_m": 0.0}, "arrival_radius_m": 2.0, "station_keeping": "position"}
    data["obstacles"] = []
    ports = [free_port(socket.SOCK_STREAM) for _ in range(3)]
    tls = {"certs_dir": str(tmp_path / "certs"), "obstacle_sources": ["cli"]}
    if topology == "mesh":
        data["zenoh"] = {"listen": [f"tls/127.0.0.1:{ports[0]}"], "tls": tls}
    else:
        data["zenoh"] = {"mode": "client", "listen": [], "connect": [f"tls/127.0.0.1:{ports[0]}"], "tls": tls}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    cfg = load_fleet(path)
    write_certs(identities(cfg), cfg.fleet, tmp_path / "certs")
    return path, ports


@pytest.mark.parametrize("topology", ["mesh", "router"])
def test_a_spoofed_leader_state_is_refused_and_the_fleet_reaches_the_goal(tmp_path, topology):
    path, ports = secured_config(tmp_path, topology)
    eps = [f"tls/127.0.0.1:{p}" for p in ports]
    procs: list[subprocess.Popen] = []
    try:
        emu = subprocess.Popen(PY + ["emulate", "--config", str(path), "--speedup", SPEEDUP, "--quiet",
                                     "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL)
        procs.append(emu)
        if topology == "router":  # every agent a client of `usvlink router`, which enforces the policy too
            router = subprocess.Popen(PY + ["router", "--config", str(path)], stderr=subprocess.PIPE, text=True)
            procs.append(router)
            assert "router listening on" in router.stderr.readline()
            eps = eps[:1]
        fleet = []
        for k in range(3):
            args = ["fleet", "--config", str(path), "--vessels", f"usv{k}", "--speedup", SPEEDUP, "--quiet",
                    "--exit-at-goal", "--out", str(tmp_path / f"usv{k}")]
            if topology == "mesh":
                args += ["--zenoh-listen", eps[k]] + [a for ep in eps[:k] for a in ("--zenoh-connect", ep)]
            fleet.append(subprocess.Popen(PY + args, stderr=open(tmp_path / f"usv{k}.err", "w")))
        procs += fleet
        spoof = subprocess.Popen([sys.executable, str(REPO / "tests" / "secure_peer.py"), "--config", str(path),
                                  "--identity", "usv1", "--ahead-of", "usv0"] +
                                 [a for ep in eps for a in ("--connect", ep)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        procs.append(spoof)
        assert spoof.stdout.readline().strip() == "ready", spoof.stderr.read()
        for k, p in enumerate(fleet):
            assert p.wait(180) == 0, (tmp_path / f"usv{k}.err").read_text()[-3000:]
        spoof.send_signal(signal.SIGTERM)
        out, err = spoof.communicate(timeout=20)
        emu.send_signal(signal.SIGINT)
        emu.wait(20)
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    # the spoofer was on the bus the whole run: it read the leader's real state over its own mTLS links
    seen = json.loads(out.strip().splitlines()[-1])["seen"]
    assert seen > 100, (out, err)
    summaries = {k: json.loads((tmp_path / f"usv{k}" / "summary.json").read_text()) for k in range(3)}
    assert all(s["at_goal"] for s in summaries.values()), summaries
    # the leader's process never received its own vessel's state from anyone else
    assert summaries[0]["bus"].get("states.own", 0) == 0, summaries[0]["bus"]
    for k in (1, 2):  # each follower saw the leader move smoothly: no spoofed state got in
        assert summaries[k]["bus"]["states.received"] > 100, summaries[k]["bus"]
        leader = [s["positions"][0] for s in steps_of(tmp_path / f"usv{k}") if s["positions"][0][0] is not None]
        assert len(leader) > 100
        jumps = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in zip(leader, leader[1:])]
        assert max(jumps) < JUMP_M, max(jumps)
    emu_s = json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())
    assert emu_s["contacts_total"] == 0, emu_s["contacts"]
