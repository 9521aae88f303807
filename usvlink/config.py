"""YAML -> frozen dataclasses, with every error naming its field path.

One loader serves every file usvlink reads (scenario files for `usvlink sim`
and `usvlink campaign`, fleet files for `usvlink fleet` and `usvlink emulate`).
Each schema is a frozen dataclass whose fields carry their type hints; a field
may add a check in its metadata (``check=positive``) and a class may add
cross-field checks in ``_validate(self, path)``. A failure raises
:class:`ConfigError` with the dotted path (``obstacles[2].radius_m``) and the
problem; the CLI prints it and exits with status 2.
"""
from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Optional, Union

import yaml


class ConfigError(ValueError):
    """A config value is wrong. ``path`` is the dotted field path."""

    def __init__(self, path: str, problem: str, source: str | None = None):
        self.path = path or "<root>"
        self.problem = problem
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{self.path}: {problem}")


# ---------------------------------------------------------------- checks

Check = Callable[[Any], Optional[str]]


def positive(v: Any) -> str | None:
    return None if v > 0 else "must be > 0"


def non_negative(v: Any) -> str | None:
    return None if v >= 0 else "must be >= 0"


def in_range(lo: float, hi: float) -> Check:
    def check(v: Any) -> str | None:
        return None if lo <= v <= hi else f"must be between {lo} and {hi}"

    return check


def non_empty(v: Any) -> str | None:
    return None if len(v) > 0 else "must not be empty"


