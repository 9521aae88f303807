"""`usvlink ...` subcommands.

Each subcommand's module is imported only when it runs, so `usvlink fleet` on a
Raspberry Pi does not pay for matplotlib. A :class:`ConfigError` anywhere
becomes one line on stderr and exit status 2, never a traceback. A --config
that names no file here but a bundled config (``fleet``, ``configs/fleet.yaml``)
takes the bundled one, so the README's commands work outside the repository.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
import tempfile
from pathlib import Path

import usvlink

# subcommand -> "module:function"; the function takes the parsed args and returns an exit status
COMMANDS = {
    "sim": "usvlink.simulate:main",
    "campaign": "usvlink.campaign:main",
    "emulate": "usvlink_sim.cli:main",
    "fleet": "usvlink.service:main",
    "demo": "usvlink.demo:main",
    "report": "usvlink.report:main",
    "obstacle": "usvlink.bus.inject:main",
    "config": "usvlink.bundled:main",
    "keygen": "usvlink.keygen:main",
    "certs": "usvlink.certs:main",
    "router": "usvlink.router:main",
    "view": "usvlink.view:main",
}


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a port number: {text!r}") from None
    if not 0 < port < 65536:
        raise argparse.ArgumentTypeError(f"ports are 1..65535, got {port}")
    return port


def build_parser() -> argparse.ArgumentParser:
    from usvlink import logs

    parser = argparse.ArgumentParser(prog="usvlink", description="Formation control for ArduPilot boats")
    parser.add_argument("--version", action="version", version=f"usvlink {usvlink.__version__}")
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
    p.add_argument("--size", choices=("full", "small", "classic"), default="full",
                   help="scenarios: full (3-12 boats in every layout kind: shapes, tight, random slots, columns, "
                        "goals among obstacles; 3-15 obstacles, 30-50 m), classic (named shapes at 2.5-4 m only, "
                        "as before the layout kinds) or small (quick, for tests)")
    p.add_argument("--no-figures", action="store_true", help="no figures of the worst runs")
    p.add_argument("--safety", metavar="FIELD=V,...",
                   help="override the safe planner's SafetyConfig, e.g. safety_filter=false,margin_m=0.2")
    p.add_argument("--quiet", action="store_true")

    p = sub.add_parser("emulate", help="serve emulated ArduRover boats over MAVLink")
    p.add_argument("--config", help="fleet YAML: one boat per vessel, served where its link points")
    p.add_argument("--boats", type=int, help="without --config: number of boats")
    p.add_argument("--base-port", type=_port, metavar="P",
                   help="--boats: boat i on UDP/TCP port P + i (default 14551); --config: the first vessel's port "
                        "becomes P, the others keep their offsets from it")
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
    p.add_argument("--quiet", action="store_true", help="no progress and no events (as --log-level warning)")
    logs.add_arguments(p)

    p = sub.add_parser("fleet", help="drive a fleet of boats in formation (the service)")
    p.add_argument("--config", required=True, help="fleet YAML")
    p.add_argument("--vessels", help="comma-separated vessel ids this process drives (default: all)")
    p.add_argument("--base-port", type=_port, metavar="P",
                   help="move the vessel links' ports: the first vessel's becomes P, the others keep their offsets "
                        "(as `usvlink emulate --base-port P`)")
    p.add_argument("--out", help="run folder for the run log and tlogs (default runs/fleet-<time>)")
    p.add_argument("--speedup", type=float, default=1.0,
                   help="the boats run this many times faster than real time (paced by their time_boot_ms)")
    p.add_argument("--zenoh-listen", action="append", help="override zenoh.listen (repeatable)")
    p.add_argument("--zenoh-connect", action="append", help="override zenoh.connect (repeatable)")
    p.add_argument("--exit-at-goal", action="store_true",
                   help="exit (boats to HOLD) once the formation keeps station at the final goal")
    p.add_argument("--max-duration-s", type=float, help="stop after this many vessel seconds")
    p.add_argument("--status-file", help="write a health status JSON here every second (Docker healthcheck)")
    p.add_argument("--quiet", action="store_true", help="no progress and no events (as --log-level warning)")
    logs.add_arguments(p)

    p = sub.add_parser("demo", help="emulated boats + the service on configs/fleet.yaml, to the goal, with a report")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--speedup", type=float, default=5.0,
                   help="sim seconds per wall second (default 5: at 10 the service's ticks fall behind the boats)")
    p.add_argument("--quiet", action="store_true", help="no progress and no events (as --log-level warning)")
    logs.add_arguments(p)

    p = sub.add_parser("report", help="figures and metrics.json from a run folder; a summary on stdout")
    p.add_argument("run_dir")
    p.add_argument("--quiet", action="store_true", help="no progress while plotting")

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

    p = sub.add_parser("keygen", help="write a new MAVLink 2 signing key (64 hex digits, mode 0600) to FILE")
    p.add_argument("file", metavar="FILE")
    p.add_argument("--force", action="store_true", help="replace FILE if it exists")
    p = sub.add_parser("certs", help="make the secured bus's CA and a certificate per vessel, obstacle source, "
                                     "router and operator in DIR (needs: pip install 'usvlink[certs]')")
    p.add_argument("--config", required=True, help="fleet YAML (its vessels and zenoh.tls.obstacle_sources)")
    p.add_argument("dir", metavar="DIR")
    p.add_argument("--days", type=int, default=1825, help="validity of each certificate (default 1825)")
    p.add_argument("--ca-days", type=int, default=3650, help="validity of a new CA (default 3650)")
    p.add_argument("--host", action="append", metavar="NAME",
                   help="an extra DNS name or IP address in every certificate (repeatable)")
    p.add_argument("--force", action="store_true", help="a new CA and new certificates, replacing DIR's")
    p = sub.add_parser("router", help="a Zenoh router for the fleet's bus (for boats in zenoh.mode: client)")
    p.add_argument("--config", required=True, help="fleet YAML (fleet name, zenoh.tls)")
    p.add_argument("--listen", action="append", metavar="EP",
                   help="where to listen, e.g. tls/0.0.0.0:7447 (repeatable; default: a client config's zenoh.connect)")
    p.add_argument("--connect", action="append", metavar="EP", help="another router to connect to (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no events (as --log-level warning)")
    logs.add_arguments(p)
    p = sub.add_parser("view", help="a live page of the fleet in the browser (from its bus), or a run's replay")
    p.add_argument("run", nargs="?", metavar="RUN", help="a run folder or run.jsonl to replay (as --replay)")
    p.add_argument("--config", help="fleet YAML: the live fleet (its name, Zenoh endpoints, obstacles, mission)")
    p.add_argument("--replay", metavar="RUN", help="a run folder or run.jsonl to replay")
    p.add_argument("--http", default="127.0.0.1:8080", metavar="HOST:PORT",
                   help="where to serve the page (default 127.0.0.1:8080; port 0: any free port)")
    p.add_argument("--speed", type=float, default=1.0, help="replay: mission seconds per second (default 1)")
    p.add_argument("--zenoh-connect", action="append", help="fleet endpoint (default: from the config)")
    p.add_argument("--zenoh-listen", action="append", help="own endpoint (default tcp/127.0.0.1:0)")

    p = sub.add_parser("config", help="the bundled configs: list, show, copy out; the config files' JSON Schema")
    csub = p.add_subparsers(dest="config_command", required=True, metavar="ACTION")
    csub.add_parser("list", help="the bundled configs, their kind (fleet or scenario) and what they are")
    c = csub.add_parser("show", help="print a bundled config")
    c.add_argument("name", metavar="NAME", help="e.g. fleet or fleet.yaml")
    c = csub.add_parser("init", help="copy a bundled config into DIR as NAME.yaml, to edit")
    c.add_argument("name", metavar="NAME")
    c.add_argument("dir", metavar="DIR")
    c.add_argument("--force", action="store_true", help="overwrite DIR/NAME.yaml if it exists")
    c = csub.add_parser("schema", help="print the JSON Schema of config files (for editors and CI)")
    c.add_argument("--kind", choices=("any", "fleet", "scenario"), default="any",
                   help="fleet files, scenario files, or either (default)")
    return parser


def _fleet_preflight(args, scratch: Path) -> None:
    """`usvlink fleet`, before the service is built: --base-port, and links to bind that are taken.

    The service reads its config from ``args.config``, so a config with moved ports is written to
    ``scratch`` (the user's file validated first, so that errors name it) and read from there."""
    from usvlink.config import load_fleet, read_yaml
    from usvlink.mavlink.wire import parse_link_url
    from usvlink.ports import ensure_free, moved_links
    from usvlink.service import own_vessel_ids

    cfg = load_fleet(args.config)
    if args.base_port:
        import yaml

        data = read_yaml(args.config)
        for v, link in zip(data["vessels"], moved_links([v.link for v in cfg.vessels], args.base_port)):
            v["link"] = link
        moved = scratch / Path(args.config).name
        moved.write_text(f"# {args.config} with --base-port {args.base_port}\n" + yaml.safe_dump(data, sort_keys=False))
        cfg = load_fleet(moved)
        if not args.quiet:
            print(f"usvlink fleet: --base-port {args.base_port}: " +
                  ", ".join(f"{v.id} {v.link}" for v in cfg.vessels), file=sys.stderr)
        args.config = str(moved)
    own = set(own_vessel_ids(cfg, args.vessels))
    for v in cfg.vessels:
        a = parse_link_url(v.link)
        if v.id in own and a.kind in ("udpin", "tcpin"):   # the links the service binds
            ensure_free(a.kind[:3], a.host, a.port)
    if cfg.zenoh.enabled:
        for endpoint in args.zenoh_listen or cfg.zenoh.listen:
            protocol, _, address = endpoint.partition("/")
            host, _, port = address.rpartition(":")
            if protocol in ("tcp", "udp", "tls") and port.isdigit() and int(port) and not host.startswith("["):
                ensure_free("tcp" if protocol == "tls" else protocol, host, int(port))  # TLS runs over TCP


def main(argv: list[str] | None = None) -> int:
    try:
        return _main(argv)
    except BaseException as e:  # Ctrl-C at any moment, imports included: exit 130, no traceback
        if _interrupted(e):
            return 130
        raise


def _interrupted(e: BaseException | None) -> bool:
    """A KeyboardInterrupt, or an error it caused: one that lands in a class body being built (as
    matplotlib's imports build them) comes out as a RuntimeError from ``__set_name__``."""
    seen = 0
    while e is not None and seen < 10:
        if isinstance(e, KeyboardInterrupt):
            return True
        e, seen = e.__cause__ or e.__context__, seen + 1
    return False


def _main(argv: list[str] | None) -> int:
    from usvlink import logs  # these (numpy, logging) inside main: a Ctrl-C while they load is caught
    from usvlink.config import ConfigError
    from usvlink.ports import AddressInUse

    args = build_parser().parse_args(argv)
    module_name, func_name = COMMANDS[args.command].split(":")
    if hasattr(args, "log_level"):
        logs.setup(args.command, args.log_level, args.log_json, quiet=args.quiet)
    try:
        if getattr(args, "config", None) and args.command != "config":
            from usvlink.bundled import resolve_config_arg

            args.config = resolve_config_arg(args.config, args.command)
        func = getattr(importlib.import_module(module_name), func_name)
        if args.command != "fleet":
            return int(func(args) or 0)
        with tempfile.TemporaryDirectory(prefix="usvlink-fleet-") as scratch:
            _fleet_preflight(args, Path(scratch))
            return int(func(args) or 0)
    except ConfigError as e:
        print(f"usvlink {args.command}: config error: {e}", file=sys.stderr)
        return 2
    except AddressInUse as e:
        print(f"usvlink {args.command}: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `usvlink config show fleet | head`: the reader left; say nothing more
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
