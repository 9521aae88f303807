"""Versioned messages on the fleet bus: pure encode/decode with validation.

Wire format: one compact UTF-8 JSON object per sample, ``{"v": 1, "type": ..., ...}``.
Positions travel as WGS84 degrees and headings as compass degrees (clockwise
from north, the AIS/NMEA convention), because every process has its own local
frame; convert with :class:`usvlink.geo.LocalFrame` at the edge. Velocities are
``vn_mps``/``ve_mps`` (north, east). ``stamp_unix`` is the sender's wall clock,
informative only (clocks of companion computers are not assumed in sync; TTLs
run on the receiver's clock).

Strict JSON: no NaN or Infinity, no number literal longer than MAX_NUMBER_CHARS
(a 1000-digit literal costs a receiver and means nothing), and ``v`` an integer
(``1.0`` is not a version).

Version rule: a receiver accepts exactly the versions it knows (``v == 1``) and
ignores unknown extra fields, so a v1 sender may add optional fields without a
version bump; removing or changing the meaning of a field needs ``v: 2``.
:func:`decode` raises :class:`SchemaError` with a short ``reason`` that the bus
counts; nothing else escapes it.
"""
from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Any, Callable, Optional

from usvlink.bus.keys import segment_problem

SCHEMA_VERSION = 1
MAX_PAYLOAD_BYTES = 4096  # a state is ~250 bytes; anything this big is garbage or an attack
MAX_NUMBER_CHARS = 32     # a double's shortest repr is at most 24 characters
EVENTS_MAX = 8            # an EventLog's latest events: 8 x 160 characters stay well inside the payload limit
EVENT_TEXT_MAX = 160


class SchemaError(ValueError):
    """A sample that is not a valid message. ``reason`` is a short counter name."""

    def __init__(self, reason: str, detail: str = ""):
        self.reason = reason
        super().__init__(f"{reason}: {detail}" if detail else reason)


def _spec(check: Optional[Callable[[Any], Optional[str]]] = None, **kw: Any) -> Any:
    return field(metadata={"check": check}, **kw)


def _lat(v: float) -> str | None:
    return None if -90.0 <= v <= 90.0 else "must be between -90 and 90"


def _lon(v: float) -> str | None:
    return None if -180.0 <= v <= 180.0 else "must be between -180 and 180"


def _compass(v: float) -> str | None:
    return None if 0.0 <= v < 360.0 else "must be in [0, 360)"


def _speed(v: float) -> str | None:
    return None if 0.0 <= v <= 100.0 else "must be between 0 and 100 m/s"


def _velocity(v: float) -> str | None:
    return None if -100.0 <= v <= 100.0 else "must be between -100 and 100 m/s"


def _radius(v: float) -> str | None:
    return None if 0.0 < v <= 10_000.0 else "must be in (0, 10000] m"


def _ttl(v: float) -> str | None:
    return None if 0.0 < v <= 86_400.0 else "must be in (0, 86400] s"


def _short_text(v: str) -> str | None:
    return None if len(v) <= 32 else "must be at most 32 characters"


def _text(v: str) -> str | None:
    return None if len(v) <= 200 else "must be at most 200 characters"


def _non_negative_int(v: int) -> str | None:
    return None if 0 <= v < 2**31 else "must be in [0, 2^31)"


def _age(v: float) -> str | None:
    return None if 0.0 <= v <= 1e6 else "must be in [0, 1e6] s"


def _reason(v: str) -> str | None:
    return None if len(v) <= EVENT_TEXT_MAX else f"must be at most {EVENT_TEXT_MAX} characters"


def _event_list(v: list) -> str | None:
    if len(v) > EVENTS_MAX:
        return f"at most {EVENTS_MAX} events"
    for e in v:
        if not (isinstance(e, list) and len(e) == 3 and isinstance(e[0], (int, float)) and not isinstance(e[0], bool)
                and math.isfinite(e[0]) and isinstance(e[1], str) and (e[1] == "" or segment_problem(e[1]) is None)
                and isinstance(e[2], str) and len(e[2]) <= EVENT_TEXT_MAX):
            return "must be [t_s, vessel id or \"\", text] entries"
    return None


def _slot_map(v: dict) -> str | None:
    for k, s in v.items():
        if segment_problem(k) or isinstance(s, bool) or not isinstance(s, int) or not 0 <= s < 1000:
            return "must map vessel ids to slot numbers 0..999"
    return None if len(v) <= 1000 else "too many entries"


