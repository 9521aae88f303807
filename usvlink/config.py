"""YAML -> frozen dataclasses, with every error naming its field path.

One loader serves every file usvlink reads (scenario files for `usvlink sim`
and `usvlink campaign`, fleet files for `usvlink fleet` and `usvlink emulate`).
Each schema is a frozen dataclass whose fields carry their type hints; a field
may add a check in its metadata (``check=above(0, 20)``, a :class:`Range`) and a class may add
cross-field checks in ``_validate(self, path)``. A failure raises
:class:`ConfigError` with the dotted path (``obstacles[2].radius_m``) and the
problem; the CLI prints it and exits with status 2.
"""
from __future__ import annotations

import dataclasses
import math
import os
import re
import stat
import sys
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Optional, Union

import numpy as np
import yaml


class ConfigError(ValueError):
    """A config value is wrong. ``path`` is the dotted field path."""

    def __init__(self, path: str, problem: str, source: str | None = None):
        self.path = path or "<root>"
        self.problem = problem
        self.source = source
        if source and not path:     # about the file itself: "FILE: is a directory, not a config file"
            super().__init__(f"{source}: {problem}")
        else:
            super().__init__(f"{source + ': ' if source else ''}{self.path}: {problem}")


# ---------------------------------------------------------------- checks

Check = Callable[[Any], Optional[str]]


def _num(x: float) -> str:
    """A number for an error line: whole numbers as integers, others as %g, a huge integer by its size."""
    if isinstance(x, int) and x.bit_length() > 1000:       # beyond a float: format() would overflow
        return _big_int(x)
    if float(x).is_integer() and abs(x) < 1e15:
        return str(int(x))
    return format(x, "g")


def _big_int(x: int) -> str:
    return f"an integer of {len(str(abs(x))) if x.bit_length() < 10_000 else 'thousands of'} digits"


@dataclass(frozen=True)
class Range:
    """A number's physical range, the check every int and float field carries (tests/test_config_ranges.py).

    Far beyond any boat, harbour or radio, a value is a typo or an attack (1e300 m/s,
    heartbeat_hz: 1e9), never a setting: these bounds say where that starts."""

    lo: float
    hi: float
    lo_open: bool = False

    def __call__(self, v: Any) -> str | None:
        if (v > self.lo if self.lo_open else v >= self.lo) and v <= self.hi:
            return None
        if self.lo_open:
            return f"must be > {_num(self.lo)} and <= {_num(self.hi)}, got {_num(v)}"
        return f"must be between {_num(self.lo)} and {_num(self.hi)}, got {_num(v)}"

    def __str__(self) -> str:
        return f"{'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}]"


def in_range(lo: float, hi: float) -> Range:
    """lo <= v <= hi."""
    return Range(lo, hi)


def above(lo: float, hi: float) -> Range:
    """lo < v <= hi (a speed, a length, a rate: more than nothing, at most hi)."""
    return Range(lo, hi, lo_open=True)


def entries(lo: int, hi: int) -> Check:
    """A list of lo..hi entries: the geometry checks and the planner are sized for what a fleet or a
    scenario holds, not for the 30,000 obstacles a 1 MiB file could list."""
    def check(v: Any) -> str | None:
        if lo <= len(v) <= hi:
            return None
        return "must not be empty" if not v else f"must have at most {hi} entries, got {len(v)}"

    return check


# Physical ranges shared by many fields (SI units; one place to widen them).
SPEED_MPS = above(0, 20)            # a boat through the water: 20 m/s is ~39 kn
TURN_RATE_DPS = above(0, 360)       # a full turn a second
ACCEL_MPS2 = above(0, 20)           # ~2 g
LOCAL_M = in_range(-100_000, 100_000)   # the flat local frame is for a harbour or a bay, not an ocean
HEADING_DEG = in_range(-360, 360)
BEARING_DEG = in_range(-360, 360)
LENGTH_M = above(0, 1000)           # spacings, distances, influence ranges
RADIUS_M = above(0, 1000)           # an obstacle, an arrival circle
HULL_M = above(0, 100)
MARGIN_M = in_range(0, 100)
DRIFT_MPS = in_range(-10, 10)       # water current, obstacle velocity
WIND_MPS = in_range(-60, 60)
TIMEOUT_S = above(0, 3600)
SIM_TIME_S = in_range(0, 1_000_000)  # ~11.6 days of sim time
GAIN = above(0, 1000)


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


def _short(value: Any, limit: int = 60) -> str:
    """repr(value), cut short (reprlib: a few items, a few levels deep): an error line stays one short
    line for a 1 MiB string and costs no time for a nest of aliases that would repr to gigabytes."""
    import reprlib

    if isinstance(value, int) and value.bit_length() > 200:
        return _big_int(value)
    r = reprlib.Repr()
    r.maxlevel, r.maxstring, r.maxother = 3, limit, limit
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = r.maxfrozenset = r.maxdeque = r.maxarray = 4
    r.maxlong = 40
    text = r.repr(value)
    return text if len(text) <= 2 * limit else text[:2 * limit] + "..."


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
        raise ConfigError(path, f"expected {_type_name(tp)}, got {_short(value)}")
    if origin is Literal:
        allowed = typing.get_args(tp)
        if value not in allowed:
            raise ConfigError(path, f"must be one of {', '.join(repr(a) for a in allowed)}, got {_short(value)}")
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
            raise ConfigError(path, f"expected true or false, got {_short(value)}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, f"expected an integer, got {_short(value)}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, f"expected a number, got {_short(value)}")
        try:
            x = float(value)
        except OverflowError:       # an integer literal of hundreds of digits
            raise ConfigError(path, f"must be finite, got {_big_int(value)}") from None
        if not math.isfinite(x):
            raise ConfigError(path, f"must be finite, got {value!r}")
        return x
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(path, f"expected a string, got {_short(value)}")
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
            raise ConfigError(f"{prefix}{_key_name(key)}", f"unknown key (known keys: {known})")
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


MAX_CONFIG_BYTES = 1 << 20
"""A config file is read up to this size (1 MiB); a longer one is refused, not truncated."""


