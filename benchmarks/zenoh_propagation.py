"""Zenoh state propagation between two processes on loopback, through FleetBus on both ends.

    python benchmarks/zenoh_propagation.py [--samples 2000] [--vessels 6] [--rate-hz 10] [--json]

This process publishes ``--vessels`` VesselStates per tick at ``--rate-hz``
(what a service driving that many boats does); a child process polls its own
FleetBus every 0.5 ms, as a control loop would at a much lower rate, and takes
for each state it sees ``time.time() - state.stamp_unix`` (one host, one
clock). Printed: p50 / p99 / max in ms; with --json one JSON object on stdout.
The figure includes encode, Zenoh over TCP loopback, the callback, the queue,
decode and validation — not the control loop's own tick, which adds up to one
period on top.
"""
from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import time

from usvlink.bus import FleetBus, VesselState
from usvlink.config import ZenohConfig

FLEET = "bench"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def receiver(port: int, samples: int, timeout_s: float) -> int:
    cfg = ZenohConfig(listen=("tcp/127.0.0.1:0",), connect=(f"tcp/127.0.0.1:{port}",))
    latencies: list[float] = []
    with FleetBus(cfg, FLEET, ["rx"]) as bus:
        last: dict[str, float] = {}
        deadline = time.monotonic() + timeout_s
        while len(latencies) < samples and time.monotonic() < deadline:
            snap = bus.poll(time.monotonic())
            now = time.time()
            for vid, peer in snap.peers.items():
                stamp = peer.state.stamp_unix
                if last.get(vid) != stamp:
                    last[vid] = stamp
                    latencies.append(now - stamp)
            time.sleep(0.0005)
        json.dump({"latencies_s": latencies, "dropped": snap.counters.get("dropped", 0)}, sys.stdout)
    return 0


def pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--vessels", type=int, default=6)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--role", default="publisher", choices=["publisher", "receiver"], help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    ticks = -(-args.samples // args.vessels)
    expected_s = ticks / args.rate_hz
    if args.role == "receiver":
        return receiver(args.port, args.samples, expected_s + 30)

    port = free_tcp_port()
    ids = [f"usv{i}" for i in range(args.vessels)]
    with FleetBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), FLEET, ids) as bus:
        child = subprocess.Popen([sys.executable, __file__, "--role", "receiver", "--port", str(port),
                                  "--samples", str(args.samples), "--vessels", str(args.vessels),
                                  "--rate-hz", str(args.rate_hz)], stdout=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 10
            while "rx" not in bus.poll(time.monotonic()).alive:  # the receiver's token: it is subscribed
                if time.monotonic() > deadline or child.poll() is not None:
                    raise SystemExit("receiver did not come up")
                time.sleep(0.01)
            period = 1.0 / args.rate_hz
            t_next = time.monotonic()
            for tick in range(ticks + 5):  # a few spare ticks for the last samples
                if child.poll() is not None:
                    break
                for n, vid in enumerate(ids):
                    bus.publish_state(VesselState(id=vid, lat_deg=-35.0 + 1e-6 * tick, lon_deg=149.0 + 1e-6 * n,
                                                  heading_deg=90.0, speed_mps=1.5, mode="GUIDED",
                                                  commanded=True, stamp_unix=time.time()))
                if tick % 10 == 0:
                    print(f"\rtick {tick}/{ticks}", end="", file=sys.stderr, flush=True)
                t_next += period
                time.sleep(max(0.0, t_next - time.monotonic()))
            out, _ = child.communicate(timeout=30)
        finally:
            child.kill()
            child.wait(10)
    print(file=sys.stderr)
    result = json.loads(out)
    lat_ms = [x * 1000 for x in result["latencies_s"]]
    if not lat_ms:
        raise SystemExit("no samples received")
    summary = {"samples": len(lat_ms), "vessels": args.vessels, "rate_hz": args.rate_hz,
               "p50_ms": round(statistics.median(lat_ms), 3), "p99_ms": round(pct(lat_ms, 0.99), 3),
               "max_ms": round(max(lat_ms), 3), "dropped": result["dropped"]}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"Zenoh state propagation, 2 processes on loopback, {summary['vessels']} vessels at "
              f"{summary['rate_hz']:g} Hz: {summary['samples']} samples, p50 {summary['p50_ms']:.3f} ms, "
              f"p99 {summary['p99_ms']:.3f} ms, max {summary['max_ms']:.3f} ms, dropped {summary['dropped']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
