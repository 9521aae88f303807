"""A second fleet process for the bus tests: drives (pretends to) some vessels over a real FleetBus.

    python tests/bus_peer.py --fleet F --connect tcp/127.0.0.1:P --own usv2,usv3 [--garbage] [--obstacle]

Prints "ready" once its session is open, "peer <id>" when it first sees another
process's vessel alive, and exits 0 on SIGTERM (closing its session).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time

from usvlink.bus import FleetBus, Formation, Obstacle, VesselState, keys
from usvlink.config import ZenohConfig


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fleet", required=True)
    ap.add_argument("--listen", default="tcp/127.0.0.1:0")
    ap.add_argument("--connect", action="append", default=[])
    ap.add_argument("--own", required=True)
    ap.add_argument("--garbage", action="store_true", help="also publish malformed samples")
    ap.add_argument("--obstacle", action="store_true", help="also publish an obstacle (ttl 2 s) every 0.2 s")
    ap.add_argument("--duration-s", type=float, default=60.0)
    args = ap.parse_args()
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    own = args.own.split(",")
    cfg = ZenohConfig(listen=(args.listen,), connect=tuple(args.connect))
    with FleetBus(cfg, args.fleet, own) as bus:
        print("ready", flush=True)
        seen: set[str] = set()
        t0 = time.monotonic()
        i = 0
        while not stop and time.monotonic() - t0 < args.duration_s:
            for n, vid in enumerate(own):
                bus.publish_state(VesselState(id=vid, lat_deg=-35.0 + 1e-5 * n, lon_deg=149.0, heading_deg=45.0,
                                              speed_mps=1.5, mode="GUIDED", commanded=True, stamp_unix=time.time()))
            bus.publish_formation(Formation(leader_id=own[0], heading_deg=90.0, goal_index=1, phase="underway"))
            if args.obstacle and i % 4 == 0:
                bus.publish_obstacle(Obstacle(source="peer", id="buoy", lat_deg=-35.001, lon_deg=149.002,
                                              radius_m=6.0, ttl_s=2.0))
            if args.garbage and i % 4 == 0:
                s = bus.session
                s.put(keys.state_key(args.fleet, "usv9"), b"\xff\x00 not json")
                s.put(keys.state_key(args.fleet, "usv9"), json.dumps({"v": 99, "type": "state"}))
                s.put(keys.state_key(args.fleet, "usv8"), json.dumps(
                    {"v": 1, "type": "state", "id": "usv7", "lat_deg": 0, "lon_deg": 0, "heading_deg": 0,
                     "speed_mps": 0}))
                s.put(keys.obstacle_key(args.fleet, "peer", "big"), b"{" + b" " * 10_000 + b"}")
                s.put(f"usvlink/{args.fleet}/no/such/key", b"{}")
            snap = bus.poll(time.monotonic())
            for vid in sorted(set(snap.peers) - seen):
                if snap.peers[vid].alive:
                    seen.add(vid)
                    print(f"peer {vid}", flush=True)
            i += 1
            time.sleep(0.05)
    return 0


if __name__ == "__main__":
    sys.exit(main())
