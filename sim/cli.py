"""`usvlink emulate`: build the boats from a fleet config or --boats, run until stopped.

Start poses: a vessel's ``start`` (local frame relative to the fleet's
``origin``, or to --home when origin is null); a vessel without one starts in
a column astern of the origin, vessel i at x = -i * max(formation.spacing_m,
2 * boat.length_m), heading east. ``--boats N``: boat i is ``boat<i+1>``,
sysid i + 1, on 127.0.0.1 port P + i (default 14551), in the same column.
With --config, ``--base-port P`` moves the vessels' ports so that the first is
P and the others keep their offsets (usvlink.ports.with_base_port).
"""
from __future__ import annotations

import dataclasses
import logging
import math
import signal

from usvlink.config import BoatConfig, ConfigError, EmulatorConfig, FleetConfig, fixed_output_address, load_fleet
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import LinkAddress, parse_link_url
from usvlink.ports import ensure_free, with_base_port

from usvlink_sim.mavlink_io import read_key_file, serve_address
from usvlink_sim.runner import Emulator, ObstacleTruth, ServedBoat
from usvlink_sim.vehicle import BoatSetup

log = logging.getLogger("usvlink.emulate")

DEFAULT_SPACING_M = 5.0
DEFAULT_BASE_PORT = 14551


def _home(text: str) -> LocalFrame:
    try:
        lat_s, lon_s = text.split(",")
        lat, lon = float(lat_s), float(lon_s)
    except ValueError:
        raise ConfigError("--home", f"expected LAT,LON in degrees, got {text!r}") from None
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise ConfigError("--home", f"out of range: {text!r}")
    return LocalFrame.from_degrees(lat, lon)


def _column_pose(i: int, spacing: float) -> tuple[float, float, float]:
    return -i * spacing, 0.0, 0.0


def boats_from_fleet(cfg: FleetConfig, frame: LocalFrame) -> tuple[list[ServedBoat], list[ObstacleTruth]]:
    boats = []
    for i, v in enumerate(cfg.vessels):
        try:
            serve = serve_address(parse_link_url(v.link))
        except ValueError as e:
            raise ConfigError(f"vessels[{i}].link", str(e)) from None
        x, y, h = cfg.start_pose(i)     # checked at load: clear of obstacles and of each other
        source = None
        if v.autopilot_address:  # the service hears only this address: send from it
            host, _, port = v.autopilot_address.rpartition(":")
            source = (host, int(port))
        boats.append(ServedBoat(BoatSetup(v.id, v.sysid, x, y, h), serve, source))
    obstacles = []
    for o in cfg.obstacles:
        if o.x_m is not None:
            x, y = o.x_m, o.y_m
        else:
            x, y = frame.to_local(o.lat_deg * 1e7, o.lon_deg * 1e7)
        obstacles.append(ObstacleTruth(x, y, o.radius_m))
    return boats, obstacles


def boats_from_args(n: int, base_port: int, tcp: bool) -> list[ServedBoat]:
    if not 1 <= n <= 254:
        raise ConfigError("--boats", f"must be 1..254, got {n}")
    if not (0 < base_port and base_port + n - 1 < 65536):
        raise ConfigError("--base-port", f"ports {base_port}..{base_port + n - 1} are not all valid")
    kind = "tcp" if tcp else "udp"
    return [ServedBoat(BoatSetup(f"boat{i + 1}", i + 1, *_column_pose(i, DEFAULT_SPACING_M)),
                       LinkAddress(kind, host="127.0.0.1", port=base_port + i)) for i in range(n)]


def build(args) -> Emulator:
    """An :class:`Emulator` from parsed `usvlink emulate` arguments (sockets bound, not yet running)."""
    home = _home(args.home)
    if args.config:
        cfg = load_fleet(args.config)
        if args.base_port:
            cfg = with_base_port(cfg, args.base_port)
        frame = LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg) if cfg.origin else home
        boats, obstacles = boats_from_fleet(cfg, frame)
        if args.tcp:
            boats = [ServedBoat(b.setup, LinkAddress("tcp", host=b.serve.host, port=b.serve.port))
                     if b.serve.kind == "udp" else b for b in boats]
        emu, hull = cfg.emulator, cfg.boat
        key_file, key_field = emu.signing_key_file, "emulator.signing_key_file"
        if key_file is None and cfg.mavlink.signing_key_file is not None:
            key_file, key_field = cfg.mavlink.signing_key_file, "mavlink.signing_key_file"
    else:
        if args.boats is None:
            raise ConfigError("--boats", "give --config FLEET.yaml or --boats N")
        frame = home
        boats, obstacles = boats_from_args(args.boats, args.base_port or DEFAULT_BASE_PORT, args.tcp), []
        emu, hull = EmulatorConfig(), BoatConfig()
        key_file, key_field = None, ""
    if args.speedup is not None:
        if not (args.speedup > 0 and math.isfinite(args.speedup)):
            raise ConfigError("--speedup", f"must be > 0, got {args.speedup}")
        emu = dataclasses.replace(emu, speedup=float(args.speedup))
    picks = {k: getattr(args, k, None) for k in ("model", "weather", "startup_timing")}
    emu = dataclasses.replace(emu, **{k: v for k, v in picks.items() if v is not None})
    try:
        emu._validate("emulator")
    except ConfigError as e:
        raise ConfigError("--weather" if e.path == "emulator.weather" else e.path, e.problem) from None
    for url in args.output or []:
        try:
            fixed_output_address(url)
        except ValueError as e:
            raise ConfigError("--output", str(e)) from None
    emu = dataclasses.replace(emu, outputs=emu.outputs + tuple(args.output or ()))
    key = read_key_file(key_file, key_field) if key_file else None
    for b in boats:
        if b.serve.kind in ("udp", "tcp"):
            ensure_free(b.serve.kind, b.serve.host, b.serve.port)
    return Emulator(boats, frame, emu, hull, obstacles, key=key, out_dir=args.out,
                    control_port=args.control_port, duration_s=args.duration,
                    quiet=args.quiet or not log.isEnabledFor(logging.INFO))


def main(args) -> int:
    emulator = build(args)
    for b, link in zip(emulator.boats, emulator.links):
        log.info(f"{b.vessel_id} sysid {b.sysid} on {link.describe()}{' (signed)' if link.signing else ''}",
                 extra={"vessel": b.vessel_id})

    def on_signal(signum, frame):
        emulator._stop.set()
        emulator._wake()

    old_term = signal.signal(signal.SIGTERM, on_signal)
    old_int = signal.signal(signal.SIGINT, on_signal)
    try:
        emulator.run()
    finally:
        signal.signal(signal.SIGTERM, old_term)
        signal.signal(signal.SIGINT, old_int)
    return 0
