"""One agent per boat, as real processes: `usvlink emulate` for the demo fleet (configs/fleet.yaml on
free loopback ports) and one `usvlink fleet --vessels usvN` per boat, each with its own Zenoh endpoint
connected to every other agent's (a full mesh, as companion computers on one radio network), and a
bus watcher that timestamps every formation reference and liveliness change (wall clock) as it
arrives. Shared by tests/test_agents_e2e.py and benchmarks/failover.py."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
PY = [sys.executable, "-m", "usvlink.cli"]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def agents_config(out: Path, faults: list | None = None, edit=None) -> Path:
    """The demo fleet's config on free ports (usvlink.demo.demo_config), with emulator ``faults``;
    ``edit(data)`` may change the YAML data further."""
    from usvlink.config import embedded_config_path, load_fleet
    from usvlink.demo import demo_config

    out.mkdir(parents=True, exist_ok=True)
    path = demo_config(embedded_config_path("fleet.yaml"), out / "fleet.yaml")
    data = yaml.safe_load(path.read_text())
    if faults:
        data.setdefault("emulator", {})["faults"] = faults
    if edit is not None:
        edit(data)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    load_fleet(path)
    return path


class BusWatcher:
    """A Zenoh session of its own on the fleet's bus (connected to every agent): the formation
    references as (wall monotonic, leader id, term, seq, phase, slots) and liveliness changes as (wall
    monotonic, vessel id, alive) in arrival order."""

    def __init__(self, fleet: str, connect: list):
        import zenoh

        from usvlink.bus import keys

        self.fleet = fleet
        self.references: list = []
        self.liveliness: list = []
        self._lock = threading.Lock()
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps("peer"))
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{free_tcp_port()}"]))
        conf.insert_json5("connect/endpoints", json.dumps(connect))
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self._subs = [self.session.declare_subscriber(keys.formation_key(fleet), self._on_reference),
                      self.session.liveliness().declare_subscriber(keys.alive_selector(fleet), self._on_alive,
                                                                   history=True)]

    def _on_reference(self, sample) -> None:
        from usvlink.bus.schema import Formation, decode

        t = time.monotonic()
        try:
            f = decode(Formation, sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.references.append((t, f.leader_id, f.term, f.seq, f.phase, f.slots or {}))

    def _on_alive(self, sample) -> None:
        import zenoh

        with self._lock:
            self.liveliness.append((time.monotonic(), str(sample.key_expr).rsplit("/", 1)[-1],
                                    sample.kind != zenoh.SampleKind.DELETE))

    def first_reference(self, pred, after: float = -1.0):
        """The first reference (t, leader, term, seq, phase, slots) received after ``after`` that ``pred`` holds for."""
        with self._lock:
            return next((r for r in self.references if r[0] > after and pred(r)), None)

    def leaders(self) -> list:
        """(leader, term) in the order they first appeared."""
        seen = []
        with self._lock:
            for r in self.references:
                if (r[1], r[2]) not in seen:
                    seen.append((r[1], r[2]))
        return seen

    def close(self) -> None:
        self._subs.clear()
        if self.session is not None:
            self.session.close()
            self.session = None


class AgentsRun:
    """The emulator and one agent per vessel of ``cfg_path``, run in ``out``."""

    def __init__(self, cfg_path: Path, out: Path, speedup: float, max_duration_s: float = 300.0,
                 agent_args: dict | None = None):
        from usvlink.config import load_fleet

        self.cfg_path, self.out, self.speedup = cfg_path, out, speedup
        self.cfg = load_fleet(cfg_path)
        self.ids = [v.id for v in self.cfg.vessels]
        self.ports = {vid: free_tcp_port() for vid in self.ids}
        self.max_duration_s = max_duration_s
        self.agent_args = agent_args or {}
        self.emu = None
        self.agents: dict = {}
        self.watcher: BusWatcher | None = None
        self.killed: dict = {}  # vessel id -> wall monotonic of its agent's kill (until it is restarted)
        self.names: dict = {}   # vessel id -> its current agent's run folder name
        self.t0 = time.monotonic()

    def endpoint(self, vid: str) -> str:
        return f"tcp/127.0.0.1:{self.ports[vid]}"

    def start_agent(self, vid: str, run_name: str | None = None, vessels: str | None = None) -> subprocess.Popen:
        args = PY + ["fleet", "--config", str(self.cfg_path), "--vessels", vessels or vid,
                     "--speedup", str(self.speedup),
                     "--out", str(self.out / (run_name or vid)), "--exit-at-goal", "--quiet",
                     "--max-duration-s", str(self.max_duration_s),
                     "--status-file", str(self.out / f"{vid}.status"), "--zenoh-listen", self.endpoint(vid)]
        for other in self.ids:
            if other != vid:
                args += ["--zenoh-connect", self.endpoint(other)]
        args += self.agent_args.get(vid, [])
        p = subprocess.Popen(args, stderr=open(self.out / f"{run_name or vid}.err", "w"), cwd=REPO)
        self.agents[vid] = p
        self.names[vid] = run_name or vid
        self.killed.pop(vid, None)  # a restart
        return p

    def start(self, one_process: bool = False) -> None:
        """The emulator, the watcher and an agent per vessel; ``one_process``: one `usvlink fleet` for all
        (under the first vessel's name), as a one-computer fleet runs."""
        self.out.mkdir(parents=True, exist_ok=True)
        self.emu = subprocess.Popen(PY + ["emulate", "--config", str(self.cfg_path), "--speedup", str(self.speedup),
                                          "--quiet", "--out", str(self.out / "emu")],
                                    stderr=open(self.out / "emu.err", "w"), cwd=REPO)
        self.watcher = BusWatcher(self.cfg.fleet, [self.endpoint(v) for v in self.ids])
        if one_process:
            self.start_agent(self.ids[0], vessels=",".join(self.ids))
        else:
            for vid in self.ids:
                self.start_agent(vid)
        self.t0 = time.monotonic()

    def status(self, vid: str) -> dict:
        try:
            return json.loads((self.out / f"{vid}.status").read_text())
        except (OSError, ValueError):
            return {}

    def wait_for(self, pred, timeout_s: float, what: str, poll_s: float = 0.02):
        deadline = time.monotonic() + timeout_s
        while True:
            got = pred()
            if got:
                return got
            for vid, p in self.agents.items():
                if p.poll() is not None and vid not in self.killed and p.returncode != 0:
                    raise AssertionError(f"agent {vid} exited {p.returncode} while waiting for {what}: "
                                         f"{self.err(vid)}")
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
            time.sleep(poll_s)

    def err(self, vid: str, n: int = 3000) -> str:
        try:
            return (self.out / f"{self.names.get(vid, vid)}.err").read_text()[-n:]
        except OSError:
            return ""

    def kill_agent(self, vid: str) -> float:
        """kill -9 the agent of ``vid``: no HOLD, no goodbye (its boat's velocity targets run out)."""
        p = self.agents[vid]
        t = time.monotonic()
        os.kill(p.pid, signal.SIGKILL)
        p.wait(10)
        self.killed[vid] = t
        return t

    def wait_agents(self, timeout_s: float) -> dict:
        """Every agent not killed exits by itself (at the goal); their return codes."""
        deadline = time.monotonic() + timeout_s
        rcs = {}
        for vid, p in self.agents.items():
            if vid in self.killed:
                continue
            try:
                rcs[vid] = p.wait(max(1.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                rcs[vid] = None
        return rcs

    def summary(self, vid: str) -> dict:
        try:
            return json.loads((self.out / vid / "summary.json").read_text())
        except (OSError, ValueError):
            return {}

    def stop(self) -> dict:
        """Stop whatever still runs (agents SIGINT: HOLD; then the emulator); the emulator's summary."""
        for p in self.agents.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in self.agents.values():
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        if self.watcher is not None:
            self.watcher.close()  # what it heard stays readable
        if self.emu is not None and self.emu.poll() is None:
            self.emu.send_signal(signal.SIGINT)
            try:
                self.emu.wait(20)
            except subprocess.TimeoutExpired:
                self.emu.kill()
        try:
            return json.loads((self.out / "emu" / "emulator-summary.json").read_text())
        except (OSError, ValueError):
            return {}
