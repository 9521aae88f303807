"""`usvlink ...` subcommands.

Each subcommand's module is imported only when it runs, so `usvlink fleet` on a
Raspberry Pi does not pay for matplotlib. A :class:`ConfigError` anywhere
becomes one line on stderr and exit status 2, never a traceback.
"""
from __future__ import annotations

import argparse
import importlib
import sys

from usvlink.config import ConfigError

# subcommand -> "module:function"; the function takes the parsed args and returns an exit status
COMMANDS = {
    "sim": "usvlink.simulate:main",
    "campaign": "usvlink.campaign:main",
    "emulate": "sim.cli:main",
    "fleet": "usvlink.service:main",
    "demo": "usvlink.demo:main",
    "report": "usvlink.report:main",
    "obstacle": "usvlink.bus.inject:main",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="usvlink", description="Formation control for ArduPilot boats")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("sim", help="run the paper's kinematic experiment offline (default: the obstacle run)")
    p.add_argument("--config", help="scenario YAML (default: the embedded configs/paper-obstacles.yaml)")
    p.add_argument("--out", default="runs/sim", help="output folder (default: runs/sim)")
    p.add_argument("--compare", metavar="FIELD=V1,V2",
                   help="run once per value and compare, e.g. follower_max_speed_mps=0.1,0.2")
    p.add_argument("--no-figures", action="store_true", help="write metrics and log only")
    p.add_argument("--quiet", action="store_true", help="no progress line")

    p = sub.add_parser("campaign", help="run planners on seeded random scenarios, in parallel")
    p.add_argument("--seeds", type=int, default=100, help="number of scenarios (default 100)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--planners", default="paper,safe", help="comma-separated planners (default paper,safe)")
    p.add_argument("--jobs", type=int, default=0, help="worker processes (default: all cores)")
    p.add_argument("--out", default="runs/campaign")
    p.add_argument("--size", choices=("full", "small"), default="full",
                   help="scenario size: full (3-12 boats, 3-15 obstacles, 30-50 m) or small (quick, for tests)")
    p.add_argument("--no-figures", action="store_true", help="no figures of the worst runs")
    p.add_argument("--safety", metavar="FIELD=V,...",
                   help="override the safe planner's SafetyConfig, e.g. safety_filter=false,margin_m=0.2")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("emulate", help="serve emulated ArduRover boats over MAVLink")
    p.add_argument("--config", help="fleet YAML: one boat per vessel, served where its link points")
    p.add_argument("--boats", type=int, help="without --config: number of boats")
    p.add_argument("--base-port", type=int, default=14551, help="boat i on UDP/TCP port P + i (default 14551)")
    p.add_argument("--home", default="-35.363261,149.165230",
                   help="LAT,LON of the local origin, where boat 1 starts (default: ArduPilot SITL home); "
                        "write --home=-35.36,149.16 when LAT is negative")
    p.add_argument("--tcp", action="store_true", help="serve TCP instead of UDP")
    p.add_argument("--speedup", type=float, help="sim seconds per wall second (overrides the config)")
    p.add_argument("--model", choices=("kinematic", "rudder", "skid"),
                   help="boat physics (overrides emulator.model): rudder = SITL motorboat, skid = motorboat-skid")
    p.add_argument("--weather", choices=("calm", "stock"), help="overrides emulator.weather (stock: SITL's motorboat.parm)")
    p.add_argument("--startup-timing", choices=("fast", "sitl"), help="overrides emulator.startup_timing")
    p.add_argument("--out", help="folder for the contact log and exit summary")
    p.add_argument("--output", action="append", metavar="URL",
                   help="fixed output every boat also sends to, e.g. udpout:127.0.0.1:14550 (repeatable)")
    p.add_argument("--control-port", type=int, metavar="PORT",
                   help="JSON-over-UDP control port on 127.0.0.1 for runtime faults and status")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S sim seconds (default: until Ctrl-C)")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("fleet", help="drive a fleet of boats in formation (the service)")
    p.add_argument("--config", required=True, help="fleet YAML")
    p.add_argument("--vessels", help="comma-separated vessel ids this process drives (default: all)")
    p.add_argument("--out", help="run folder for the run log and tlogs (default runs/fleet-<time>)")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="the boats run this many times faster than real time (paced by their time_boot_ms)")
    p.add_argument("--zenoh-listen", action="append", help="override zenoh.listen (repeatable)")
    p.add_argument("--zenoh-connect", action="append", help="override zenoh.connect (repeatable)")
    p.add_argument("--exit-at-goal", action="store_true",
                   help="exit (boats to HOLD) once the formation keeps station at the final goal")
    p.add_argument("--max-duration-s", type=float, help="stop after this many vessel seconds")
    p.add_argument("--status-file", help="write a health status JSON here every second (Docker healthcheck)")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("demo", help="emulated boats + the service on configs/fleet.yaml, to the goal, with a report")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--speedup", type=float, default=5.0,
                   help="sim seconds per wall second (default 5: at 10 the service's ticks fall behind the boats)")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("report", help="figures and metrics.json from a run folder")
    p.add_argument("run_dir")

    p = sub.add_parser("obstacle", help="publish obstacles on the fleet's Zenoh bus")
    osub = p.add_subparsers(dest="obstacle_command", required=True, metavar="ACTION")
    a = osub.add_parser("add", help="publish one obstacle with a time to live")
    a.add_argument("--config", required=True, help="fleet YAML (for the fleet name and Zenoh settings)")
    a.add_argument("--lat", type=float, required=True)
    a.add_argument("--lon", type=float, required=True)
    a.add_argument("--radius-m", type=float, required=True)
    a.add_argument("--ttl-s", type=float, default=60.0, help="receivers forget it this long after (default 60)")
    a.add_argument("--id", default=None, help="obstacle id (default: a random one); the same id replaces it")
    a.add_argument("--source", default="cli", help="publisher name in the key (default cli)")
    a.add_argument("--vn-mps", type=float, default=0.0, help="velocity north, for a moving obstacle")
    a.add_argument("--ve-mps", type=float, default=0.0, help="velocity east, for a moving obstacle")
    r = osub.add_parser("remove", help="withdraw an obstacle before its TTL")
    r.add_argument("--config", required=True, help="fleet YAML (for the fleet name and Zenoh settings)")
    r.add_argument("--id", required=True)
    r.add_argument("--source", default="cli")
    for x in (a, r):
        x.add_argument("--wait-s", type=float, default=5.0,
                       help="wait this long for a fleet subscriber, else exit 1 (default 5)")
        x.add_argument("--repeat-s", type=float, default=1.0,
                       help="re-send for this long, for late-discovered peers (default 1)")
        x.add_argument("--zenoh-connect", action="append", help="fleet endpoint (default: from the config)")
        x.add_argument("--zenoh-listen", action="append", help="own endpoint (default tcp/127.0.0.1:0)")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    module_name, func_name = COMMANDS[args.command].split(":")
    try:
        func = getattr(importlib.import_module(module_name), func_name)
        return int(func(args) or 0)
    except ConfigError as e:
        print(f"usvlink {args.command}: config error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