def read_regular_file(path: str | Path, limit: int) -> bytes:
    """The bytes of a regular file of at most ``limit`` bytes, for files a user names (configs, key files).

    The file type is checked (fstat) before anything is read, and the read is capped, so a device
    (/dev/zero, /dev/urandom) can neither hang the reader nor fill its memory; opened O_NONBLOCK, so
    a FIFO does not wait for a writer. Raises OSError when it cannot be opened or read, ValueError
    (a one-line reason) for a directory, a device, FIFO or socket, or a file over ``limit``."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise ValueError("is a directory, not a file")
        if not stat.S_ISREG(st.st_mode):
            raise ValueError("is not a regular file (a device, FIFO or socket)")
        if st.st_size > limit:
            raise ValueError(f"is {st.st_size} bytes, more than {limit}")
        chunks, size = [], 0
        while size <= limit:        # the size can change after fstat (a growing file, /proc)
            chunk = os.read(fd, limit + 1 - size)
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    finally:
        os.close(fd)
    if size > limit:
        raise ValueError(f"is larger than {limit} bytes")
    return b"".join(chunks)


def read_config_text(path: str | Path) -> str:
    """The text of a config file: a regular file of at most 1 MiB of UTF-8 (an optional BOM).

    Anything else (missing, a directory, a device such as /dev/zero or /dev/urandom,
    a FIFO, binary data, UTF-16 or Latin-1 text) is a one-line ConfigError naming the
    file (read_regular_file: typed before reading, read with a cap)."""
    p = Path(path)

    def fail(problem: str) -> ConfigError:
        return ConfigError("", problem, source=str(p))

    try:
        data = read_regular_file(p, MAX_CONFIG_BYTES)
    except OSError as e:
        raise fail(f"cannot read file: {e.strerror}") from None
    except ValueError as e:
        raise fail(f"{e}; a config file is a YAML file of at most 1 MiB") from None
    if data.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise fail("is UTF-16 text; save it as UTF-8")
    nul = data.find(b"\x00")
    if nul >= 0:
        raise fail(f"is not text (a NUL byte at offset {nul}: binary data or UTF-16); give a UTF-8 YAML file")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[:e.start].count(b"\n") + 1
        raise fail(f"is not UTF-8 text (byte 0x{data[e.start]:02x} on line {line}: binary data, or "
                   f"Latin-1 or another encoding); save it as UTF-8") from None
    return text[1:] if text.startswith("\ufeff") else text


class _ConfigLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses duplicate keys (PyYAML lets the last one win silently) and reads
    exponents as YAML 1.2 does: PyYAML (YAML 1.1) takes 1e9 and 1.0e9 for text, only 1.0e+9 for a number."""


_ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+.0123456789"))


def _key_name(key: Any) -> str:
    """A mapping key as it goes into a field path: as written when it is a short printable string."""
    if isinstance(key, str) and key.isprintable() and 0 < len(key) <= 60:
        return key
    return _short(key)


def _key_text(node: yaml.Node) -> str:
    return _key_name(node.value) if isinstance(node, yaml.ScalarNode) else "?"


def _check_duplicate_keys(node: yaml.Node, path: str, seen: set[int]) -> None:
    """A duplicate key anywhere in the document is a ConfigError naming its path (``vessels[1].sysid``)."""
    if id(node) in seen:        # an alias: its node was checked where it was defined (no exponential walk)
        return
    seen.add(id(node))
    if isinstance(node, yaml.MappingNode):
        first: dict[str, yaml.Node] = {}
        for key, value in node.value:
            if key.tag == "tag:yaml.org,2002:merge":        # "<<: *base": later keys override by design
                _check_duplicate_keys(value, path, seen)
                continue
            name = _key_text(key)
            kpath = f"{path}.{name}" if path else name
            if name in first and isinstance(key, yaml.ScalarNode):
                a, b = first[name].start_mark, key.start_mark
                raise ConfigError(kpath, f"duplicate key (line {a.line + 1}, column {a.column + 1} and "
                                         f"line {b.line + 1}, column {b.column + 1}); give each key once")
            first[name] = key
            _check_duplicate_keys(value, kpath, seen)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_duplicate_keys(item, f"{path}[{i}]", seen)