def checked(default: Any = dataclasses.MISSING, *, check: Check | None = None,
            doc: str = "", default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with an optional value check and a docstring."""
    md = {"check": check, "doc": doc}
    if default_factory is not dataclasses.MISSING:
        return field(default_factory=default_factory, metadata=md)
    return field(default=default, metadata=md)


# ---------------------------------------------------------------- loader

def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in typing.get_args(tp))
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp))
    if origin is tuple:
        return "list"
    if dataclasses.is_dataclass(tp):
        return "mapping"
    if tp is type(None):
        return "null"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, path: str) -> Any:
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = typing.get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _convert(arg, value, path)
            except ConfigError as e:
                errors.append(e)
        if len(errors) == 1:
            raise errors[0]
        raise ConfigError(path, f"expected {_type_name(tp)}, got {value!r}")
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(path, f"must be one of {', '.join(repr(a) for a in allowed)}, got {value!r}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, f"expected a list, got {type(value).__name__}")
        (item_tp, _ellipsis) = typing.get_args(tp)
        return tuple(_convert(item_tp, v, f"{path}[{i}]") for i, v in enumerate(value))
    if dataclasses.is_dataclass(tp):
        return load_dataclass(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, f"expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(path, f"must be finite, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"expected a string, got {value!r}")
        return value
    raise TypeError(f"config schema uses unsupported type {tp!r} at {path}")


def load_dataclass(cls: type, data: Any, path: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from a YAML mapping, checking every field."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(path, f"expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    prefix = f"{path}." if path else ""
    for key in data:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise ConfigError(f"{prefix}{key}", f"unknown key (known keys: {known})")
    kwargs = {}
    for name, f in fields.items():
        fpath = f"{prefix}{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(fpath, "is required")
            continue
        value = _convert(hints[name], data[name], fpath)
        check = f.metadata.get("check")
        if check is not None and value is not None:
            problem = check(value)
            if problem:
                raise ConfigError(fpath, problem)
        kwargs[name] = value
    obj = cls(**kwargs)
    validate = getattr(obj, "_validate", None)
    if validate is not None:
        validate(path)
    return obj


def read_yaml(path: str | Path) -> Any:
    """Read a YAML file; a missing file or a syntax error is a ConfigError."""
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError("", f"cannot read file: {e.strerror}", source=str(p)) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError("", f"invalid YAML{where}: {getattr(e, 'problem', e)}", source=str(p)) from None


def load_file(cls: type, path: str | Path) -> Any:
    """Read and validate a YAML file as ``cls``; errors carry the file name."""
    data = read_yaml(path)
    try:
        return load_dataclass(cls, data)
    except ConfigError as e:
        raise ConfigError(e.path, e.problem, source=str(path)) from None


def embedded_config_path(name: str) -> Path:
    """Path of a config shipped with the package (the repo's configs/ folder).

    An installed usvlink has it as package data (``usvlink._configs``); run from a
    source checkout (``python -m usvlink.cli`` in the repo root) the source package
    shadows that mapping, so fall back to the checkout's configs/ folder."""
    from importlib import resources

    try:
        return Path(str(resources.files("usvlink._configs") / name))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parent.parent / "configs" / name


# ---------------------------------------------------------------- shared sections

@dataclass(frozen=True)
class SlotConfig:
    """One follower's slot in the paper's convention (Eq 6, 15)."""

    bearing_deg: float = checked(doc="azimuth alpha_i in the leader's body frame")
    distance_m: float = checked(check=positive, doc="distance l_i from the leader")


@dataclass(frozen=True)
class FormationConfig:
    """Either a named shape or explicit slots, not both."""

    shape: Optional[Literal["paper-triangle", "line-abreast", "column", "wedge", "diamond"]] = checked(
        None, doc="a named shape; any N except paper-triangle (six boats)")
    spacing_m: float = checked(3.0, check=positive, doc="distance between neighbours in a named shape")
    boats: Optional[int] = checked(None, check=in_range(1, 1000), doc="number of boats for a named shape (leader included)")
    slots: Optional[tuple[SlotConfig, ...]] = checked(None, check=non_empty, doc="explicit follower slots")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        if (self.shape is None) == (self.slots is None):
            raise ConfigError(f"{path or 'formation'}", "give exactly one of 'shape' or 'slots'")
        if self.slots is not None and self.boats is not None:
            raise ConfigError(f"{p}boats", "only with 'shape'; with 'slots' the number of boats is len(slots) + 1")
        if self.shape == "paper-triangle" and self.boats not in (None, 6):
            raise ConfigError(f"{p}boats", f"paper-triangle has 6 boats, not {self.boats}")


@dataclass(frozen=True)
class LimitsConfig:
    """Physical limits; the planner turns them into per-step limits from dt_s.
    No defaults: a paper run (0.1 m/s) and a real boat (1.5 m/s) differ too much."""

    leader_speed_mps: float = checked(check=positive, doc="formation speed v_f")
    follower_max_speed_mps: float = checked(check=positive, doc="follower speed cap v_m")
    max_turn_rate_dps: float = checked(check=positive, doc="turn-rate limit omega_m, deg/s")


@dataclass(frozen=True)
class GainsConfig:
    goal: float = checked(5.0, check=positive, doc="goal attractive gain k_att")
    slot: float = checked(5.0, check=positive, doc="ideal-position attractive gain")
    repulsive: float = checked(5.0, check=positive, doc="repulsive gain k_rep")
    influence_m: float = checked(1.0, check=positive, doc="limit distance rho_0")
    cap_weight: float = checked(1.0, check=positive, doc="attractive-force weighting a (Eq 8, 17)")


@dataclass(frozen=True)
class BoatConfig:
    length_m: float = checked(1.0, check=positive)
    width_m: float = checked(0.8, check=positive)


@dataclass(frozen=True)
class PoseConfig:
    x_m: float = checked(0.0, doc="east of the local origin")
    y_m: float = checked(0.0, doc="north of the local origin")
    heading_deg: float = checked(0.0, doc="counter-clockwise from east (+x)")


@dataclass(frozen=True)
class PointConfig:
    x_m: float = checked(doc="east of the local origin")
    y_m: float = checked(doc="north of the local origin")


@dataclass(frozen=True)
class ObstacleConfig:
    x_m: float = checked()
    y_m: float = checked()
    radius_m: float = checked(check=positive)
    vx_mps: float = checked(0.0, doc="velocity east, for a moving obstacle")
    vy_mps: float = checked(0.0, doc="velocity north, for a moving obstacle")


def _inside_any_obstacle(x: float, y: float, obstacles: tuple[ObstacleConfig, ...]) -> int | None:
    for i, o in enumerate(obstacles):
        if math.hypot(x - o.x_m, y - o.y_m) <= o.radius_m:
            return i
    return None


# ---------------------------------------------------------------- scenario files (`usvlink sim`)

@dataclass(frozen=True)
class PaperReadingsConfig:
    """How to read the paper where it is ambiguous or wrong (shared/paper/ERRATA.md).
    The defaults are the readings that reproduce the paper; the alternatives
    are the literal text, kept so that its failure can be shown."""

    cap: Literal["when-repelled", "literal"] = checked(
        "when-repelled", doc="ERRATA 1: cap the attraction only while repelled; literal caps it always")
    heading: Literal["atan2", "arctan"] = checked("atan2", doc="ERRATA 4: quadrant-correct heading")
    turn_limit: Literal["wrapped", "literal"] = checked(
        "wrapped", doc="ERRATA 5: signed, wrapped turn limit; literal always turns +omega_m")
    slot_bearing: Literal["astern", "literal"] = checked(
        "astern", doc="ERRATA 7: bearing theta + alpha - 90 deg; literal theta + alpha")
    obstacle_distance: Literal["edge", "centre"] = checked(
        "edge", doc="ERRATA 9: distance to the obstacle's edge; centre measures from its centre")
    repelled_by: Literal["obstacles", "obstacles-and-boats"] = checked(
        "obstacles", doc="ERRATA 10: what makes a follower 'repelled' (switches its reference to the goal)")
    follower_update: Literal["simultaneous", "sequential"] = checked(
        "simultaneous", doc="ERRATA 12: followers update from each other's previous positions")
    speed: Literal["per-dt", "literal"] = checked("per-dt", doc="ERRATA 15: v = min(v_m, d/dt); literal min(v_m, d)")
    slot_reached_m: float = checked(0.01, check=positive, doc="ERRATA 13: a follower is in its slot within this")


@dataclass(frozen=True)
class SafetyConfig:
    """`planner: safe` only: the production planner's margins, ranges and stall handling.
    Every distance the safe planner uses is measured between hull rectangles
    (boat.length_m x boat.width_m) and obstacle edges, plus these margins."""

    margin_m: float = checked(0.3, check=non_negative,
                              doc="clearance the planner keeps from obstacles and other hulls (soft, by repulsion)")
    hard_margin_m: float = checked(0.05, check=non_negative,
                                   doc="clearance the last-line filter never lets a swept hull go below")
    influence_m: Optional[float] = checked(None, check=positive,
                                           doc="repulsion range beyond the margin; null: derived from speed, turn rate and stopping distance")
    full_speed_heading_error_deg: float = checked(20.0, check=in_range(0, 180),
                                                  doc="above this heading error the speed falls off (no orbiting)")
    stop_heading_error_deg: float = checked(90.0, check=in_range(1, 180),
                                            doc="at or above this heading error a boat turns on the spot")
    prediction_horizon_s: float = checked(120.0, check=non_negative,
                                          doc="moving obstacles repel from where they will be within this time")
    stall_window_s: float = checked(60.0, check=positive,
                                    doc="the leader must gain progress_m towards the goal within this time")
    stall_progress_m: float = checked(1.0, check=positive, doc="progress expected per stall window")
    escape: Literal["subgoal", "none"] = checked(
        "subgoal", doc="local-minimum escape: sub-goals from a coarse grid path search, or none (report stalled)")
    grid_cell_m: float = checked(0.5, check=positive, doc="cell size of the escape path search")
    give_up_s: float = checked(600.0, check=positive,
                               doc="stalled (with reason) when no progress for this long despite escaping")
    safety_filter: bool = checked(True, doc="the last-line filter; off only to measure what it does")
    brake_decel_mps2: Optional[float] = checked(
        None, check=positive,
        doc="a real boat's braking deceleration: the filter keeps each boat's run-out v^2/2a clear too; "
            "null: the kinematic model, in which boats stop at once (as in the paper)")


@dataclass(frozen=True)
class ScenarioConfig:
    """A kinematic experiment: `usvlink sim` and the campaign generator write and read these."""

    goal: PointConfig = checked()
    limits: LimitsConfig = checked()
    name: str = checked("", doc="free text shown in reports")
    planner: Literal["paper", "safe"] = checked("safe", doc="the production planner (default), or the paper's method as published")
    dt_s: float = checked(1.0, check=positive, doc="one iteration, seconds")
    formation: FormationConfig = checked(default_factory=lambda: FormationConfig(shape="paper-triangle"))
    gains: GainsConfig = checked(default_factory=GainsConfig)
    boat: BoatConfig = checked(default_factory=BoatConfig)
    start: PoseConfig = checked(default_factory=PoseConfig, doc="the leader's start; followers start in their slots")
    obstacles: tuple[ObstacleConfig, ...] = checked(())
    max_iterations: int = checked(3000, check=positive)
    readings: PaperReadingsConfig = checked(default_factory=PaperReadingsConfig)
    safety: SafetyConfig = checked(default_factory=SafetyConfig, doc="planner: safe only")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        i = _inside_any_obstacle(self.goal.x_m, self.goal.y_m, self.obstacles)
        if i is not None:
            raise ConfigError(f"{p}goal", f"lies inside obstacles[{i}]")
        i = _inside_any_obstacle(self.start.x_m, self.start.y_m, self.obstacles)
        if i is not None:
            raise ConfigError(f"{p}start", f"lies inside obstacles[{i}]")


def load_scenario(path: str | Path) -> ScenarioConfig:
    return load_file(ScenarioConfig, path)


# ---------------------------------------------------------------- fleet files (`usvlink fleet`, `usvlink emulate`)

def _vessel_id(v: str) -> str | None:
    import re

    return None if re.fullmatch(r"[A-Za-z0-9_-]{1,32}", v) else "must be 1-32 letters, digits, '_' or '-'"


@dataclass(frozen=True)
class GeoPointConfig:
    """A point given either in local metres (x_m east, y_m north) or as lat/lon degrees."""

    x_m: Optional[float] = checked(None)
    y_m: Optional[float] = checked(None)
    lat_deg: Optional[float] = checked(None, check=in_range(-90, 90))
    lon_deg: Optional[float] = checked(None, check=in_range(-180, 180))

    def _validate(self, path: str) -> None:
        local = self.x_m is not None or self.y_m is not None
        geo = self.lat_deg is not None or self.lon_deg is not None
        if local == geo:
            raise ConfigError(path, "give either x_m and y_m, or lat_deg and lon_deg")
        if local and (self.x_m is None or self.y_m is None):
            raise ConfigError(path, "give both x_m and y_m")
        if geo and (self.lat_deg is None or self.lon_deg is None):
            raise ConfigError(path, "give both lat_deg and lon_deg")


@dataclass(frozen=True)
class GeoObstacleConfig(GeoPointConfig):
    radius_m: float = checked(1.0, check=positive)


@dataclass(frozen=True)
class OriginConfig:
    lat_deg: float = checked(check=in_range(-90, 90))
    lon_deg: float = checked(check=in_range(-180, 180))


@dataclass(frozen=True)
class VesselConfig:
    id: str = checked(check=_vessel_id, doc="name used in logs and on the Zenoh bus")
    link: str = checked(doc="pymavlink URL: udpout:127.0.0.1:14551, udpin:0.0.0.0:14550, tcp:HOST:PORT, /dev/ttyUSB0,57600")
    sysid: int = checked(check=in_range(1, 254), doc="the autopilot's MAVLink system id")
    start: Optional[PoseConfig] = checked(None, doc="emulator only: start pose in the local frame (default: a column astern of the origin, see README)")

    def _validate(self, path: str) -> None:
        from usvlink.mavlink.wire import parse_link_url

        try:
            parse_link_url(self.link)
        except ValueError as e:
            raise ConfigError(f"{path}.link" if path else "link", str(e)) from None


@dataclass(frozen=True)
class MissionConfig:
    goal: Optional[GeoPointConfig] = checked(None)
    waypoints: Optional[tuple[GeoPointConfig, ...]] = checked(None, check=non_empty)
    arrival_radius_m: float = checked(2.0, check=positive, doc="the leader has reached a waypoint within this")
    station_keeping: Literal["position", "loiter", "hold"] = checked(
        "position", doc="at the goal: position targets at each slot, LOITER, or HOLD")

    def _validate(self, path: str) -> None:
        if (self.goal is None) == (self.waypoints is None):
            raise ConfigError(path or "mission", "give exactly one of 'goal' or 'waypoints'")


@dataclass(frozen=True)
class MavlinkConfig:
    sysid: int = checked(255, check=in_range(1, 255), doc="the service's own system id (the boats' SYSID_MYGCS)")
    compid: int = checked(191, check=in_range(1, 255), doc="the service's component id (190 or 191)")
    signing_key_file: Optional[str] = checked(None, doc="file holding the 32-byte key (raw, or 64 hex digits)")
    heartbeat_hz: float = checked(1.0, check=positive)
    telemetry_timeout_s: float = checked(1.5, check=positive, doc="older telemetry is stale (vehicle clock)")
    command_timeout_s: float = checked(1.0, check=positive, doc="wait this long for a COMMAND_ACK")
    command_retries: int = checked(3, check=in_range(0, 20))


@dataclass(frozen=True)
class SteeringConfig:
    """How the boats' autopilots steer to a heading: the service leads their heading controller so that
    a boat turning on the spot turns as fast as the planner plans (usvlink/steering.py)."""

    atc_str_ang_p: Optional[float] = checked(
        2.5, check=positive, doc="the boats' ATC_STR_ANG_P (turn rate per heading error, 1/s; ArduRover's "
                                 "default 2.5); null: targets are the planned headings, not led")


@dataclass(frozen=True)
class StartupConfig:
    arm: bool = checked(True, doc="arm each vessel (normal arm, retried until the EKF is ready)")
    force_arm: bool = checked(False, doc="force the arm (21196) — only when the operator says so")
    wait_timeout_s: float = checked(120.0, check=positive, doc="give up start-up after this long")


@dataclass(frozen=True)
class ZenohConfig:
    """The fleet bus (usvlink/bus/session.py). Endpoints are Zenoh locators, e.g. tcp/127.0.0.1:7447."""

    enabled: bool = checked(True)
    mode: Literal["peer", "client", "router"] = checked(
        "peer", doc="peer: mesh with other peers; client: through a router; router: relay for others")
    listen: tuple[str, ...] = checked(("tcp/127.0.0.1:0",), doc="always explicit: the peer default is every interface")
    connect: tuple[str, ...] = checked((), doc="peers or routers to connect to (retried until they appear)")
    multicast_scouting: bool = checked(False, doc="find peers by UDP multicast; off: only listen/connect")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        for name in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, name)):
                if not re.fullmatch(r"[a-z0-9]+/[^/\s]+", ep):
                    raise ConfigError(f"{p}{name}[{i}]", f"expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447, got {ep!r}")
        if self.mode != "client" and not self.listen:
            raise ConfigError(f"{p}listen", f"must not be empty in {self.mode} mode (give tcp/127.0.0.1:0 for any port)")
        if self.mode == "client" and not self.connect and not self.multicast_scouting:
            raise ConfigError(f"{p}connect", "a client needs a router to connect to (or multicast_scouting: true)")


