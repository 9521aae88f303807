"""`usvlink router --config fleet.yaml [--listen EP]...`: a Zenoh router for the fleet's bus.

A Python session in router mode (there is no zenohd on these registries): boats
whose config says ``zenoh.mode: client`` reach each other through it, and peers
that do not listen can use it too. On a secured bus it shows ``router.pem`` and
enforces the fleet's access control on what each process sends it (the clients
enforce it again on what the router relays). It says when a vessel's token
appears or vanishes, and runs until SIGINT or SIGTERM.

Where it listens: ``--listen`` (repeatable), else the config's ``zenoh.connect``
endpoints when the config is a client's (where its clients look for it).
"""
from __future__ import annotations

import logging
import queue
import signal
import threading

import zenoh

from usvlink.bus import keys
from usvlink.bus.access import ROUTER, access_for
from usvlink.bus.session import open_session
from usvlink.config import ConfigError, ZenohConfig, load_fleet

log = logging.getLogger("usvlink.router")


def router_endpoints(cfg: ZenohConfig, listen: list[str] | None) -> list[str]:
    if listen:
        return list(listen)
    if cfg.mode == "client" and cfg.connect:
        return list(cfg.connect)
    raise ConfigError("--listen", "give where the router listens (e.g. tls/0.0.0.0:7447); only a client config's "
                                  "zenoh.connect says where its router is")


def main(args) -> int:
    fleet = load_fleet(args.config)
    if not fleet.zenoh.enabled:
        raise ConfigError("zenoh.enabled", "is false: the fleet has no bus to route")
    listen = router_endpoints(fleet.zenoh, args.listen)
    zcfg = ZenohConfig(mode="router", listen=tuple(listen), connect=tuple(args.connect or ()),
                       multicast_scouting=False, tls=fleet.zenoh.tls)
    stop = threading.Event()
    changes: queue.Queue = queue.Queue(maxsize=10_000)
    old = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_token(sample: zenoh.Sample) -> None:  # a Zenoh thread: hand over, never block
        try:
            changes.put_nowait((str(sample.key_expr), sample.kind == zenoh.SampleKind.DELETE))
        except queue.Full:
            pass

    session = open_session(zcfg, access=access_for(fleet, ROUTER))
    try:
        session.liveliness().declare_subscriber(keys.alive_selector(fleet.fleet), on_token, history=True)
        secured = "secured (mutual TLS, access control)" if fleet.zenoh.tls is not None else "plain"
        log.info(f"fleet {fleet.fleet}: {secured} router listening on {', '.join(listen)}"
                 f"{'; connected to ' + ', '.join(args.connect) if args.connect else ''}")
        while not stop.is_set():
            try:
                key, gone = changes.get(timeout=0.2)
            except queue.Empty:
                continue
            parsed = keys.parse_key(fleet.fleet, key)
            if parsed is not None:
                log.info(f"{parsed.vessel_id} {'gone' if gone else 'alive'}", extra={"vessel": parsed.vessel_id})
    finally:
        session.close()
        for sig, h in old.items():
            signal.signal(sig, h)
    log.info("stopped")
    return 0
