"""The fleet's Zenoh key space (one place; every publisher and subscriber uses these).

    usvlink/<fleet>/vessels/<vessel>/state        VesselState, published by whoever drives <vessel>
    usvlink/<fleet>/obstacles/<source>/<id>       Obstacle, by anyone (radar/AIS bridge, `usvlink obstacle add`);
                                                  a DELETE on the key from the session that published
                                                  it withdraws it before its TTL
    usvlink/<fleet>/refusals/<source>/<id>        Refusal: a fleet process would not take that obstacle
    usvlink/<fleet>/formation                     Formation, by the process that drives the leader
    usvlink/<fleet>/alive/<vessel>                liveliness token, held while a process drives <vessel>
    usvlink/<fleet>/vessels/<vessel>/status       VesselStatus (2 Hz), by whoever drives <vessel>: for `usvlink view`
    usvlink/<fleet>/events/<process>              EventLog (2 Hz), a process's latest events; <process>: its
                                                  first vessel's id. The control loops skip both

Every segment (fleet, vessel, source, obstacle id) is 1-32 letters, digits, '_'
or '-' — the rule of config ids — so no segment can smuggle a '/', a wildcard
('*', '$*', '**') or a verbatim chunk ('@') into a key.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "usvlink"
_SEGMENT = re.compile(r"[A-Za-z0-9_-]{1,32}")


def segment_problem(s: object) -> str | None:
    """None if ``s`` may be a key segment, else what is wrong with it."""
    if isinstance(s, str) and _SEGMENT.fullmatch(s):
        return None
    return "must be 1-32 letters, digits, '_' or '-'"


def _seg(s: str, what: str) -> str:
    problem = segment_problem(s)
    if problem:
        raise ValueError(f"{what} {s!r} {problem}")
    return s


def fleet_prefix(fleet: str) -> str:
    return f"{ROOT}/{_seg(fleet, 'fleet')}"


def state_key(fleet: str, vessel_id: str) -> str:
    return f"{fleet_prefix(fleet)}/vessels/{_seg(vessel_id, 'vessel id')}/state"


def obstacle_key(fleet: str, source: str, obstacle_id: str) -> str:
    return f"{fleet_prefix(fleet)}/obstacles/{_seg(source, 'source')}/{_seg(obstacle_id, 'obstacle id')}"


def refusal_key(fleet: str, source: str, obstacle_id: str) -> str:
    return f"{fleet_prefix(fleet)}/refusals/{_seg(source, 'source')}/{_seg(obstacle_id, 'obstacle id')}"


def formation_key(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/formation"


def status_key(fleet: str, vessel_id: str) -> str:
    return f"{fleet_prefix(fleet)}/vessels/{_seg(vessel_id, 'vessel id')}/status"


def events_key(fleet: str, process: str) -> str:
    return f"{fleet_prefix(fleet)}/events/{_seg(process, 'process')}"


def alive_key(fleet: str, vessel_id: str) -> str:
    return f"{fleet_prefix(fleet)}/alive/{_seg(vessel_id, 'vessel id')}"


def vessel_publications(fleet: str, vessel_id: str, leader_id: str) -> list[str]:
    """Every key (or key expression) the process driving ``vessel_id`` puts on: what the secured bus's
    access control lets that vessel's certificate publish (usvlink.bus.access). The formation is the
    current leader's, and with failover (usvlink.leadership) any vessel may come to lead, so every
    vessel may put it; who is followed is the leadership rules' (terms, succession), not the key's.
    ``leader_id`` (the config's first vessel) leads term 1."""
    return [state_key(fleet, vessel_id), status_key(fleet, vessel_id), events_key(fleet, vessel_id),
            f"{fleet_prefix(fleet)}/refusals/*/*", formation_key(fleet)]


# selectors (key expressions with wildcards) for subscribers
def fleet_selector(fleet: str) -> str:
    """Everything data-bearing in the fleet: states, obstacles, formation."""
    return f"{fleet_prefix(fleet)}/**"


def obstacles_selector(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/obstacles/*/*"


def alive_selector(fleet: str) -> str:
    return f"{fleet_prefix(fleet)}/alive/*"


@dataclass(frozen=True)
class ParsedKey:
    kind: str           # "state", "obstacle", "refusal", "formation", "alive", "status" or "events"
    vessel_id: str = ""  # state, alive, status; events: the publishing process
    source: str = ""     # obstacle, refusal
    obstacle_id: str = ""  # obstacle, refusal


def parse_key(fleet: str, key: str) -> ParsedKey | None:
    """Which message a concrete key carries, or None if it is not in this fleet's key space."""
    prefix = fleet_prefix(fleet) + "/"
    if not key.startswith(prefix):
        return None
    parts = key[len(prefix):].split("/")
    if any(segment_problem(p) for p in parts):
        return None
    if len(parts) == 3 and parts[0] == "vessels" and parts[2] in ("state", "status"):
        return ParsedKey(parts[2], vessel_id=parts[1])
    if len(parts) == 3 and parts[0] == "obstacles":
        return ParsedKey("obstacle", source=parts[1], obstacle_id=parts[2])
    if len(parts) == 3 and parts[0] == "refusals":
        return ParsedKey("refusal", source=parts[1], obstacle_id=parts[2])
    if parts == ["formation"]:
        return ParsedKey("formation")
    if len(parts) == 2 and parts[0] in ("alive", "events"):
        return ParsedKey(parts[0], vessel_id=parts[1])
    return None
