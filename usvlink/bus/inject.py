"""`usvlink obstacle add` / `remove`: publish (or withdraw) one obstacle on a fleet's bus, then exit.

A radar or AIS bridge does the same thing continuously with :class:`ObstacleSource`:
one key per track (``usvlink/<fleet>/obstacles/<source>/<track id>``),
re-published every period with a TTL of a few periods (a radar at 1 Hz: TTL
3-5 s), so that a track the bridge stops seeing — or a bridge that dies —
disappears from every planner by itself; :meth:`ObstacleSource.withdraw` (a
DELETE on the key) removes it at once.

Delivery. Zenoh publishes fire-and-forget: a sample sent before any subscriber
is connected is lost, and a peer discovered late (gossip) misses what came
before it. So this command (1) waits up to ``--wait-s`` until Zenoh reports a
matching subscriber (a fleet process), failing with exit 1 if none appears,
then (2) re-publishes every 0.25 s for ``--repeat-s`` (default 1 s), each time
with the TTL that remains, so the obstacle expires at the same moment for
every receiver however many copies it got. (3) A fleet process that will not
take the obstacle (too large, covering a boat, a full table of nearer ones)
answers with a Refusal; `add` waits at least REFUSAL_WAIT_S for one and exits 1
with the fleet's reason.

Who may withdraw: a fleet process honours a withdrawal (or a replacement) only
from the Zenoh session that published the obstacle. The CLI's session id is
derived from (fleet, source, id), so `remove` works from another process than
the `add` it follows; so it does for anyone who runs it with the same names.
On a secured bus (``zenoh.tls``) the command shows ``--source``'s certificate, and
the access control lets it publish and withdraw only that source's obstacles.

Reaching the fleet: by default it connects to the config's ``zenoh.connect``
endpoints and to its fixed-port ``zenoh.listen`` endpoints (where the fleet's
own session listens; 0.0.0.0 becomes 127.0.0.1), and listens itself on an
ephemeral loopback port so as not to collide with a service on the same host.
``--zenoh-connect``/``--zenoh-listen`` override both.
"""
from __future__ import annotations

import math
import re
import secrets
import sys
import time
from typing import Sequence

import zenoh

from usvlink.bus import keys
from usvlink.bus.access import Access, access_for
from usvlink.bus.fleet_bus import source_info_of
from usvlink.bus.schema import Obstacle, Refusal, SchemaError, decode, encode
from usvlink.bus.session import open_session
from usvlink.config import ConfigError, FleetConfig, ZenohConfig, load_fleet

REPEAT_PERIOD_S = 0.25
REFUSAL_WAIT_S = 0.5  # a fleet process answers a refused obstacle within a control tick or two


def cli_session_id(fleet: str, source: str, obstacle_id: str) -> str:
    """The Zenoh session id of `usvlink obstacle add|remove` for one obstacle (32 hex digits).

    Zenoh refuses an id with a leading 0, so the top bit is set."""
    import hashlib

    digest = hashlib.sha256(f"usvlink obstacle/{fleet}/{source}/{obstacle_id}".encode()).digest()
    return f"{int.from_bytes(digest[:16], 'big') | 1 << 127:032x}"


class ObstacleSource:
    """Publishes one source's obstacles into a fleet (a radar bridge, an AIS bridge, the CLI)."""

    def __init__(self, session: zenoh.Session, fleet: str, source: str):
        keys.obstacle_key(fleet, source, "x")  # validates fleet and source now
        self.session, self.fleet, self.source = session, fleet, source
        self._pubs: dict[str, zenoh.Publisher] = {}

    def _pub(self, obstacle_id: str) -> zenoh.Publisher:
        if obstacle_id not in self._pubs:
            # obstacles must arrive: block under congestion rather than drop
            self._pubs[obstacle_id] = self.session.declare_publisher(
                keys.obstacle_key(self.fleet, self.source, obstacle_id),
                congestion_control=zenoh.CongestionControl.BLOCK)
        return self._pubs[obstacle_id]

    def subscribed(self, obstacle_id: str) -> bool:
        """Whether Zenoh knows a subscriber (a fleet process) for this obstacle's key."""
        return bool(self._pub(obstacle_id).matching_status.matching)

    def wait_for_subscriber(self, obstacle_id: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while not self.subscribed(obstacle_id):
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)
        return True

    def publish(self, obstacle: Obstacle) -> None:
        if obstacle.source != self.source:
            raise ValueError(f"obstacle source {obstacle.source!r} is not {self.source!r}")
        pub = self._pub(obstacle.id)
        pub.put(encode(obstacle), source_info=source_info_of(pub))

    def withdraw(self, obstacle_id: str) -> None:
        """Remove the obstacle from every receiver now (a DELETE sample on its key); receivers honour it
        only from the session that published the obstacle."""
        pub = self._pub(obstacle_id)
        pub.delete(source_info=source_info_of(pub))