def parse_yaml(text: str) -> Any:
    """YAML text -> plain data (safe types only); duplicate keys and syntax errors are ConfigErrors."""
    loader = _ConfigLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_duplicate_keys(node, "", set())
        return loader.construct_document(node)
    except ConfigError:
        raise
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise ConfigError("", f"invalid YAML{where}: {getattr(e, 'problem', None) or e}") from None
    except RecursionError:
        raise ConfigError("", "invalid YAML: nested too deeply") from None
    except (ValueError, TypeError, OverflowError) as e:  # a value PyYAML cannot build: 2001-13-45, 5000 digits
        raise ConfigError("", f"invalid YAML: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    finally:
        loader.dispose()


def read_yaml(path: str | Path) -> Any:
    """Read a YAML config file (read_config_text, parse_yaml); every problem is a ConfigError naming the file."""
    text = read_config_text(path)
    try:
        return parse_yaml(text)
    except ConfigError as e:
        raise ConfigError("" if e.path == "<root>" else e.path, e.problem, source=str(path)) from None


def load_file(cls: type, path: str | Path) -> Any:
    """Read and validate a YAML file as ``cls``; errors carry the file name."""
    data = read_yaml(path)
    try:
        return load_dataclass(cls, data)
    except ConfigError as e:
        raise ConfigError("" if e.path == "<root>" else e.path, e.problem, source=str(path)) from None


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

    bearing_deg: float = checked(check=BEARING_DEG, doc="azimuth alpha_i in the leader's body frame")
    distance_m: float = checked(check=LENGTH_M, doc="distance l_i from the leader")


@dataclass(frozen=True)
class FormationConfig:
    """Either a named shape or explicit slots, not both."""

    shape: Optional[Literal["paper-triangle", "line-abreast", "column", "wedge", "diamond"]] = checked(
        None, doc="a named shape; any N except paper-triangle (six boats)")
    spacing_m: float = checked(3.0, check=LENGTH_M, doc="distance between neighbours in a named shape")
    boats: Optional[int] = checked(None, check=in_range(1, 1000), doc="number of boats for a named shape (leader included)")
    slots: Optional[tuple[SlotConfig, ...]] = checked(None, check=entries(1, 999), doc="explicit follower slots")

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

    leader_speed_mps: float = checked(check=SPEED_MPS, doc="formation speed v_f")
    follower_max_speed_mps: float = checked(check=SPEED_MPS, doc="follower speed cap v_m")
    max_turn_rate_dps: float = checked(check=TURN_RATE_DPS, doc="turn-rate limit omega_m, deg/s")


@dataclass(frozen=True)
class GainsConfig:
    goal: float = checked(5.0, check=GAIN, doc="goal attractive gain k_att")
    slot: float = checked(5.0, check=GAIN, doc="ideal-position attractive gain")
    repulsive: float = checked(5.0, check=GAIN, doc="repulsive gain k_rep")
    influence_m: float = checked(1.0, check=LENGTH_M, doc="limit distance rho_0")
    cap_weight: float = checked(1.0, check=above(0, 100), doc="attractive-force weighting a (Eq 8, 17)")


HOLD_RADIUS_RUDDER_M = 2.0
HOLD_RADIUS_SKID_M = 1.5


@dataclass(frozen=True)
class BoatConfig:
    """The hull and how the boat steers, as the planner models it (usvlink/planner/safe.py)."""

    length_m: float = checked(1.0, check=HULL_M, doc="hull length, along the heading")
    width_m: float = checked(0.8, check=HULL_M, doc="hull width (beam)")
    steering: Literal["skid", "rudder"] = checked(
        "skid", doc="skid: two thrusters, turns on the spot (the paper's model; SITL motorboat-skid); "
                    "rudder: no yaw rate without way on (ArduRover's default boat, SITL motorboat)")
    turn_radius_m: float = checked(0.9, check=above(0, 100),
                                   doc="rudder: the smallest turning radius under way (ArduRover TURN_RADIUS; "
                                       "SITL motorboat: 0.9 m)")
    steerage_speed_mps: float = checked(0.5, check=SPEED_MPS,
                                        doc="rudder: the least speed a boat that must turn keeps, so that it can")
    guid_timeout_s: float = checked(3.0, check=above(0, 60),
                                    doc="a guided velocity or heading target is driven on this long after it arrived "
                                        "(ArduRover: 3 s, fixed in mode_guided.cpp, not a parameter as Copter's "
                                        "GUID_TIMEOUT is); a lost vessel may have driven that far")

    hold_radius_m: Optional[float] = checked(
        None, check=above(0, 100),
        doc="how far a boat held at its station wanders from it; stations at the goal keep such discs "
            "apart and off obstacles. Unset: by steering kind, 2.0 m for rudder (held on its stopping point along "
            "its axis: SITL's motorboat 1.3-1.5 m from where the hold began in 40 s, mostly sideways), 1.5 m "
            "for skid (held by a position target at its station: SITL 1.1-1.4 m)")

    @property
    def hold_wander_m(self) -> float:
        """The hold radius in force (hold_radius_m, or its steering kind's default)."""
        if self.hold_radius_m is not None:
            return self.hold_radius_m
        return HOLD_RADIUS_RUDDER_M if self.steering == "rudder" else HOLD_RADIUS_SKID_M


@dataclass(frozen=True)
class PositionCheckConfig:
    """Every position report is checked against the vessel's previous one and these limits
    (usvlink/position_check.py); one they cannot explain is a jump: the vessel is held, an obstacle
    at both places, until its reports are consistent again."""

    max_speed_mps: float = checked(5.0, check=SPEED_MPS, doc="the fastest a boat can go over ground, current included")
    max_accel_mps2: float = checked(3.0, check=ACCEL_MPS2, doc="the largest change of velocity a second")
    max_turn_rate_dps: float = checked(120.0, check=TURN_RATE_DPS, doc="the fastest a boat under way turns its course")
    noise_m: float = checked(1.5, check=in_range(0, 100), doc="position noise allowed on every report")
    noise_mps: float = checked(0.5, check=in_range(0, 20), doc="velocity noise allowed on every report")
    settle_s: float = checked(10.0, check=above(0, 3600),
                              doc="after a jump, reports consistent this long (vessel seconds) are taken as they are")


@dataclass(frozen=True)
class PoseConfig:
    x_m: float = checked(0.0, check=LOCAL_M, doc="east of the local origin")
    y_m: float = checked(0.0, check=LOCAL_M, doc="north of the local origin")
    heading_deg: float = checked(0.0, check=HEADING_DEG, doc="counter-clockwise from east (+x)")


@dataclass(frozen=True)
class PointConfig:
    x_m: float = checked(check=LOCAL_M, doc="east of the local origin")
    y_m: float = checked(check=LOCAL_M, doc="north of the local origin")


@dataclass(frozen=True)
class ObstacleConfig:
    x_m: float = checked(check=LOCAL_M, doc="centre, east of the local origin")
    y_m: float = checked(check=LOCAL_M, doc="centre, north of the local origin")
    radius_m: float = checked(check=RADIUS_M)
    vx_mps: float = checked(0.0, check=DRIFT_MPS, doc="velocity east, for a moving obstacle")
    vy_mps: float = checked(0.0, check=DRIFT_MPS, doc="velocity north, for a moving obstacle")


# ---------------------------------------------------------------- geometry checks (scenario and fleet files)

_WARNED: set[str] = set()


def warn(message: str) -> None:
    """A config warning: one line on stderr, once per process for each message."""
    if message not in _WARNED:
        _WARNED.add(message)
        print(f"usvlink: config warning: {message}", file=sys.stderr)


def _slot_name(k: int, formation: "FormationConfig") -> str:
    if k == 0:
        return "the leader"
    return f"slot {k} (formation.slots[{k - 1}])" if formation.slots is not None else f"slot {k}"


def formation_fit(formation: "FormationConfig", n_boats: int, boat: "BoatConfig", safety: "SafetyConfig",
                  reading: str = "astern") -> tuple[str | None, str | None]:
    """(error, warning) for a formation's hulls with every boat at its slot at the formation heading.

    An error when two hulls come closer than ``safety.hard_margin_m`` (the filter never lets them, so
    the followers could never settle, and hulls that overlap start in contact); a warning when they
    fit only closer than ``safety.margin_m`` (the soft margin's repulsion holds them off their slots).
    The paper planner has no margins of its own: the same rule keeps its hulls apart at the slots."""
    from usvlink.planner.formation import formation_offsets, tightest_slot_pair

    pair = tightest_slot_pair(formation_offsets(formation, n_boats, reading), boat.length_m, boat.width_m)
    if pair is None:
        return None, None
    c = pair.clearance_m
    what = (f"{_slot_name(pair.a, formation)} and {_slot_name(pair.b, formation)} are {pair.distance_m:.3g} m apart "
            f"centre to centre: with every boat at its slot at the formation heading their "
            f"{boat.length_m:g} x {boat.width_m:g} m hulls ")
    what += f"overlap by {-c:.3g} m" if c < 0 else f"are {c:.3g} m apart"
    if c < safety.hard_margin_m:
        return (what + f", less than safety.hard_margin_m ({safety.hard_margin_m:g} m); "
                       "spread the formation (spacing_m, or the slots' distance_m)"), None
    if c < safety.margin_m:
        return None, what + (f": the formation fits only without the soft margin (safety.margin_m "
                             f"{safety.margin_m:g} m), whose repulsion keeps the followers off their slots")
    return None, None


def check_formation_fits(formation: "FormationConfig", n_boats: int, boat: "BoatConfig", safety: "SafetyConfig",
                         path: str, reading: str = "astern") -> None:
    """formation_fit as a ConfigError on ``path`` (the error) or a warning on stderr, once."""
    error, warning = formation_fit(formation, n_boats, boat, safety, reading)
    if error:
        raise ConfigError(path, error)
    if warning:
        warn(f"{path}: {warning}")


def _goal_problem(x: float, y: float, centres: list, radii: list, boat: "BoatConfig",
                  safety: "SafetyConfig") -> int | None:
    """The first obstacle that leaves no heading at which the leader's hull at (x, y) clears it by the hard
    margin (closer to its edge than half the hull's width plus the margin), or None."""
    for i, ((cx, cy), r) in enumerate(zip(centres, radii)):
        if math.hypot(x - cx, y - cy) < r + 0.5 * boat.width_m + safety.hard_margin_m:
            return i
    return None


def _hulls_in_obstacles(poses: list, centres: list, radii: list, boat: "BoatConfig") -> tuple[int, int, float] | None:
    """(pose index, obstacle index, overlap m) of the deepest hull-obstacle overlap of hulls at poses
    [(x, y, heading_rad)], or None when every hull is clear."""
    if not poses or not centres:
        return None
    from usvlink.hull import hull_obstacle_clearance

    pos = [(x, y) for x, y, _ in poses]
    gaps = hull_obstacle_clearance(pos, [h for _, _, h in poses], boat.length_m, boat.width_m, centres, radii)
    k = int(gaps.argmin())
    i, j = divmod(k, gaps.shape[1])
    return (i, j, -float(gaps[i, j])) if gaps[i, j] < 0 else None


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
    slot_reached_m: float = checked(0.01, check=above(0, 100), doc="ERRATA 13: a follower is in its slot within this")


@dataclass(frozen=True)
class SafetyConfig:
    """`planner: safe` only: the production planner's margins, ranges and stall handling.
    Every distance the safe planner uses is measured between hull rectangles
    (boat.length_m x boat.width_m) and obstacle edges, plus these margins."""

    margin_m: float = checked(0.3, check=MARGIN_M,
                              doc="clearance the planner keeps from obstacles and other hulls (soft, by repulsion)")
    hard_margin_m: float = checked(0.05, check=MARGIN_M,
                                   doc="clearance the last-line filter never lets a swept hull go below")
    influence_m: Optional[float] = checked(None, check=LENGTH_M,
                                           doc="repulsion range beyond the margin; null: derived from speed, turn rate and stopping distance")
    full_speed_heading_error_deg: float = checked(20.0, check=in_range(0, 180),
                                                  doc="above this heading error the speed falls off (no orbiting)")
    stop_heading_error_deg: float = checked(90.0, check=in_range(1, 180),
                                            doc="at or above this heading error a boat turns on the spot")
    prediction_horizon_s: float = checked(120.0, check=in_range(0, 3600),
                                          doc="moving obstacles repel from where they will be within this time")
    stall_window_s: float = checked(60.0, check=above(0, 86_400),
                                    doc="the leader must gain progress_m towards the goal within this time")
    stall_progress_m: float = checked(1.0, check=LENGTH_M, doc="progress expected per stall window")
    escape: Literal["subgoal", "none"] = checked(
        "subgoal", doc="local-minimum escape: sub-goals from a coarse grid path search, or none (report stalled)")
    grid_cell_m: float = checked(0.5, check=in_range(0.05, 100), doc="cell size of the escape path search")
    give_up_s: float = checked(600.0, check=above(0, 86_400),
                               doc="stalled (with reason) when no progress for this long despite escaping")
    safety_filter: bool = checked(True, doc="the last-line filter; off only to measure what it does")
    brake_decel_mps2: Optional[float] = checked(
        None, check=ACCEL_MPS2,
        doc="a real boat's braking deceleration: the filter keeps each boat's run-out v^2/2a clear too; "
            "null: the kinematic model, in which boats stop at once (as in the paper)")
    formation_turn_rate_dps: Optional[float] = checked(
        None, check=TURN_RATE_DPS,
        doc="the formation's heading (and so its slots) turns at most this fast, deg/s; null: it is the "
            "leader's heading, as in the paper (Eq 13). About (v_m - v_f) / farthest slot keeps every slot "
            "within the followers' top speed in a turn")
    slot_time_constant_s: Optional[float] = checked(
        None, check=TIMEOUT_S,
        doc="followers in formation steer for their slot's own motion plus their error to it over this "
            "time (feed forward); null: Eq 25, to land on the slot within one step")


@dataclass(frozen=True)
class ScenarioConfig:
    """A kinematic experiment: `usvlink sim` and the campaign generator write and read these."""

    goal: PointConfig = checked()
    limits: LimitsConfig = checked()
    name: str = checked("", doc="free text shown in reports")
    planner: Literal["paper", "safe"] = checked("safe", doc="the production planner (default), or the paper's method as published")
    dt_s: float = checked(1.0, check=above(0, 60), doc="one iteration, seconds")
    formation: FormationConfig = checked(default_factory=lambda: FormationConfig(shape="paper-triangle"))
    gains: GainsConfig = checked(default_factory=GainsConfig)
    boat: BoatConfig = checked(default_factory=BoatConfig)
    start: PoseConfig = checked(default_factory=PoseConfig, doc="the leader's start; followers start in their slots")
    obstacles: tuple[ObstacleConfig, ...] = checked((), check=entries(0, 10_000))
    max_iterations: int = checked(3000, check=in_range(1, 1_000_000), doc="a run stops after this many steps")
    readings: PaperReadingsConfig = checked(default_factory=PaperReadingsConfig)
    safety: SafetyConfig = checked(default_factory=SafetyConfig, doc="planner: safe only")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        centres = [(o.x_m, o.y_m) for o in self.obstacles]
        radii = [o.radius_m for o in self.obstacles]
        i = _goal_problem(self.goal.x_m, self.goal.y_m, centres, radii, self.boat, self.safety)
        if i is not None:
            raise ConfigError(f"{p}goal", f"lies inside obstacles[{i}] (hull included: no heading puts the leader's "
                                          f"hull there clear of it by safety.hard_margin_m)")
        # followers start in their slots: the start layout is the formation, at the start heading
        check_formation_fits(self.formation, self.n_boats(), self.boat, self.safety, f"{p}formation",
                             self.readings.slot_bearing)
        hit = _hulls_in_obstacles(self.start_poses(), centres, radii, self.boat)
        if hit is not None:
            k, j, depth = hit
            who = "the leader's hull" if k == 0 else f"the hull of slot {k} (followers start in their slots)"
            raise ConfigError(f"{p}start", f"{who} lies inside obstacles[{j}] (overlap {depth:.3g} m)")

    def n_boats(self) -> int:
        """formation.boats, or len(slots) + 1, or 6 for the paper triangle."""
        f = self.formation
        if f.slots is not None:
            return len(f.slots) + 1
        return f.boats if f.boats is not None else 6

    def start_poses(self) -> list[tuple[float, float, float]]:
        """(x_m, y_m, heading_rad) of every boat at the start: the leader at ``start``, followers in their slots."""
        from usvlink.planner.formation import formation_offsets, world_slots

        h = math.radians(self.start.heading_deg)
        lead = (self.start.x_m, self.start.y_m)
        offsets = formation_offsets(self.formation, self.n_boats(), self.readings.slot_bearing)
        slots = world_slots(np.array(lead), h, offsets) if len(offsets) else []
        return [(*lead, h)] + [(float(x), float(y), h) for x, y in slots]


def load_scenario(path: str | Path) -> ScenarioConfig:
    return load_file(ScenarioConfig, path)


# ---------------------------------------------------------------- fleet files (`usvlink fleet`, `usvlink emulate`)

def _vessel_id(v: str) -> str | None:
    import re

    return None if re.fullmatch(r"[A-Za-z0-9_-]{1,32}", v) else "must be 1-32 letters, digits, '_' or '-'"


@dataclass(frozen=True)
class GeoPointConfig:
    """A point given either in local metres (x_m east, y_m north) or as lat/lon degrees."""

    x_m: Optional[float] = checked(None, check=LOCAL_M, doc="east of the local origin")
    y_m: Optional[float] = checked(None, check=LOCAL_M, doc="north of the local origin")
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
    radius_m: float = checked(1.0, check=RADIUS_M)


@dataclass(frozen=True)
class OriginConfig:
    lat_deg: float = checked(check=in_range(-90, 90))
    lon_deg: float = checked(check=in_range(-180, 180))


@dataclass(frozen=True)
class VesselConfig:
    id: str = checked(check=_vessel_id, doc="name used in logs and on the Zenoh bus")
    link: str = checked(doc="pymavlink URL: udpout:127.0.0.1:14551, udpin:0.0.0.0:14550, tcp:HOST:PORT, /dev/ttyUSB0,57600")
    sysid: int = checked(check=in_range(1, 254), doc="the autopilot's MAVLink system id")
    start: Optional[PoseConfig] = checked(None, doc="emulator only: start pose in the local frame (default: a column astern of the origin, see docs/emulator.md)")
    autopilot_address: Optional[str] = checked(
        None, doc="udpin links: the HOST:PORT the autopilot sends from, the only one heard and answered "
                  "(null: the first endpoint heard speaking as the vessel's autopilot)")

    def _validate(self, path: str) -> None:
        from usvlink.mavlink.wire import parse_link_url

        p = f"{path}." if path else ""
        try:
            kind = parse_link_url(self.link).kind
        except ValueError as e:
            raise ConfigError(f"{p}link", str(e)) from None
        if self.autopilot_address is not None:
            if kind != "udpin":
                raise ConfigError(f"{p}autopilot_address", f"only for udpin links (this one is {kind})")
            try:
                a = parse_link_url(f"udpout:{self.autopilot_address}")
            except ValueError as e:
                raise ConfigError(f"{p}autopilot_address", f"expected HOST:PORT: {e}") from None
            if a.host in ("0.0.0.0", ""):
                raise ConfigError(f"{p}autopilot_address", "must name one address, not 0.0.0.0")


@dataclass(frozen=True)
class MissionConfig:
    goal: Optional[GeoPointConfig] = checked(None)
    waypoints: Optional[tuple[GeoPointConfig, ...]] = checked(None, check=entries(1, 10_000))
    arrival_radius_m: float = checked(2.0, check=RADIUS_M, doc="the leader has reached a waypoint within this")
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
    heartbeat_hz: float = checked(1.0, check=in_range(0.2, 50), doc="heartbeats a second to each boat "
                                  "(at least 0.2 Hz: below it the boats' FS_GCS_TIMEOUT of 5 s trips)")
    telemetry_timeout_s: float = checked(1.5, check=above(0, 60), doc="older telemetry is stale (vehicle clock)")
    command_timeout_s: float = checked(1.0, check=above(0, 60), doc="wait this long for a COMMAND_ACK")
    command_retries: int = checked(3, check=in_range(0, 20))


@dataclass(frozen=True)
class SteeringConfig:
    """How the boats' autopilots steer to a heading: the service leads their heading controller so that
    a boat turning on the spot turns as fast as the planner plans (usvlink/steering.py)."""

    atc_str_ang_p: Optional[float] = checked(
        2.0, check=above(0, 20), doc="the boats' ATC_STR_ANG_P (turn rate per heading error, 1/s; ArduRover's "
                                 "default 2.0, AR_AttitudeControl); null: targets are the planned headings, not led")
    rudder_response_per_s: Optional[float] = checked(
        1.0, check=above(0, 20), doc="a rudder boat's turn rate under way per radian its velocity target points "
                                     "off its heading (1/s), by which the service leads its velocity targets; "
                                     "SITL's motorboat under ArduRover's stock tuning: 0.93 at 0.3-0.7 m/s, 1.3 "
                                     "faster (benchmarks/heading_response.py measures it from run logs); null: "
                                     "steering.atc_str_ang_p")


@dataclass(frozen=True)
class StartupConfig:
    arm: bool = checked(True, doc="arm each vessel (normal arm, retried until the EKF is ready)")
    force_arm: bool = checked(False, doc="force the arm (21196) — only when the operator says so")
    wait_timeout_s: float = checked(120.0, check=TIMEOUT_S, doc="give up start-up after this long")
    take_armed: bool = checked(False, doc="take a vessel found armed in a mode this service does not set "
                               "(MANUAL, ACRO, AUTO, ...): off, it is someone's boat, hands-off")
    rejoin_after_reboot: bool = checked(False, doc="a vessel whose autopilot rebooted under way starts up again "
                                        "and rejoins; off, it is hands-off")


BUS_ROUTER, BUS_OPERATOR = "router", "operator"  # the secured bus's identities beside vessels and obstacle sources


@dataclass(frozen=True)
class TlsConfig:
    """The secured bus: mutual TLS on every link and Zenoh's access control (usvlink/bus/access.py,
    docs/security.md). Every process shows its own certificate from ``certs_dir``: a fleet process its
    vessel's, `usvlink obstacle` its --source's, `usvlink router` router.pem, `usvlink view` operator.pem."""

    certs_dir: str = checked(doc="folder holding ca.pem and this process's <identity>.pem and <identity>.key "
                                 "(made by `usvlink certs`)")
    obstacle_sources: tuple[str, ...] = checked(
        ("cli",), check=entries(0, 100), doc="obstacle sources with a certificate; each may publish and withdraw "
                                             "only its own obstacles (usvlink/<fleet>/obstacles/<source>/*)")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        if not self.certs_dir.strip():
            raise ConfigError(f"{p}certs_dir", "must name a folder")
        for i, s in enumerate(self.obstacle_sources):
            problem = _vessel_id(s)
            if problem:
                raise ConfigError(f"{p}obstacle_sources[{i}]", problem)
            if s in (BUS_ROUTER, BUS_OPERATOR):
                raise ConfigError(f"{p}obstacle_sources[{i}]", f"{s!r} is the name of the {s}'s own certificate")
            if s in self.obstacle_sources[:i]:
                raise ConfigError(f"{p}obstacle_sources[{i}]", f"{s!r} is listed twice")


@dataclass(frozen=True)
class ZenohConfig:
    """The fleet bus (usvlink/bus/session.py). Endpoints are Zenoh locators, e.g. tcp/127.0.0.1:7447,
    or tls/192.168.2.10:7447 on a secured bus."""

    enabled: bool = checked(True)
    mode: Literal["peer", "client", "router"] = checked(
        "peer", doc="peer: mesh with other peers; client: through a router; router: relay for others")
    listen: tuple[str, ...] = checked(("tcp/127.0.0.1:0",), doc="always explicit: the peer default is every interface")
    connect: tuple[str, ...] = checked((), doc="peers or routers to connect to (retried until they appear)")
    multicast_scouting: bool = checked(False, doc="find peers by UDP multicast; off: only listen/connect")
    tls: Optional[TlsConfig] = checked(None, doc="the secured bus (mutual TLS and access control, tls/ endpoints "
                                                 "only); null: a plain, unauthenticated bus, for loopback")

    def _validate(self, path: str) -> None:
        p = f"{path}." if path else ""
        for name in ("listen", "connect"):
            for i, ep in enumerate(getattr(self, name)):
                if not re.fullmatch(r"[a-z0-9]+/[^/\s]+", ep):
                    raise ConfigError(f"{p}{name}[{i}]", f"expected <protocol>/<address>, e.g. tcp/127.0.0.1:7447, got {ep!r}")
                problem = endpoint_security_problem(ep, self.tls is not None)
                if problem:
                    raise ConfigError(f"{p}{name}[{i}]", problem)
        if self.mode != "client" and not self.listen:
            raise ConfigError(f"{p}listen", f"must not be empty in {self.mode} mode (give tcp/127.0.0.1:0 for any port)")
        if self.mode == "client" and not self.connect and not self.multicast_scouting:
            raise ConfigError(f"{p}connect", "a client needs a router to connect to (or multicast_scouting: true)")


def endpoint_security_problem(endpoint: str, secured: bool) -> str | None:
    """Why a Zenoh endpoint does not fit the bus: on a secured bus every endpoint is tls/ (a tcp/ or
    udp/ one would let a process without a certificate in); a tls/ one needs zenoh.tls."""
    protocol = endpoint.partition("/")[0]
    if secured and protocol != "tls":
        return f"{endpoint!r}: a secured bus (zenoh.tls) takes tls/ endpoints only"
    if not secured and protocol == "tls":
        return f"{endpoint!r}: a tls/ endpoint needs zenoh.tls (the certificates)"
    return None


@dataclass(frozen=True)
class BusConfig:
    """What the service takes from the fleet bus (usvlink/bus/view.py)."""

    max_obstacle_radius_m: float = checked(
        300.0, check=above(0, 10_000), doc="a published obstacle larger than this is refused (an event, and "
                                          "an error for `usvlink obstacle add`): a harbour's obstacles are "
                                          "boats, pontoons and buoys, not a 10 km circle that holds the fleet still")


@dataclass(frozen=True)
class MotionConfig:
    """`usvlink emulate`: the surface-vessel model of each emulated boat."""

    max_speed_mps: float = checked(3.0, check=SPEED_MPS, doc="hull speed limit through the water")
    accel_mps2: float = checked(1.0, check=ACCEL_MPS2, doc="surge acceleration")
    decel_mps2: float = checked(1.5, check=ACCEL_MPS2, doc="surge deceleration (throttle off / reverse)")
    max_turn_rate_dps: float = checked(60.0, check=TURN_RATE_DPS, doc="turn-rate limit")
    yaw_time_constant_s: float = checked(0.4, check=above(0, 60), doc="first-order lag of the yaw rate")
    heading_gain: float = checked(2.0, check=above(0, 100), doc="turn rate demanded per radian of heading error, 1/s "
                                                          "(as ATC_STR_ANG_P; ArduRover's default, 2.0)")


@dataclass(frozen=True)
class DriftConfig:
    """`usvlink emulate`: water current and wind that push every boat."""

    current_east_mps: float = checked(0.0, check=DRIFT_MPS)
    current_north_mps: float = checked(0.0, check=DRIFT_MPS)
    wind_east_mps: float = checked(0.0, check=WIND_MPS)
    wind_north_mps: float = checked(0.0, check=WIND_MPS)
    windage: float = checked(0.03, check=in_range(0.0, 1.0), doc="drift speed per wind speed")


@dataclass(frozen=True)
class FaultConfig:
    """`usvlink emulate`: one scheduled fault (times in sim seconds after start)."""

    kind: Literal["link-drop", "packet-loss", "latency", "gps-jump", "dead-autopilot", "takeover", "rc-loss",
                  "battery-low", "ekf-fail"] = checked()
    at_s: float = checked(0.0, check=SIM_TIME_S, doc="when it starts")
    duration_s: Optional[float] = checked(None, check=above(0, 1_000_000), doc="how long; null: until the end")
    vessels: tuple[str, ...] = checked((), doc="vessel ids it hits; empty: every boat")
    probability: float = checked(0.5, check=in_range(0.0, 1.0), doc="packet-loss: chance each packet is lost")
    latency_s: float = checked(0.2, check=in_range(0, 60), doc="latency: extra delay each way (sim seconds)")
    north_m: float = checked(0.0, check=in_range(-10_000, 10_000), doc="gps-jump: reported position offset north")
    east_m: float = checked(0.0, check=in_range(-10_000, 10_000), doc="gps-jump: reported position offset east")
    mode: Literal["MANUAL", "HOLD"] = checked("HOLD", doc="takeover: the mode the operator switches to")
    voltage_v: float = checked(10.0, check=in_range(0, 100), doc="battery-low: what the battery monitor reads meanwhile")
    variance: float = checked(1.0, check=in_range(0, 1000), doc="ekf-fail: the EKF's compass, velocity and position variances meanwhile (bad at or over FS_EKF_THRESH, 0.8 by default)")


@dataclass(frozen=True)
class EmulatorConfig:
    """`usvlink emulate` only: how the bundled boats behave. Times are sim seconds."""

    speedup: float = checked(1.0, check=above(0, 1000), doc="sim seconds per wall second (benchmarks use 200)")
    boot_delay_s: float = checked(0.5, check=in_range(0, 3600), doc="first HEARTBEAT after this long")
    boot_spread_s: float = checked(0.25, check=in_range(0, 60), doc="each boat boots up to this much before boot_delay_s (its own seeded share, on a tick of its main loop), as boats powered up together do not start in step")
    gps_fix_delay_s: float = checked(2.0, check=in_range(0, 3600), doc="no GPS fix (lat = lon = 0) for this long after boot")
    ekf_origin_delay_s: float = checked(1.0, check=in_range(0, 3600), doc="EKF origin (and home) set this long after the fix; a normal arm waits for it")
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
    gps_noise_m: float = checked(0.0, check=in_range(0, 100), doc="std dev of the reported position noise")
    seed: int = checked(0, check=in_range(0, 2**32 - 1), doc="random seed for noise and packet loss")
    params: Any = checked(None, doc="parameter overrides for every boat, e.g. {WP_SPEED: 1.5, FS_GCS_ENABLE: 1}")
    outputs: tuple[str, ...] = checked((), doc="fixed outputs every boat also sends to, e.g. udpout:127.0.0.1:14550")
    signing_key_file: Optional[str] = checked(None, doc="32-byte key (raw or 64 hex digits); null: mavlink.signing_key_file")
    signing: bool = checked(True, doc="false: start unsigned even if a key file is set (SETUP_SIGNING still works)")
    contact_check_hz: float = checked(20.0, check=above(0, 200), doc="hull contact checks per sim second")
    faults: tuple[FaultConfig, ...] = checked((), check=entries(0, 1000))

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
    vessels: tuple[VesselConfig, ...] = checked(check=entries(1, 254), doc="leader first (at most 254: one sysid each)")
    mission: MissionConfig = checked()
    limits: LimitsConfig = checked()
    origin: Optional[OriginConfig] = checked(None, doc="local frame origin; null: the leader's first fix")
    control_rate_hz: float = checked(10.0, check=in_range(0.5, 50))
    planner_budget_periods: float = checked(
        3.0, check=in_range(1, 100), doc="a planner step longer than this many control periods overruns: the boats "
                                         "get the safe command of their kind (held) until a step is on time")
    planner: Literal["paper", "safe"] = checked("safe")
    leader_timeout_s: float = checked(
        2.0, check=in_range(0.2, 600), doc="leader failover (docs/agents.md): the leader has failed once its bus "
                                           "state is this old (vessel seconds), or it has not been steerable "
                                           "(stale, a failsafe) this long; then the next vessel in order leads")
    formation: FormationConfig = checked(default_factory=lambda: FormationConfig(shape="wedge"))
    gains: GainsConfig = checked(default_factory=GainsConfig)
    boat: BoatConfig = checked(default_factory=BoatConfig)
    obstacles: tuple[GeoObstacleConfig, ...] = checked((), check=entries(0, 10_000))
    mavlink: MavlinkConfig = checked(default_factory=MavlinkConfig)
    startup: StartupConfig = checked(default_factory=StartupConfig)
    steering: SteeringConfig = checked(default_factory=SteeringConfig)
    zenoh: ZenohConfig = checked(default_factory=ZenohConfig)
    bus: BusConfig = checked(default_factory=BusConfig)
    emulator: EmulatorConfig = checked(default_factory=EmulatorConfig)
    safety: SafetyConfig = checked(default_factory=SafetyConfig, doc="planner: safe only")
    position_check: PositionCheckConfig = checked(default_factory=PositionCheckConfig)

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
        self._check_links(p)
        if self.zenoh.tls is not None:  # one certificate per identity: names must not collide
            for i, s in enumerate(self.zenoh.tls.obstacle_sources):
                if s in seen_ids:
                    raise ConfigError(f"{p}zenoh.tls.obstacle_sources[{i}]", f"{s!r} is vessels[{seen_ids[s]}].id: "
                                                                           "each certificate names one identity")
            for i, v in enumerate(self.vessels):
                if v.id in (BUS_ROUTER, BUS_OPERATOR):
                    raise ConfigError(f"{p}vessels[{i}].id", f"{v.id!r} is the name of the {v.id}'s bus certificate")
        f, followers = self.formation, len(self.vessels) - 1
        if f.slots is not None and len(f.slots) != followers:
            raise ConfigError(f"{p}formation.slots", f"{len(f.slots)} slots for {followers} followers "
                                                     f"(one slot per vessel after the leader)")
        if f.boats is not None and f.boats != len(self.vessels):
            raise ConfigError(f"{p}formation.boats", f"is {f.boats}, but the fleet has {len(self.vessels)} vessels "
                                                     f"(leave it out: a fleet's formation has one boat per vessel)")
        check_formation_fits(self.formation, len(self.vessels), self.boat, self.safety, f"{p}formation")
        self._check_geometry(p)

    def _check_links(self, p: str) -> None:
        """Two vessels on one network endpoint would share one socket's traffic (or fail to bind): refused.
        A serial device may repeat: it names the device on the computer that drives the vessel, and a
        companion config names each companion's own UART (configs/companion.yaml)."""
        from usvlink.mavlink.wire import parse_link_url

        seen: dict[tuple, int] = {}
        for i, v in enumerate(self.vessels):
            a = parse_link_url(v.link)
            if a.kind == "serial":
                continue
            host = "127.0.0.1" if a.host == "localhost" else a.host
            proto = "tcp" if a.kind.startswith("tcp") else "udp"
            # a bound port is one port whatever the address; a remote endpoint is its address and port
            key = (a.kind, a.port) if a.kind in ("udpin", "tcpin") else (a.kind, host, a.port)
            if key in seen:
                raise ConfigError(f"{p}vessels[{i}].link", f"{v.link!r} is the {proto} endpoint of "
                                                          f"vessels[{seen[key]}].link too; each vessel needs its own")
            seen[key] = i

    def start_pose(self, i: int) -> tuple[float, float, float]:
        """Where `usvlink emulate` starts vessel i: (x_m, y_m, heading_rad) in the local frame, its ``start``
        or, without one, a column astern of the origin heading east (x = -i * max(spacing_m, 2 * length_m))."""
        s = self.vessels[i].start
        if s is not None:
            return s.x_m, s.y_m, math.radians(s.heading_deg)
        return -i * max(self.formation.spacing_m, 2 * self.boat.length_m), 0.0, 0.0

    def _check_geometry(self, p: str) -> None:
        """Goals, waypoints and start poses clear of the obstacles (hulls included), starts clear of each other.

        Points are compared in the local frame. With ``origin: null`` the local frame is the leader's first
        fix, unknown here: local points are compared with local ones and lat/lon ones with lat/lon ones
        (in a frame at the first of them), a local point with a lat/lon obstacle not at all."""
        from usvlink.geo import LocalFrame

        geo_frame = None
        if self.origin is not None:
            geo_frame = LocalFrame.from_degrees(self.origin.lat_deg, self.origin.lon_deg)
        else:
            first = next((q for q in (self.mission.goal, *(self.mission.waypoints or ()), *self.obstacles)
                          if q is not None and q.lat_deg is not None), None)
            if first is not None:
                geo_frame = LocalFrame.from_degrees(first.lat_deg, first.lon_deg)

        def place(q: GeoPointConfig) -> tuple[str, float, float]:
            """(frame, x, y): frame "local" for everything when the origin is known."""
            if q.x_m is not None:
                return "local", q.x_m, q.y_m
            x, y = geo_frame.to_local(q.lat_deg * 1e7, q.lon_deg * 1e7)
            return ("local" if self.origin is not None else "geo"), x, y

        obstacles = [(place(o), o.radius_m) for o in self.obstacles]
        points = ([(f"{p}mission.goal", self.mission.goal)] if self.mission.goal is not None else []) + \
                 [(f"{p}mission.waypoints[{k}]", w) for k, w in enumerate(self.mission.waypoints or ())]
        for fpath, q in points:
            frame, x, y = place(q)
            same = [(i, (ox, oy), r) for i, ((f, ox, oy), r) in enumerate(obstacles) if f == frame]
            j = _goal_problem(x, y, [c for _, c, _ in same], [r for _, _, r in same], self.boat, self.safety)
            if j is not None:
                raise ConfigError(fpath, f"lies inside obstacles[{same[j][0]}] (hull included: no heading puts "
                                         f"the leader's hull there clear of it by safety.hard_margin_m)")
        poses = [self.start_pose(i) for i in range(len(self.vessels))]

        def start_text(i: int) -> str:
            x, y, _ = poses[i]
            given = "" if self.vessels[i].start is not None else ", the emulator's default column: give a start"
            return f"vessels[{i}] at ({x:g}, {y:g}){given}"

        local = [(i, (ox, oy), r) for i, ((f, ox, oy), r) in enumerate(obstacles) if f == "local"]
        hit = _hulls_in_obstacles(poses, [c for _, c, _ in local], [r for _, _, r in local], self.boat)
        if hit is not None:
            k, j, depth = hit
            raise ConfigError(f"{p}vessels[{k}].start", f"the hull of {start_text(k)} lies inside "
                                                        f"obstacles[{local[j][0]}] (overlap {depth:.3g} m)")
        if len(poses) > 1:
            from usvlink.hull import hull_hull_clearance

            gaps = hull_hull_clearance([q[:2] for q in poses], [q[2] for q in poses], self.boat.length_m,
                                       self.boat.width_m)
            a, b = sorted(divmod(int(gaps.argmin()), len(poses)))
            if gaps[a, b] < 0:
                raise ConfigError(f"{p}vessels[{b}].start", f"the start layout overlaps: the hulls of {start_text(a)} "
                                                            f"and {start_text(b)} overlap by {-float(gaps[a, b]):.3g} m")


def load_fleet(path: str | Path) -> FleetConfig:
    return load_file(FleetConfig, path)
