"""Opening a Zenoh session from a :class:`usvlink.config.ZenohConfig`.

Always explicit: the listen endpoints (a peer's default is every interface),
the connect endpoints, the mode and multicast scouting. A session must be
closed (``with open_session(...) as s:``), or a process holding a callback
subscriber hangs at exit. There is no zenohd here: a session in ``router``
mode is a router, for peers that do not listen or for clients (`usvlink router`).

A secured bus (``zenoh.tls``): every link is mutual TLS with the fleet's CA,
the session shows ``<certs_dir>/<identity>.pem`` and enforces the fleet's
access-control policy (usvlink.bus.access) on what each remote sends it. The
certificate's name is not checked against the address connected to: who a
remote is comes from its certificate's common name, and the policy limits each
name to its own keys. A plain bus on anything but loopback is warned about.
"""
from __future__ import annotations

import ipaddress
import json
import logging
import re
from pathlib import Path
from typing import Optional, Sequence

import zenoh

from usvlink.bus.access import Access
from usvlink.certs import CA_CERT
from usvlink.config import ConfigError, ZenohConfig, endpoint_security_problem

log = logging.getLogger(__name__)


def _clean(e: Exception) -> str:
    """Zenoh's error text without the Rust source locations."""
    text = re.sub(r" at /\S+\.rs:\d+\.?", "", str(e))
    return re.sub(r"\s+", " ", text).strip()[:300]


def _host(endpoint: str) -> str:
    address = endpoint.partition("/")[2].split("#", 1)[0]
    host = address.rpartition(":")[0] if ":" in address else address
    return host.strip("[]")


def exposed_endpoints(endpoints: Sequence[str]) -> list[str]:
    """The endpoints that are not on loopback (an unparsable host counts as exposed)."""
    out = []
    for ep in endpoints:
        host = _host(ep)
        if host == "localhost":
            continue
        try:
            if ipaddress.ip_address(host).is_loopback:
                continue
        except ValueError:
            pass
        out.append(ep)
    return out


def tls_files(cfg: ZenohConfig, identity: str) -> dict[str, Path]:
    """The CA certificate and ``identity``'s certificate and key in ``zenoh.tls.certs_dir``; a missing one is a
    ConfigError on that field."""
    d = Path(cfg.tls.certs_dir)
    files = {"ca": d / CA_CERT, "certificate": d / f"{identity}.pem", "key": d / f"{identity}.key"}
    for what, path in files.items():
        if not path.is_file():
            whose = "the CA certificate" if what == "ca" else f"the {what} of {identity!r}"
            raise ConfigError("zenoh.tls.certs_dir", f"{path} not found ({whose}; `usvlink certs --config "
                                                     f"FLEET.yaml DIR` makes them)")
    return files


def build_config(cfg: ZenohConfig, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None, zid: str | None = None,
                 access: Optional[Access] = None) -> zenoh.Config:
    """A zenoh.Config with every networking choice explicit; ``listen``/``connect`` override the file;
    ``zid``: the session id (hex; default a random one); ``access``: who this session is on a secured bus."""
    listen = list(cfg.listen if listen is None else listen)
    connect = list(cfg.connect if connect is None else connect)
    for field, eps in (("zenoh.listen", listen), ("zenoh.connect", connect)):
        for ep in eps:
            problem = endpoint_security_problem(ep, cfg.tls is not None)
            if problem:
                raise ConfigError(field, problem)
    settings = [("mode", cfg.mode, "zenoh.mode"),
                ("listen/endpoints", listen, "zenoh.listen"),
                ("connect/endpoints", connect, "zenoh.connect"),
                ("scouting/multicast/enabled", cfg.multicast_scouting, "zenoh.multicast_scouting")]
    if cfg.tls is not None:
        if access is None:
            raise ConfigError("zenoh.tls", "this command has no identity on a secured bus")
        files = tls_files(cfg, access.identity)
        settings += [(f"transport/link/tls/{k}", v, "zenoh.tls") for k, v in (
            ("root_ca_certificate", str(files["ca"])),
            ("listen_certificate", str(files["certificate"])), ("listen_private_key", str(files["key"])),
            ("connect_certificate", str(files["certificate"])), ("connect_private_key", str(files["key"])),
            ("enable_mtls", True),
            ("verify_name_on_connect", False))]  # identity is the certificate's name, checked by the policy
        settings.append(("access_control", access.policy, "zenoh.tls"))
    conf = zenoh.Config()
    for key, value, field in settings:
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise ConfigError(field, _clean(e)) from None
    if zid is not None:
        conf.insert_json5("id", json.dumps(zid))
    return conf


def open_session(cfg: ZenohConfig, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None, zid: str | None = None,
                 access: Optional[Access] = None) -> zenoh.Session:
    """Open a session; a bad or busy endpoint is a :class:`ConfigError` on ``zenoh.listen``/``zenoh``."""
    conf = build_config(cfg, listen, connect, zid, access)
    if cfg.tls is None:
        exposed = exposed_endpoints(list(cfg.listen if listen is None else listen) +
                                    list(cfg.connect if connect is None else connect))
        if exposed:
            log.warning(f"plain Zenoh bus on {', '.join(exposed)}: anyone who reaches it can publish any vessel's "
                        f"state and any obstacle; secure it with zenoh.tls (docs/security.md)")
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        eps = ", ".join(cfg.listen if listen is None else listen)
        raise ConfigError("zenoh.listen", f"cannot open a Zenoh session listening on {eps}: {_clean(e)}") from None
