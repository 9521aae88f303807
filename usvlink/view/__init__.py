"""`usvlink view`: the operator's live page of a fleet, or the replay of a recorded run.

    usvlink view --config fleet.yaml --http 127.0.0.1:8080     # live, from the fleet's Zenoh bus
    usvlink view --replay runs/demo/run                        # a run folder or its run.jsonl

The page model is pure (usvlink/view/picture.py), the server aiohttp (usvlink/view/server.py),
the page plain JavaScript and SVG (usvlink/view/static/). aiohttp comes with the ``view`` extra
(``pip install 'usvlink[view]'``), so that a boat's runtime stays without it.
"""
from __future__ import annotations

import math
import sys
from pathlib import Path

from usvlink.config import ConfigError

EXTRA_MISSING = "usvlink view: needs the view extra (aiohttp): pip install 'usvlink[view]'"


def parse_http(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (port 0: any free one) -> (host, port); a ConfigError on ``--http`` otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or int(port) > 65535:
        raise ConfigError("--http", f"expected HOST:PORT, e.g. 127.0.0.1:8080, got {text!r}")
    return host, int(port)


def run_log_path(arg: str) -> Path:
    """A run folder (its run.jsonl) or a run log itself."""
    from usvlink.record import LOG_NAME

    p = Path(arg)
    if p.is_dir():
        p = p / LOG_NAME
    if not p.is_file():
        raise ConfigError("--replay", f"no run log at {p}")
    return p


def main(args) -> int:
    try:
        import aiohttp  # noqa: F401
    except ImportError:
        print(EXTRA_MISSING, file=sys.stderr)
        return 2
    import asyncio

    from usvlink.ports import ensure_free
    from usvlink.view.server import LiveSource, ReplaySource, serve

    host, port = parse_http(args.http)
    replay = args.replay or args.run
    if args.replay and args.run:
        raise ConfigError("--replay", "give the run once (RUN or --replay RUN)")
    if replay:
        if not (args.speed > 0 and math.isfinite(args.speed)):
            raise ConfigError("--speed", "must be > 0")
        path = run_log_path(replay)
        try:
            source = ReplaySource(path, args.speed)
        except (OSError, ValueError, KeyError, IndexError, TypeError) as e:
            raise ConfigError("--replay", f"{path} is not a readable run log: {e}") from None
    elif args.config:
        from usvlink.bus.inject import fleet_endpoints, own_protocol
        from usvlink.config import load_fleet

        cfg = load_fleet(args.config)
        if not cfg.zenoh.enabled:
            raise ConfigError("zenoh.enabled", "is false: the fleet has no bus to view")
        connect = args.zenoh_connect or fleet_endpoints(cfg.zenoh)
        if not connect and not cfg.zenoh.multicast_scouting:
            raise ConfigError("zenoh", "no fixed endpoint to reach the fleet at: give --zenoh-connect "
                                       "or a fixed port in zenoh.listen")
        source = LiveSource(cfg, connect, args.zenoh_listen or [f"{own_protocol(cfg.zenoh)}/127.0.0.1:0"])
    else:
        raise ConfigError("--config", "give a fleet config (live view) or a run to replay (--replay RUN)")
    if port:
        ensure_free("tcp", host, port)
    source.open()
    try:
        asyncio.run(serve(source, host, port))
    finally:
        source.close()
    return 0
