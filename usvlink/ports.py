"""Ports on one machine: moving a fleet's links to a base port, free loopback ports, a busy address.

Two users on one machine both start from configs/fleet.yaml's ports (14551+);
``--base-port`` moves one fleet's links aside, ``usvlink demo`` takes free ports,
and a port already taken is said as such (:class:`AddressInUse`), not as a
config error. Used by the CLI and the emulator (which may import only geo,
hull, wire, config and this from usvlink).
"""
from __future__ import annotations

import dataclasses
import errno
import socket
from contextlib import ExitStack
from typing import Sequence

from usvlink.config import ConfigError, FleetConfig


class AddressInUse(Exception):
    """Something else (another emulator or service) holds ``host:port``; the CLI exits 2 with this line."""

    def __init__(self, host: str, port: int):
        self.host, self.port = host, port
        super().__init__(f"address in use: {host}:{port} (another emulator or service?)")


def moved_links(links: Sequence[str], base_port: int) -> list[str]:
    """Link URLs with their ports moved so that the first networked link's port is ``base_port`` and
    the others keep their offsets from it; serial links are left as they are."""
    from usvlink.mavlink.wire import parse_link_url  # pymavlink: not for `usvlink --version`

    addrs = [parse_link_url(u) for u in links]
    ports = [a.port for a in addrs if a.kind != "serial"]
    if not ports:
        raise ConfigError("--base-port", "no vessel link has a port (serial links only)")
    shift = base_port - ports[0]
    out = []
    for i, (url, a) in enumerate(zip(links, addrs)):
        if a.kind == "serial":
            out.append(url)
            continue
        port = a.port + shift
        if not 0 < port < 65536:
            raise ConfigError("--base-port", f"would put vessels[{i}] on port {port} (ports are 1..65535)")
        out.append(str(dataclasses.replace(a, port=port)))
    return out


def with_base_port(cfg: FleetConfig, base_port: int) -> FleetConfig:
    """``cfg`` with its vessels' link ports moved (:func:`moved_links`)."""
    links = moved_links([v.link for v in cfg.vessels], base_port)
    return dataclasses.replace(cfg, vessels=tuple(dataclasses.replace(v, link=u)
                                                  for v, u in zip(cfg.vessels, links)))


def free_ports(n: int, kind: int = socket.SOCK_DGRAM) -> list[int]:
    """``n`` distinct ports on 127.0.0.1 that nothing holds now (all held while they are picked)."""
    with ExitStack() as stack:
        ports = []
        for _ in range(n):
            s = stack.enter_context(socket.socket(socket.AF_INET, kind))
            s.bind(("127.0.0.1", 0))
            ports.append(s.getsockname()[1])
        return ports


def ensure_free(protocol: str, host: str, port: int) -> None:
    """Raise :class:`AddressInUse` if another socket holds ``host:port`` (``protocol`` "udp" or "tcp").

    A check just before the real bind, so that the usual clash (a second emulator on the same
    ports) is named as such; the real bind still fails if the port is taken in between."""
    kind = {"udp": socket.SOCK_DGRAM, "tcp": socket.SOCK_STREAM}[protocol]
    with socket.socket(socket.AF_INET, kind) as s:
        if kind == socket.SOCK_STREAM:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the listeners do: TIME_WAIT is no clash
        try:
            s.bind((host, port))
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise AddressInUse(host, port) from None
            raise
