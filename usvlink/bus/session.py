"""Opening a Zenoh session from a :class:`usvlink.config.ZenohConfig`.

Always explicit: the listen endpoints (a peer's default is every interface),
the connect endpoints, the mode and multicast scouting. A session must be
closed (``with open_session(...) as s:``), or a process holding a callback
subscriber hangs at exit. There is no zenohd here: a session in ``router``
mode is a router, for peers that do not listen or for clients.
"""
from __future__ import annotations

import json
import re
from typing import Sequence

import zenoh

from usvlink.config import ConfigError, ZenohConfig


def _clean(e: Exception) -> str:
    """Zenoh's error text without the Rust source locations."""
    text = re.sub(r" at /\S+\.rs:\d+\.?", "", str(e))
    return re.sub(r"\s+", " ", text).strip()[:300]


def build_config(cfg: ZenohConfig, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None, zid: str | None = None) -> zenoh.Config:
    """A zenoh.Config with every networking choice explicit; ``listen``/``connect`` override the file;
    ``zid``: the session id (hex; default a random one)."""
    listen = list(cfg.listen if listen is None else listen)
    connect = list(cfg.connect if connect is None else connect)
    conf = zenoh.Config()
    for key, value, field in (
        ("mode", cfg.mode, "zenoh.mode"),
        ("listen/endpoints", listen, "zenoh.listen"),
        ("connect/endpoints", connect, "zenoh.connect"),
        ("scouting/multicast/enabled", cfg.multicast_scouting, "zenoh.multicast_scouting"),
    ):
        try:
            conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as e:
            raise ConfigError(field, _clean(e)) from None
    if zid is not None:
        conf.insert_json5("id", json.dumps(zid))
    return conf


def open_session(cfg: ZenohConfig, listen: Sequence[str] | None = None,
                 connect: Sequence[str] | None = None, zid: str | None = None) -> zenoh.Session:
    """Open a session; a bad or busy endpoint is a :class:`ConfigError` on ``zenoh.listen``/``zenoh``."""
    conf = build_config(cfg, listen, connect, zid)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        eps = ", ".join(cfg.listen if listen is None else listen)
        raise ConfigError("zenoh.listen", f"cannot open a Zenoh session listening on {eps}: {_clean(e)}") from None