@dataclass(frozen=True)
class VesselState:
    """One vessel as its driving process sees it (key usvlink/<fleet>/vessels/<id>/state)."""

    TYPE = "state"
    id: str = _spec(segment_problem)
    lat_deg: float = _spec(_lat)
    lon_deg: float = _spec(_lon)
    heading_deg: float = _spec(_compass)   # compass: clockwise from north
    speed_mps: float = _spec(_speed)
    vn_mps: float = _spec(_velocity, default=0.0)
    ve_mps: float = _spec(_velocity, default=0.0)
    mode: str = _spec(_short_text, default="")       # autopilot mode name, e.g. "GUIDED", "HOLD"
    commanded: bool = _spec(default=False)  # the sender is steering it in formation right now
    fresh: bool = _spec(default=True)       # the sender's telemetry from it is fresh
    stamp_unix: float = _spec(default=0.0)
    # who leads in which term as the sender's agent sees it (usvlink/leadership.py); "" and 0: not told
    leader_id: str = _spec(lambda v: None if v == "" else segment_problem(v), default="")
    term: int = _spec(_non_negative_int, default=0)


@dataclass(frozen=True)
class Obstacle:
    """A circular obstacle with a time to live (key usvlink/<fleet>/obstacles/<source>/<id>).
    The receiver forgets it ``ttl_s`` seconds (its own clock) after the last sample."""

    TYPE = "obstacle"
    source: str = _spec(segment_problem)
    id: str = _spec(segment_problem)
    lat_deg: float = _spec(_lat)
    lon_deg: float = _spec(_lon)
    radius_m: float = _spec(_radius)
    ttl_s: float = _spec(_ttl)
    vn_mps: float = _spec(_velocity, default=0.0)
    ve_mps: float = _spec(_velocity, default=0.0)
    stamp_unix: float = _spec(default=0.0)


@dataclass(frozen=True)
class Refusal:
    """A fleet process would not take an obstacle (key usvlink/<fleet>/refusals/<source>/<id>): its
    publisher (``usvlink obstacle add``) reports the reason instead of success."""

    TYPE = "refusal"
    source: str = _spec(segment_problem)
    id: str = _spec(segment_problem)
    reason: str = _spec(_text)
    by: str = _spec(_text, default="")  # the vessels the refusing process drives
    stamp_unix: float = _spec(default=0.0)


@dataclass(frozen=True)
class Formation:
    """The formation reference, published by the agent of the current leader (key
    usvlink/<fleet>/formation). Other processes take slot geometry from ``heading_deg`` (the planned
    theta_yaw), never a compass, and the slot table from ``slots``. ``term`` counts leaders (1: the
    config's first vessel; each failover + 1, usvlink/leadership.py); ``seq`` counts this leader's
    references in its term (a receiver keeps the newest)."""

    TYPE = "formation"
    leader_id: str = _spec(segment_problem)
    heading_deg: float = _spec(_compass)
    term: int = _spec(_non_negative_int, default=1)
    seq: int = _spec(_non_negative_int, default=0)
    goal_index: int = _spec(_non_negative_int, default=0)
    goal_lat_deg: Optional[float] = _spec(_lat, default=None)
    goal_lon_deg: Optional[float] = _spec(_lon, default=None)
    origin_lat_deg: Optional[float] = _spec(_lat, default=None)  # the local frame's origin, if fixed at runtime
    origin_lon_deg: Optional[float] = _spec(_lon, default=None)
    leader_at_goal: bool = _spec(default=False)
    phase: str = _spec(_short_text, default="")  # e.g. "starting", "underway", "at-goal", "stopping"
    slots: Optional[dict] = _spec(_slot_map, default=None)  # vessel id -> slot number
    stamp_unix: float = _spec(default=0.0)


@dataclass(frozen=True)
class VesselStatus:
    """What the process driving a vessel knows of it beyond its state, for the operator's picture
    (key usvlink/<fleet>/vessels/<id>/status, 2 Hz; `usvlink view` reads it, control loops skip it)."""

    TYPE = "status"
    id: str = _spec(segment_problem)
    phase: str = _spec(_short_text, default="")   # its rules phase: waiting, arming, active, station, hands-off, ...
    status: str = _spec(_short_text, default="")  # this tick: "row" (steered), else why it is an obstacle
    mode: str = _spec(_short_text, default="")
    link_age_s: Optional[float] = _spec(_age, default=None)  # its newest position's age, vessel seconds
    slot_lat_deg: Optional[float] = _spec(_lat, default=None)  # where the planner wants it now
    slot_lon_deg: Optional[float] = _spec(_lon, default=None)
    reason: str = _spec(_reason, default="")      # why it is hands-off
    stamp_unix: float = _spec(default=0.0)