def fleet_endpoints(cfg: ZenohConfig) -> list[str]:
    """Where a fleet process with this config can be reached from the same host."""
    out = list(cfg.connect)
    for ep in cfg.listen:
        m = re.fullmatch(r"([a-z0-9]+)/(.+):(\d+)", ep)
        if not m or m.group(3) == "0":
            continue  # an ephemeral port cannot be connected to
        host = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}.get(m.group(2), m.group(2))
        ep = f"{m.group(1)}/{host}:{m.group(3)}"
        if ep not in out:
            out.append(ep)
    return out


def own_protocol(cfg: ZenohConfig) -> str:
    """The protocol of a helper command's own ephemeral endpoint: tls on a secured bus."""
    return "tls" if cfg.tls is not None else "tcp"


def source_access(fleet: FleetConfig, source: str) -> Access | None:
    """The obstacle source's identity on a secured bus; a source without a certificate is a ConfigError."""
    if fleet.zenoh.tls is not None and source not in fleet.zenoh.tls.obstacle_sources:
        raise ConfigError("--source", f"{source!r} is not in zenoh.tls.obstacle_sources "
                                      f"({', '.join(fleet.zenoh.tls.obstacle_sources) or 'none'}): it has no "
                                      f"certificate on this secured bus")
    return access_for(fleet, source)


def _check_args(args) -> None:
    def need(ok: bool, arg: str, problem: str) -> None:
        if not ok:
            raise ConfigError(arg, problem)

    numbers = [("--wait-s", args.wait_s), ("--repeat-s", args.repeat_s)]
    if args.obstacle_command == "add":
        numbers += [("--lat", args.lat), ("--lon", args.lon), ("--radius-m", args.radius_m),
                    ("--ttl-s", args.ttl_s), ("--vn-mps", args.vn_mps), ("--ve-mps", args.ve_mps)]
    for name, v in numbers:
        need(math.isfinite(v), name, f"must be finite, got {v}")
    need(args.wait_s >= 0, "--wait-s", "must be >= 0")
    need(args.repeat_s >= 0, "--repeat-s", "must be >= 0")
    if args.obstacle_command == "add":
        need(-90 <= args.lat <= 90, "--lat", f"must be between -90 and 90, got {args.lat}")
        need(-180 <= args.lon <= 180, "--lon", f"must be between -180 and 180, got {args.lon}")
        need(0 < args.radius_m <= 10_000, "--radius-m", f"must be in (0, 10000], got {args.radius_m}")
        need(0 < args.ttl_s <= 86_400, "--ttl-s", f"must be in (0, 86400], got {args.ttl_s}")
        need(abs(args.vn_mps) <= 100 and abs(args.ve_mps) <= 100, "--vn-mps/--ve-mps", "must be within ±100 m/s")
    for name, v in (("--id", args.id), ("--source", args.source)):
        if v is not None:
            problem = keys.segment_problem(v)
            need(problem is None, name, f"{problem or ''}, got {v!r}")


