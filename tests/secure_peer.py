"""A process on a fleet's secured (or plain) bus for the security tests: publishes what it is told.

    python tests/secure_peer.py --config F --identity usv1 --connect tls/127.0.0.1:P \
        [--certs-dir D] [--plain] [--state usv1] [--state usv0] [--obstacle radar/buoy] [--ahead-of usv0]

Every 50 ms it puts a VesselState for each ``--state`` id (near the fleet's origin) and an
Obstacle for each ``--obstacle`` SOURCE/ID; ``--ahead-of V`` republishes V's latest state from the
bus 7 m ahead of it (the peer spoof of issue 15). ``--certs-dir`` shows other certificates than
the config's (e.g. another CA's), ``--plain`` no certificate at all (a tcp/ session). Prints
"ready" once the session is open; on SIGTERM it exits 0 after one JSON line: what it saw of V.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import signal
import sys
import time

from usvlink.bus import Obstacle, VesselState, decode, encode, keys
from usvlink.bus.access import access_for
from usvlink.bus.session import open_session
from usvlink.config import ZenohConfig, load_fleet

AHEAD_M = 7.0
M_PER_DEG_LAT = 111_318.84502145034  # ArduPilot's LOCATION_SCALING_FACTOR, per degree


def ahead(s: VesselState, metres: float) -> VesselState:
    h = math.radians(s.heading_deg)
    dlat = metres * math.cos(h) / M_PER_DEG_LAT
    dlon = metres * math.sin(h) / (M_PER_DEG_LAT * max(math.cos(math.radians(s.lat_deg)), 0.01))
    return dataclasses.replace(s, lat_deg=s.lat_deg + dlat, lon_deg=s.lon_deg + dlon, stamp_unix=time.time())


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", required=True)
    ap.add_argument("--identity", default="")
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--certs-dir")
    ap.add_argument("--plain", action="store_true")
    ap.add_argument("--mode", default="peer", choices=("peer", "client"))
    ap.add_argument("--state", action="append", default=[])
    ap.add_argument("--obstacle", action="append", default=[])
    ap.add_argument("--ahead-of")
    ap.add_argument("--duration-s", type=float, default=120.0)
    args = ap.parse_args()
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    cfg = load_fleet(args.config)
    tls = cfg.zenoh.tls
    if tls is not None and args.certs_dir:
        tls = dataclasses.replace(tls, certs_dir=args.certs_dir)
    if args.plain:
        tls = None
    proto = "tls" if tls is not None else "tcp"
    zcfg = ZenohConfig(mode=args.mode, listen=(f"{proto}/127.0.0.1:0",) if args.mode == "peer" else (),
                       connect=tuple(args.connect), tls=tls)
    access = access_for(dataclasses.replace(cfg, zenoh=zcfg), args.identity) if tls is not None else None
    latest: list[VesselState] = []
    seen = [0]

    def on_state(sample) -> None:
        try:
            latest[:] = [decode(VesselState, sample.payload.to_bytes())]
            seen[0] += 1
        except Exception:
            pass

    origin = cfg.origin
    lat0, lon0 = (origin.lat_deg, origin.lon_deg) if origin is not None else (-35.0, 149.0)
    session = open_session(zcfg, access=access)
    try:
        if args.ahead_of:
            session.declare_subscriber(keys.state_key(cfg.fleet, args.ahead_of), on_state)
        print("ready", flush=True)
        t0 = time.monotonic()
        while not stop and time.monotonic() - t0 < args.duration_s:
            for n, vid in enumerate(args.state):
                session.put(keys.state_key(cfg.fleet, vid), encode(VesselState(
                    id=vid, lat_deg=lat0 + 1e-4 * n, lon_deg=lon0, heading_deg=90.0, speed_mps=1.0, mode="GUIDED",
                    commanded=True, stamp_unix=time.time())))
            for spec in args.obstacle:
                source, oid = spec.split("/")
                session.put(keys.obstacle_key(cfg.fleet, source, oid), encode(Obstacle(
                    source=source, id=oid, lat_deg=lat0 + 0.01, lon_deg=lon0 + 0.01, radius_m=2.0, ttl_s=5.0)))
            if args.ahead_of and latest:
                session.put(keys.state_key(cfg.fleet, args.ahead_of), encode(ahead(latest[0], AHEAD_M)))
            time.sleep(0.05)
        print(json.dumps({"seen": seen[0]}), flush=True)
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
