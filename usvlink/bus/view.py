"""What one process knows from the bus: pure logic, no Zenoh, no clock.

:class:`BusView` takes raw samples (key, payload, put/delete) and liveliness
changes, each with the caller's time ``now_s``, and answers :meth:`snapshot`:
the peers' latest states with their liveliness, the current formation and the
obstacle set with expired obstacles removed. Times are whatever clock the
caller uses (wall or vehicle time under a speed-up); an obstacle lives
``ttl_s`` of that clock after its last sample. Malformed samples are dropped and
counted under a reason, and noted for the shell to log (:meth:`take_notices`);
nothing here raises on bad input.

Obstacles within bounds: one larger than ``max_obstacle_radius_m``, or one the
shell's ``judge`` refuses (covering a boat), is refused; past ``max_obstacles``
the one farthest from the fleet's path (the judge's distance) goes first, the
newcomer if it is the farthest. Refusals are kept for the shell to answer
(:meth:`take_refusals`). An obstacle is replaced or withdrawn only by the
publisher (the Zenoh session id carried in its samples' source info) that put it
there; until it expires, samples from any other are dropped.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Callable, Mapping, Optional

from usvlink.bus import keys
from usvlink.bus.schema import EventLog, Formation, Obstacle, SchemaError, VesselState, VesselStatus, decode

MAX_OBSTACLES = 1000  # a flood of obstacle ids must not grow memory or planner cost without bound
MAX_OBSTACLE_RADIUS_M = 300.0  # bus.max_obstacle_radius_m's default
MAX_NOTICES = 1000  # notices kept between two takes (the counters count every one)

# the shell's judgement of an obstacle: (distance from the fleet's path, m; why it is refused or None)
Judge = Callable[[Obstacle], tuple[float, Optional[str]]]
MAX_PICTURE_ENTRIES = 1000  # statuses and event logs a picture keeps, for the same reason


@dataclass(frozen=True)
class PeerState:
    """A vessel driven by another process: its last state, when it arrived, whether its token is up."""

    state: VesselState
    received_s: float
    alive: bool

    def age_s(self, now_s: float) -> float:
        return now_s - self.received_s


@dataclass(frozen=True)
class ActiveObstacle:
    obstacle: Obstacle
    received_s: float
    expires_s: float
    publisher: Optional[str] = None  # the Zenoh session id its samples carried (None: none said)

    @property
    def key(self) -> tuple[str, str]:
        return (self.obstacle.source, self.obstacle.id)

    def to_local(self, frame, now_s: float | None = None) -> tuple[float, float, float, float, float]:
        """(x_m, y_m, radius_m, vx_mps, vy_mps) in ``frame`` (a usvlink.geo.LocalFrame); with ``now_s``
        a moving obstacle is carried forward from when it was received."""
        o = self.obstacle
        x, y = frame.to_local(o.lat_deg * 1e7, o.lon_deg * 1e7)
        if now_s is not None:
            dt = max(0.0, now_s - self.received_s)
            x += o.ve_mps * dt
            y += o.vn_mps * dt
        return x, y, o.radius_m, o.ve_mps, o.vn_mps


@dataclass(frozen=True)
class BusSnapshot:
    peers: Mapping[str, PeerState]            # vessel id -> state, other processes' vessels only
    obstacles: tuple[ActiveObstacle, ...]     # unexpired, sorted by (source, id)
    formation: Formation | None        # the newest reference heard, from whichever leader
    formation_received_s: float | None
    alive: frozenset[str]                     # every vessel id with a liveliness token (own ones included)
    counters: Mapping[str, int] = field(default_factory=dict)
    formations: tuple = ()             # (Formation, received_s) per leader id: each one's newest
    # with ``picture=True`` only (`usvlink view`): vessel id -> (VesselStatus, received_s), and
    # process -> (EventLog, received_s)
    statuses: Mapping[str, tuple] = field(default_factory=dict)
    event_logs: Mapping[str, tuple] = field(default_factory=dict)


class BusView:
    """The bus as seen from one process. ``own_ids``: vessels this process drives (their states are not peers).
    ``picture``: keep the operator's picture too (statuses and event logs); a control loop skips them
    undecoded."""

    def __init__(self, fleet: str, own_ids=(), max_obstacles: int = MAX_OBSTACLES,
                 max_obstacle_radius_m: float = MAX_OBSTACLE_RADIUS_M, judge: Optional[Judge] = None,
                 picture: bool = False):
        keys.fleet_prefix(fleet)  # validates the name
        self.fleet = fleet
        self.own_ids = frozenset(own_ids)
        self.max_obstacles = max_obstacles
        self.max_obstacle_radius_m = max_obstacle_radius_m
        self.judge = judge
        self.counters: Counter[str] = Counter()
        self._notices: list[tuple[str, str]] = []  # (reason, what happened), for the shell to log
        self._refusals: list[tuple[str, str, str]] = []  # (source, id, reason), for the shell to answer
        self._peers: dict[str, tuple[VesselState, float]] = {}
        self._alive: set[str] = set()
        self._obstacles: dict[tuple[str, str], ActiveObstacle] = {}
        self._formation: tuple[Formation, float] | None = None
        self._formations: dict[str, tuple[Formation, float]] = {}  # leader id -> its newest reference
        self.picture = picture
        self._statuses: dict[str, tuple[VesselStatus, float]] = {}
        self._event_logs: dict[str, tuple[EventLog, float]] = {}

    def _drop(self, reason: str, what: str = "") -> None:
        self.counters["dropped"] += 1
        self.counters[f"dropped.{reason}"] += 1
        if len(self._notices) < MAX_NOTICES:
            self._notices.append((reason, what))

    def _refuse(self, k: tuple[str, str], reason: str, why: str) -> None:
        self._drop(reason, f"obstacle {k[0]}/{k[1]} refused: {why}")
        if len(self._refusals) < MAX_NOTICES:
            self._refusals.append((k[0], k[1], why))

    def take_notices(self) -> list[tuple[str, str]]:
        """(reason, what) of every drop since the last take (at most MAX_NOTICES; the counters count all)."""
        out, self._notices = self._notices, []
        return out

    def take_refusals(self) -> list[tuple[str, str, str]]:
        """(source, id, why) of every obstacle refused since the last take."""
        out, self._refusals = self._refusals, []
        return out

    def apply_sample(self, key: str, payload: bytes, deleted: bool, now_s: float,
                     publisher: Optional[str] = None) -> None:
        """One data sample from the fleet's key space; ``publisher``: the session id it carried."""
        try:
            self._apply(key, payload, deleted, now_s, publisher)
        except SchemaError as e:
            self._drop(e.reason, f"a sample on {key[:120]} dropped: {e}")
        except Exception:  # a bug in validation must not take the control loop down with it
            self._drop("internal", f"a sample on {key[:120]} dropped: internal error")

    def _apply(self, key: str, payload: bytes, deleted: bool, now_s: float, publisher: Optional[str]) -> None:
        parsed = keys.parse_key(self.fleet, key)
        if parsed is None or parsed.kind == "alive":
            raise SchemaError("unknown_key")
        if parsed.kind == "refusal":  # another fleet process's answer to a publisher: not ours
            self.counters["refusals.seen"] += 1
            return
        if parsed.kind in ("status", "events"):
            if self.picture:
                self._apply_picture(parsed, payload, deleted, now_s)
            return
        if parsed.kind == "obstacle":
            self._apply_obstacle((parsed.source, parsed.obstacle_id), payload, deleted, now_s, publisher)
            return
        if deleted:  # states and the formation are never withdrawn; liveliness says who is gone
            raise SchemaError("unexpected_delete")
        if parsed.kind == "state":
            s = decode(VesselState, payload)
            if s.id != parsed.vessel_id:
                raise SchemaError("key_mismatch")
            if s.id in self.own_ids:  # another process publishing a vessel we drive: ignored, counted
                self.counters["states.own"] += 1
                return
            self._peers[s.id] = (s, now_s)
            self.counters["states.received"] += 1
            return
        f = decode(Formation, payload)
        held = self._formations.get(f.leader_id)
        if held is not None and (f.term, f.seq) <= (held[0].term, held[0].seq) and f.term >= held[0].term:
            self.counters["formation.old_seq"] += 1  # reordered or replayed: the newest stays
            return
        self._formation = (f, now_s)
        self._formations[f.leader_id] = (f, now_s)
        self.counters["formation.received"] += 1

    def _apply_obstacle(self, k: tuple[str, str], payload: bytes, deleted: bool, now_s: float,
                        publisher: Optional[str]) -> None:
        held = self._obstacles.get(k)
        if held is not None and not held.expires_s > now_s:
            del self._obstacles[k]
            self.counters["obstacles.expired"] += 1
            held = None
        if held is not None and held.publisher != publisher:  # (one that came without an id is anyone's)
            what = "withdrawal" if deleted else "replacement"
            raise SchemaError("foreign_source", f"{what} of {k[0]}/{k[1]} from another publisher than its own")
        if deleted:
            self._obstacles.pop(k, None)
            self.counters["obstacles.withdrawn"] += 1
            return
        o = decode(Obstacle, payload)
        if (o.source, o.id) != k:
            raise SchemaError("key_mismatch")
        if o.radius_m > self.max_obstacle_radius_m:
            self._refuse(k, "obstacle_radius", f"radius {o.radius_m:g} m is over bus.max_obstacle_radius_m "
                                               f"{self.max_obstacle_radius_m:g} m")
            return
        rank, problem = self.judge(o) if self.judge is not None else (0.0, None)
        if problem:
            self._refuse(k, "obstacle_covers_vessel", problem)
            return
        if held is None and len(self._obstacles) >= self.max_obstacles:
            self._expire(now_s)
            if len(self._obstacles) >= self.max_obstacles and not self._make_room(k, rank):
                nearer = f", all nearer the fleet's path than its {rank:.0f} m" if self.judge is not None else ""
                self._refuse(k, "obstacle_limit", f"{self.max_obstacles} obstacles held{nearer}")
                return
        self._obstacles[k] = ActiveObstacle(o, now_s, now_s + o.ttl_s, publisher)
        self.counters["obstacles.received"] += 1

    def _make_room(self, k: tuple[str, str], rank: float) -> bool:
        """Full: drop the held obstacle farthest from the fleet's path if it is farther than the newcomer."""
        if self.judge is None:
            return False
        far_key, far = max(((hk, self.judge(a.obstacle)[0]) for hk, a in self._obstacles.items()),
                           key=lambda kv: kv[1])
        if not far > rank:
            return False
        del self._obstacles[far_key]
        self._drop("obstacle_evicted", f"obstacle {far_key[0]}/{far_key[1]} ({far:.0f} m from the fleet's path) "
                                       f"dropped for {k[0]}/{k[1]} ({rank:.0f} m): {self.max_obstacles} held")
        return True

    def _apply_picture(self, parsed, payload: bytes, deleted: bool, now_s: float) -> None:
        """A vessel's status or a process's event log: the latest of each, by the key's name."""
        if deleted:
            raise SchemaError("unexpected_delete")
        cls, store, name = ((VesselStatus, self._statuses, "id") if parsed.kind == "status"
                            else (EventLog, self._event_logs, "process"))
        msg = decode(cls, payload)
        if getattr(msg, name) != parsed.vessel_id:
            raise SchemaError("key_mismatch")
        if len(store) >= MAX_PICTURE_ENTRIES and parsed.vessel_id not in store:
            raise SchemaError(f"{parsed.kind}_limit")
        store[parsed.vessel_id] = (msg, now_s)
        self.counters[f"{parsed.kind}.received"] += 1

    def apply_liveliness(self, key: str, alive: bool) -> None:
        parsed = keys.parse_key(self.fleet, key)
        if parsed is None or parsed.kind != "alive":
            self._drop("unknown_key")
            return
        if alive:
            self._alive.add(parsed.vessel_id)
        else:
            self._alive.discard(parsed.vessel_id)
        self.counters["liveliness.changes"] += 1

    def _expire(self, now_s: float) -> None:
        gone = [k for k, a in self._obstacles.items() if not a.expires_s > now_s]
        for k in gone:
            del self._obstacles[k]
        self.counters["obstacles.expired"] += len(gone)

    def snapshot(self, now_s: float) -> BusSnapshot:
        if math.isfinite(now_s):
            self._expire(now_s)
        peers = {vid: PeerState(s, t, vid in self._alive) for vid, (s, t) in sorted(self._peers.items())}
        return BusSnapshot(
            peers=MappingProxyType(peers),
            obstacles=tuple(self._obstacles[k] for k in sorted(self._obstacles)),
            formation=self._formation[0] if self._formation else None,
            formation_received_s=self._formation[1] if self._formation else None,
            formations=tuple(self._formations[k] for k in sorted(self._formations)),
            alive=frozenset(self._alive),
            counters=MappingProxyType(dict(self.counters)),
            statuses=MappingProxyType(dict(self._statuses)) if self.picture else MappingProxyType({}),
            event_logs=MappingProxyType(dict(self._event_logs)) if self.picture else MappingProxyType({}),
        )