def main(args) -> int:
    """`usvlink obstacle add|remove`; 0 when delivered, 1 when no fleet subscriber appeared or a fleet
    process refused the obstacle, 2 on bad input."""
    _check_args(args)
    fleet = load_fleet(args.config)
    limit = fleet.bus.max_obstacle_radius_m
    if args.obstacle_command == "add" and args.radius_m > limit:
        raise ConfigError("--radius-m", f"{args.radius_m:g} m is over the fleet's bus.max_obstacle_radius_m "
                                        f"{limit:g} m: its processes would refuse it")
    obstacle_id = args.id or secrets.token_hex(4)
    connect: Sequence[str] = args.zenoh_connect or fleet_endpoints(fleet.zenoh)
    if not connect and not fleet.zenoh.multicast_scouting:
        raise ConfigError("zenoh", "no fixed endpoint to reach the fleet at: give --zenoh-connect "
                                   "or a fixed port in zenoh.listen")
    zcfg = ZenohConfig(mode="peer", listen=tuple(args.zenoh_listen or (f"{own_protocol(fleet.zenoh)}/127.0.0.1:0",)),
                       connect=tuple(connect), multicast_scouting=fleet.zenoh.multicast_scouting,
                       tls=fleet.zenoh.tls)
    key = keys.obstacle_key(fleet.fleet, args.source, obstacle_id)
    session = open_session(zcfg, zid=cli_session_id(fleet.fleet, args.source, obstacle_id),
                           access=source_access(fleet, args.source))
    refusals: list = []
    try:
        if args.obstacle_command == "add":
            session.declare_subscriber(keys.refusal_key(fleet.fleet, args.source, obstacle_id),
                                       lambda sample: refusals.append(sample.payload.to_bytes()))
        src = ObstacleSource(session, fleet.fleet, args.source)
        if not src.wait_for_subscriber(obstacle_id, args.wait_s):
            print(f"usvlink obstacle {args.obstacle_command}: no fleet subscriber for {key} within "
                  f"{args.wait_s:g} s (tried {', '.join(connect) or 'multicast scouting'}); nothing delivered",
                  file=sys.stderr)
            return 1
        t0 = time.monotonic()
        copies = 0
        while True:
            elapsed = time.monotonic() - t0
            if args.obstacle_command == "remove":
                src.withdraw(obstacle_id)
            else:
                remaining = args.ttl_s - elapsed  # every copy expires at the same moment
                if remaining <= 0:
                    break
                src.publish(Obstacle(source=args.source, id=obstacle_id, lat_deg=args.lat, lon_deg=args.lon,
                                     radius_m=args.radius_m, ttl_s=remaining, vn_mps=args.vn_mps,
                                     ve_mps=args.ve_mps, stamp_unix=time.time()))
            copies += 1
            if refusals or elapsed + REPEAT_PERIOD_S > args.repeat_s:
                break
            time.sleep(REPEAT_PERIOD_S)
        if args.obstacle_command == "add":
            wait_until = t0 + REFUSAL_WAIT_S
            while not refusals and time.monotonic() < wait_until:
                time.sleep(0.02)
            refused = _refusal(refusals)
            if refused is not None:
                print(f"usvlink obstacle add: {key} refused by the fleet"
                      f"{f' (the process driving {refused.by})' if refused.by else ''}: {refused.reason}",
                      file=sys.stderr)
                return 1
        alive = ", ".join(_alive_vessels(session, fleet.fleet)) or "none"
        if args.obstacle_command == "remove":
            print(f"{key}: withdrawn ({copies} copies; vessels alive on the bus: {alive})")
        else:
            print(f"{key}: lat {args.lat:.7f} lon {args.lon:.7f} radius {args.radius_m:g} m ttl {args.ttl_s:g} s "
                  f"({copies} copies; vessels alive on the bus: {alive})")
        return 0
    finally:
        session.close()


def _refusal(payloads: list) -> Refusal | None:
    """The first well-formed Refusal among the payloads received (a malformed one says nothing)."""
    for data in list(payloads):
        try:
            return decode(Refusal, data)
        except SchemaError:
            continue
    return None


def _alive_vessels(session: zenoh.Session, fleet: str) -> list[str]:
    """Which vessels currently hold a liveliness token (informative)."""
    found = set()
    try:
        for reply in session.liveliness().get(keys.alive_selector(fleet), timeout=0.3):
            if reply.ok is not None:
                parsed = keys.parse_key(fleet, str(reply.ok.key_expr))
                if parsed is not None:
                    found.add(parsed.vessel_id)
    except zenoh.ZError:
        pass
    return sorted(found)