@dataclass(frozen=True)
class EventLog:
    """A process's latest events (key usvlink/<fleet>/events/<process>, 2 Hz while it runs): ``seq``
    events so far, the last ``len(events)`` of them as [t_s (its mission clock), vessel or "", text]."""

    TYPE = "events"
    process: str = _spec(segment_problem)
    seq: int = _spec(_non_negative_int, default=0)
    events: list = _spec(_event_list, default_factory=list)
    stamp_unix: float = _spec(default=0.0)


MESSAGES = {cls.TYPE: cls for cls in (VesselState, Obstacle, Refusal, Formation, VesselStatus, EventLog)}


def encode(msg: Any) -> bytes:
    """A message dataclass -> its wire bytes (validated, so a bug cannot put garbage on the bus)."""
    body = {"v": SCHEMA_VERSION, "type": msg.TYPE}
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        if value is not None:
            body[f.name] = value
    data = json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
    _build(type(msg), body)  # same checks as a receiver makes
    return data


def _check_value(tp: Any, name: str, value: Any) -> Any:
    if tp in (float, "float", Optional[float], "Optional[float]"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SchemaError("bad_field", f"{name}: expected a number")
        value = float(value)
        if not math.isfinite(value):
            raise SchemaError("bad_field", f"{name}: not finite")
        return value
    if tp in (int, "int"):
        if isinstance(value, bool) or not isinstance(value, int):
            raise SchemaError("bad_field", f"{name}: expected an integer")
        return value
    if tp in (bool, "bool"):
        if not isinstance(value, bool):
            raise SchemaError("bad_field", f"{name}: expected true or false")
        return value
    if tp in (str, "str"):
        if not isinstance(value, str):
            raise SchemaError("bad_field", f"{name}: expected a string")
        return value
    if tp in (list, "list"):
        if not isinstance(value, list):
            raise SchemaError("bad_field", f"{name}: expected a list")
        return list(value)
    if tp in (Optional[dict], "Optional[dict]"):
        if not isinstance(value, dict):
            raise SchemaError("bad_field", f"{name}: expected an object")
        return dict(value)
    raise TypeError(f"schema field {name} has unsupported type {tp!r}")


def _build(cls: type, body: dict) -> Any:
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in body or body[f.name] is None:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise SchemaError("missing_field", f.name)
            continue
        value = _check_value(f.type, f.name, body[f.name])
        check = f.metadata.get("check")
        problem = check(value) if check else None
        if problem:
            raise SchemaError("bad_field", f"{f.name} {problem}")
        kwargs[f.name] = value
    return cls(**kwargs)


def decode(expected: type, data: bytes) -> Any:
    """Wire bytes -> a message of class ``expected``; :class:`SchemaError` if they are not one."""
    if len(data) > MAX_PAYLOAD_BYTES:
        raise SchemaError("too_large", f"{len(data)} bytes")
    try:
        body = json.loads(data.decode("utf-8"), parse_constant=_reject_constant, parse_int=_int_literal,
                          parse_float=_float_literal)
    except (UnicodeDecodeError, ValueError, RecursionError) as e:
        raise SchemaError("not_json", str(e)[:80]) from None
    if not isinstance(body, dict):
        raise SchemaError("not_json", "not an object")
    if type(body.get("v")) is not int or body["v"] != SCHEMA_VERSION:
        raise SchemaError("bad_version", repr(body.get("v"))[:20])
    if body.get("type") != expected.TYPE:
        raise SchemaError("wrong_type", repr(body.get("type"))[:40])
    return _build(expected, body)


def _reject_constant(name: str) -> Any:
    raise ValueError(f"{name} is not allowed")


def _int_literal(text: str) -> int:
    if len(text) > MAX_NUMBER_CHARS:
        raise ValueError(f"a number literal of {len(text)} characters")
    return int(text)


def _float_literal(text: str) -> float:
    if len(text) > MAX_NUMBER_CHARS:
        raise ValueError(f"a number literal of {len(text)} characters")
    return float(text)