@dataclass(frozen=True)
class MotionConfig:
    """`usvlink emulate`: the surface-vessel model of each emulated boat."""

    max_speed_mps: float = checked(3.0, check=positive, doc="hull speed limit through the water")
    accel_mps2: float = checked(1.0, check=positive, doc="surge acceleration")
    decel_mps2: float = checked(1.5, check=positive, doc="surge deceleration (throttle off / reverse)")
    max_turn_rate_dps: float = checked(60.0, check=positive, doc="turn-rate limit")
    yaw_time_constant_s: float = checked(0.4, check=positive, doc="first-order lag of the yaw rate")
    heading_gain: float = checked(2.5, check=positive, doc="turn rate demanded per radian of heading error, 1/s "
                                                          "(as ATC_STR_ANG_P; ArduRover's default is 2.0)")


@dataclass(frozen=True)
class DriftConfig:
    """`usvlink emulate`: water current and wind that push every boat."""

    current_east_mps: float = checked(0.0)
    current_north_mps: float = checked(0.0)
    wind_east_mps: float = checked(0.0)
    wind_north_mps: float = checked(0.0)
    windage: float = checked(0.03, check=in_range(0.0, 1.0), doc="drift speed per wind speed")


@dataclass(frozen=True)
class FaultConfig:
    """`usvlink emulate`: one scheduled fault (times in sim seconds after start)."""

    kind: Literal["link-drop", "packet-loss", "latency", "gps-jump", "dead-autopilot", "takeover", "rc-loss",
                  "battery-low", "ekf-fail"] = checked()
    at_s: float = checked(0.0, check=non_negative, doc="when it starts")
    duration_s: Optional[float] = checked(None, check=positive, doc="how long; null: until the end")
    vessels: tuple[str, ...] = checked((), doc="vessel ids it hits; empty: every boat")
    probability: float = checked(0.5, check=in_range(0.0, 1.0), doc="packet-loss: chance each packet is lost")
    latency_s: float = checked(0.2, check=non_negative, doc="latency: extra delay each way (sim seconds)")
    north_m: float = checked(0.0, doc="gps-jump: reported position offset north")
    east_m: float = checked(0.0, doc="gps-jump: reported position offset east")
    mode: Literal["MANUAL", "HOLD"] = checked("HOLD", doc="takeover: the mode the operator switches to")
    voltage_v: float = checked(10.0, check=non_negative, doc="battery-low: what the battery monitor reads meanwhile")
    variance: float = checked(1.0, check=non_negative, doc="ekf-fail: the EKF's compass, velocity and position variances meanwhile (bad at or over FS_EKF_THRESH, 0.8 by default)")


