"""Zenoh state propagation between two processes on loopback, through FleetBus on both ends: the plain
bus beside the secured one (mutual TLS and access control, zenoh.tls), in one run.

    python benchmarks/zenoh_propagation.py [--runs 3] [--samples 1200] [--vessels 6] [--rate-hz 10]
                                           [--bus plain,tls] [--json]

Each run publishes ``--vessels`` VesselStates per tick at ``--rate-hz`` from this process (what a
service driving that many boats does; on the secured bus each under its own vessel's certificate
would be one process per boat, here one session as the first vessel with a policy that lets it
publish them all is the same cost per sample); a child process polls its own FleetBus every 0.5 ms,
as a control loop would at a much lower rate, and takes for each state it sees
``time.time() - state.stamp_unix`` (one host, one clock). The buses alternate run by run (plain,
tls, plain, ...) so that a busy machine hits both alike. Printed per bus: the median over the runs
of each run's p50 and p99, and the worst max, in ms; with --json one JSON object on stdout. The
figure includes encode, Zenoh over TCP (or TLS) loopback, the access-control check, the callback,
the queue, decode and validation — not the control loop's own tick, which adds up to one period on
top. Target for the secured bus: p99 <= 5 ms.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from usvlink.bus import FleetBus, VesselState, keys
from usvlink.bus.access import Access, access_for, identities
from usvlink.config import ZenohConfig, load_fleet

FLEET = "bench"
RX = "rx"


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def secured_fleet(folder: Path, vessels: int):
    """A fleet file for the benchmark's vessels and the receiver, with certificates for all of them."""
    from usvlink.certs import write_certs

    ids = [f"usv{i}" for i in range(vessels)] + [RX]
    data = {"fleet": FLEET, "vessels": [{"id": v, "link": f"udpout:127.0.0.1:{20000 + i}", "sysid": i + 1}
                                        for i, v in enumerate(ids)],
            "mission": {"goal": {"x_m": 100.0, "y_m": 0.0}},
            "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 45},
            "formation": {"shape": "line-abreast", "spacing_m": 10.0},
            "zenoh": {"listen": ["tls/127.0.0.1:0"], "tls": {"certs_dir": str(folder / "certs")}}}
    path = folder / "bench.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    cfg = load_fleet(path)
    write_certs(identities(cfg), FLEET, folder / "certs")
    return path, cfg


def publisher_access(cfg) -> Access:
    """The first vessel's identity, allowed every benchmark vessel's state (one session stands for one
    process per boat)."""
    a = access_for(cfg, "usv0")
    policy = json.loads(json.dumps(a.policy))
    for rule in policy["rules"]:
        if rule["id"] == "publish usv0":
            rule["key_exprs"] = [keys.state_key(FLEET, v.id) for v in cfg.vessels]
    return dataclasses.replace(a, policy=policy)


def receiver(port: int, samples: int, timeout_s: float, config: str | None) -> int:
    proto, tls, access = "tcp", None, None
    if config:
        cfg = load_fleet(config)
        # the receiver enforces the policy too: the one that lets the publisher's session stand for every boat
        proto, tls, access = "tls", cfg.zenoh.tls, Access(RX, publisher_access(cfg).policy)
    zcfg = ZenohConfig(listen=(f"{proto}/127.0.0.1:0",), connect=(f"{proto}/127.0.0.1:{port}",), tls=tls)
    latencies: list[float] = []
    with FleetBus(zcfg, FLEET, [RX], access=access) as bus:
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


def one_run(args, secured) -> dict:
    """One publisher (here) and one receiver (a child) on the plain bus, or with ``secured`` (path, cfg)."""
    port = free_tcp_port()
    ids = [f"usv{i}" for i in range(args.vessels)]
    ticks = -(-args.samples // args.vessels)
    if secured:
        path, cfg = secured
        zcfg = dataclasses.replace(cfg.zenoh, listen=(f"tls/127.0.0.1:{port}",))
        access, child_cfg = publisher_access(cfg), ["--child-config", str(path)]
    else:
        zcfg, access, child_cfg = ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), None, []
    with FleetBus(zcfg, FLEET, ids, access=access) as bus:
        child = subprocess.Popen([sys.executable, __file__, "--role", "receiver", "--port", str(port),
                                  "--samples", str(args.samples), "--vessels", str(args.vessels),
                                  "--rate-hz", str(args.rate_hz)] + child_cfg, stdout=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 20
            while RX not in bus.poll(time.monotonic()).alive:  # the receiver's token: it is subscribed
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
                t_next += period
                time.sleep(max(0.0, t_next - time.monotonic()))
            out, _ = child.communicate(timeout=30)
        finally:
            child.kill()
            child.wait(10)
    result = json.loads(out)
    lat_ms = [x * 1000 for x in result["latencies_s"]]
    if not lat_ms:
        raise SystemExit("no samples received")
    return {"samples": len(lat_ms), "p50_ms": statistics.median(lat_ms), "p99_ms": pct(lat_ms, 0.99),
            "max_ms": max(lat_ms), "dropped": result["dropped"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs per bus (default 3)")
    ap.add_argument("--samples", type=int, default=1200, help="states per run (default 1200)")
    ap.add_argument("--vessels", type=int, default=6)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--bus", default="plain,tls", help="which buses, comma-separated (default plain,tls)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--role", default="publisher", choices=["publisher", "receiver"], help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--child-config", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "receiver":
        return receiver(args.port, args.samples, args.samples / args.vessels / args.rate_hz + 30, args.child_config)
    buses = [b.strip() for b in args.bus.split(",") if b.strip()]
    if not set(buses) <= {"plain", "tls"} or not buses:
        raise SystemExit("--bus takes plain, tls or both")
    runs: dict[str, list[dict]] = {b: [] for b in buses}
    with tempfile.TemporaryDirectory(prefix="usvlink-bench-") as tmp:
        secured = secured_fleet(Path(tmp), args.vessels) if "tls" in buses else None
        for r in range(args.runs):
            for b in buses:
                print(f"\rrun {r + 1}/{args.runs}: {b}   ", end="", file=sys.stderr, flush=True)
                runs[b].append(one_run(args, secured if b == "tls" else None))
    print(file=sys.stderr)
    summary = {"vessels": args.vessels, "rate_hz": args.rate_hz, "runs": args.runs, "buses": {
        b: {"samples": sum(x["samples"] for x in rs),
            "p50_ms": round(statistics.median(x["p50_ms"] for x in rs), 3),
            "p99_ms": round(statistics.median(x["p99_ms"] for x in rs), 3),
            "max_ms": round(max(x["max_ms"] for x in rs), 3),
            "dropped": sum(x["dropped"] for x in rs)} for b, rs in runs.items()}}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"Zenoh state propagation, 2 processes on loopback, {args.vessels} vessels at {args.rate_hz:g} Hz, "
              f"medians of {args.runs} runs per bus:")
        for b, s in summary["buses"].items():
            name = "plain bus" if b == "plain" else "TLS + access control"
            print(f"  {name:22s} p50 {s['p50_ms']:.3f} ms, p99 {s['p99_ms']:.3f} ms, max {s['max_ms']:.3f} ms "
                  f"({s['samples']} samples, dropped {s['dropped']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
