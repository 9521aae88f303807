"""Shared test helpers: free loopback ports, repository paths, stopping a fleet run."""
from __future__ import annotations

import json
import signal
import socket
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
CONFIGS = REPO / "configs"


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    """A port on 127.0.0.1 that nothing listens on right now (UDP by default)."""
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_port_block(n: int, kind: int = socket.SOCK_DGRAM) -> int:
    """A base port P such that P .. P+n-1 are all free on 127.0.0.1."""
    for _ in range(200):
        base = free_port(kind)
        if base + n >= 65535:
            continue
        socks = []
        try:
            for i in range(n):
                s = socket.socket(socket.AF_INET, kind)
                socks.append(s)
                s.bind(("127.0.0.1", base + i))
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port block")


@pytest.fixture
def repo() -> Path:
    return REPO


def stop_fleet_then_emulator(svc, emu, svc_stderr: Path) -> None:
    """SIGINT to a `usvlink fleet` process, which must exit 0 (every commanded boat sent to HOLD), then
    to the `usvlink emulate` process serving its boats."""
    svc.send_signal(signal.SIGINT)
    assert svc.wait(20) == 0, Path(svc_stderr).read_text()[-3000:]
    emu.send_signal(signal.SIGINT)
    emu.wait(20)


def emulator_status(control_port: int, timeout: float = 5.0) -> dict:
    """The `usvlink emulate --control-port` status: sim time, and per boat its mode and failsafes."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(timeout)
        s.sendto(json.dumps({"cmd": "status"}).encode(), ("127.0.0.1", control_port))
        return json.loads(s.recv(65536))


def wait_for_emulator(control_port: int, cond, what: str, timeout: float = 90.0) -> dict:
    """Poll the emulator's status until ``cond(status)``; a loaded machine gets ``timeout`` wall seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            st = emulator_status(control_port)
        except (OSError, ValueError):
            st = None
        if st is not None and cond(st):
            return st
        assert time.monotonic() < deadline, f"the emulator never showed {what}: {st}"
        time.sleep(0.05)