@dataclass(frozen=True)
class EmulatorConfig:
    """`usvlink emulate` only: how the bundled boats behave. Times are sim seconds."""

    speedup: float = checked(1.0, check=positive, doc="sim seconds per wall second")
    boot_delay_s: float = checked(0.5, check=non_negative, doc="first HEARTBEAT after this long")
    boot_spread_s: float = checked(0.25, check=non_negative, doc="each boat boots up to this much before boot_delay_s (its own seeded share, on a tick of its main loop), as boats powered up together do not start in step")
    gps_fix_delay_s: float = checked(2.0, check=non_negative, doc="no GPS fix (lat = lon = 0) for this long after boot")
    ekf_origin_delay_s: float = checked(1.0, check=non_negative, doc="EKF origin (and home) set this long after the fix; a normal arm waits for it")
    model: Literal["kinematic", "rudder", "skid"] = checked(
        "kinematic", doc="boat physics (sim/physics/): kinematic turns on the spot and follows `motion` (the default); "
                         "rudder is SITL's motorboat, skid SITL's motorboat-skid, under ArduRover's controllers")
    weather: Literal["calm", "stock"] = checked(
        "calm", doc="rudder and skid only: stock is SITL's motorboat.parm weather (3 m/s wind from 180 deg, which "
                    "does not push SITL's motor boat, and waves, which roll and pitch it); calm: none")
    startup_timing: Literal["fast", "sitl"] = checked(
        "fast", doc="fast: the *_delay_s fields below; sitl: ArduRover SITL's measured start-up instead (lat/lon "
                    "at 10 s, arm accepted at 23 s, GUIDED refused while armed until the EKF uses GPS at 42 s)")
    motion: MotionConfig = checked(default_factory=MotionConfig, doc="kinematic model only")
    drift: DriftConfig = checked(default_factory=DriftConfig, doc="kinematic model only")
    gps_noise_m: float = checked(0.0, check=non_negative, doc="std dev of the reported position noise")
    seed: int = checked(0, doc="random seed for noise and packet loss")
    params: Any = checked(None, doc="parameter overrides for every boat, e.g. {WP_SPEED: 1.5, FS_GCS_ENABLE: 1}")
    outputs: tuple[str, ...] = checked((), doc="fixed outputs every boat also sends to, e.g. udpout:127.0.0.1:14550")
    signing_key_file: Optional[str] = checked(None, doc="32-byte key (raw or 64 hex digits); null: mavlink.signing_key_file")
    signing: bool = checked(True, doc="false: start unsigned even if a key file is set (SETUP_SIGNING still works)")
    contact_check_hz: float = checked(20.0, check=positive, doc="hull contact checks per sim second")
    faults: tuple[FaultConfig, ...] = checked(())

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        if self.weather != "calm" and self.model == "kinematic":
            raise ConfigError(f"{p}weather", f"{self.weather!r} needs model rudder or skid (the kinematic boat drifts "
                                            "by `drift` instead)")
        if self.params is not None:
            if not isinstance(self.params, dict):
                raise ConfigError(f"{p}params", "expected a mapping of parameter name to number")
            for k, v in self.params.items():
                if not isinstance(k, str):
                    raise ConfigError(f"{p}params", f"parameter names are strings, got {k!r}")
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                    raise ConfigError(f"{p}params.{k}", f"expected a number, got {v!r}")
        for i, url in enumerate(self.outputs):
            try:
                fixed_output_address(url)
            except ValueError as e:
                raise ConfigError(f"{p}outputs[{i}]", str(e)) from None


def fixed_output_address(url: str):
    """An emulator's fixed output (udpout:HOST:PORT) as a LinkAddress; ValueError otherwise."""
    from usvlink.mavlink.wire import parse_link_url

    a = parse_link_url(url)
    if a.kind != "udpout":
        raise ValueError("fixed outputs are udpout:HOST:PORT")
    return a


@dataclass(frozen=True)
class FleetConfig:
    fleet: str = checked(check=_vessel_id, doc="fleet name, the Zenoh key prefix usvlink/<fleet>/")
    vessels: tuple[VesselConfig, ...] = checked(check=non_empty, doc="leader first")
    mission: MissionConfig = checked()
    limits: LimitsConfig = checked()
    origin: Optional[OriginConfig] = checked(None, doc="local frame origin; null: the leader's first fix")
    control_rate_hz: float = checked(10.0, check=in_range(0.5, 50))
    planner: Literal["paper", "safe"] = checked("safe")
    formation: FormationConfig = checked(default_factory=lambda: FormationConfig(shape="wedge"))
    gains: GainsConfig = checked(default_factory=GainsConfig)
    boat: BoatConfig = checked(default_factory=BoatConfig)
    obstacles: tuple[GeoObstacleConfig, ...] = checked(())
    mavlink: MavlinkConfig = checked(default_factory=MavlinkConfig)
    startup: StartupConfig = checked(default_factory=StartupConfig)
    steering: SteeringConfig = checked(default_factory=SteeringConfig)
    zenoh: ZenohConfig = checked(default_factory=ZenohConfig)
    emulator: EmulatorConfig = checked(default_factory=EmulatorConfig)
    safety: SafetyConfig = checked(default_factory=SafetyConfig, doc="planner: safe only")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        seen_ids: dict[str, int] = {}
        seen_sysids: dict[int, int] = {}
        for i, v in enumerate(self.vessels):
            if v.id in seen_ids:
                raise ConfigError(f"{p}vessels[{i}].id", f"duplicates vessels[{seen_ids[v.id]}].id {v.id!r}")
            if v.sysid in seen_sysids:
                raise ConfigError(f"{p}vessels[{i}].sysid", f"duplicates vessels[{seen_sysids[v.sysid]}].sysid {v.sysid}")
            if v.sysid == self.mavlink.sysid:
                raise ConfigError(f"{p}vessels[{i}].sysid", f"equals the service's own mavlink.sysid {v.sysid}")
            seen_ids[v.id] = i
            seen_sysids[v.sysid] = i


def load_fleet(path: str | Path) -> FleetConfig:
    return load_file(FleetConfig, path)
