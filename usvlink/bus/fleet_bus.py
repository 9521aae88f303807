"""FleetBus: the service's one handle on the Zenoh bus.

Usage, from the control loop::

    from usvlink.bus import FleetBus, VesselState, Formation

    with FleetBus(cfg.zenoh, cfg.fleet, own_ids=["usv0", "usv1"],
                  listen=args.zenoh_listen, connect=args.zenoh_connect) as bus:
        while running:
            snap = bus.poll(now_s)              # never blocks; now_s: the loop's clock
            snap.peers["usv2"].state, .alive    # other processes' vessels (VesselState, lat/lon)
            snap.obstacles                      # ActiveObstacle, TTL-expired ones gone; .to_local(frame, now_s)
            snap.formation                      # Formation from the leader's process, or None
            ...planner step...
            bus.publish_state(VesselState(id="usv0", lat_deg=..., lon_deg=..., heading_deg=..., speed_mps=...))
            bus.publish_formation(Formation(leader_id="usv0", heading_deg=...))   # leader's process only

Entering opens the session, declares one subscriber on ``usvlink/<fleet>/**`` (other processes only),
one liveliness subscriber (with history) and a liveliness token per own vessel;
leaving closes everything (also on exceptions). Zenoh callbacks only copy the
sample onto a bounded queue; :meth:`poll` drains it into a pure
:class:`~usvlink.bus.view.BusView`. Publishing never raises: failures are
counted in :attr:`counters` (``publish_errors``), like malformed samples
(``dropped.<reason>``) and queue overflows (``dropped.queue_full``). What this
process publishes carries its session id (source info), which is what lets a
receiver honour a withdrawal only from the publisher (usvlink.bus.view).
"""
from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Sequence

import zenoh

from usvlink.bus import keys
from usvlink.bus.access import Access
from usvlink.bus.schema import EventLog, Formation, Obstacle, Refusal, VesselState, VesselStatus, encode
from usvlink.bus.session import open_session
from usvlink.bus.view import MAX_OBSTACLE_RADIUS_M, BusSnapshot, BusView
from usvlink.config import ZenohConfig

log = logging.getLogger(__name__)

QUEUE_MAX = 10_000  # samples between two polls; beyond this they are dropped and counted
REFUSAL_REPEAT_S = 1.0  # wall seconds between two answers to one obstacle's publisher (it re-sends 4 a second)

_DATA, _LIVELINESS = 0, 1


class FleetBus:
    def __init__(self, cfg: ZenohConfig, fleet: str, own_ids: Sequence[str] = (), *,
                 listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
                 queue_max: int = QUEUE_MAX, max_obstacle_radius_m: float = MAX_OBSTACLE_RADIUS_M,
                 read_only: bool = False, access: Access | None = None):
        """``read_only`` (`usvlink view`): no vessels, no publisher, no token; the snapshots keep the
        operator's picture (statuses, event logs). ``access``: who this process is on a secured bus
        (usvlink.bus.access.access_for)."""
        if read_only and own_ids:
            raise ValueError("a read-only bus participant drives no vessel")
        self.read_only = read_only
        self.cfg = cfg
        self.fleet = fleet
        self.own_ids = tuple(own_ids)
        for vid in self.own_ids:
            keys.state_key(fleet, vid)  # a bad id is a ValueError now, not at the first publication
        self.access = access
        self._listen = list(listen) if listen else None
        self._connect = list(connect) if connect else None
        self.view = BusView(fleet, own_ids=self.own_ids, max_obstacle_radius_m=max_obstacle_radius_m,
                            picture=read_only)
        self._refused_at: dict[tuple[str, str], float] = {}  # (source, id) -> monotonic of our last answer
        self._queue: queue.Queue = queue.Queue(maxsize=queue_max)
        self._overflow = 0
        self._overflow_lock = threading.Lock()
        self._publish_errors = 0
        self.session: zenoh.Session | None = None
        self._state_pubs: dict[str, zenoh.Publisher] = {}
        self._tokens: dict[str, zenoh.LivelinessToken] = {}
        self._formation_pub: zenoh.Publisher | None = None
        self._status_pubs: dict[str, zenoh.Publisher] = {}
        self._events_pub: zenoh.Publisher | None = None
        self._subscribers: list = []

    # ------------------------------------------------------------ lifetime
    def __enter__(self) -> "FleetBus":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        self.session = open_session(self.cfg, self._listen, self._connect, access=self.access)
        try:
            s = self.session
            # other processes' samples only: our own publications would come straight back (a session
            # delivers locally too) and cost a callback and a decode each, 70 a second for six boats
            self._subscribers.append(s.declare_subscriber(keys.fleet_selector(self.fleet), self._on_sample,
                                                           allowed_origin=zenoh.Locality.REMOTE))
            self._subscribers.append(s.liveliness().declare_subscriber(
                keys.alive_selector(self.fleet), self._on_liveliness, history=True))
            for vid in self.own_ids:
                # latest state wins: drop under congestion rather than stall the control loop
                self._state_pubs[vid] = s.declare_publisher(
                    keys.state_key(self.fleet, vid), congestion_control=zenoh.CongestionControl.DROP,
                    express=True)
                self._tokens[vid] = s.liveliness().declare_token(keys.alive_key(self.fleet, vid))
                self._status_pubs[vid] = s.declare_publisher(
                    keys.status_key(self.fleet, vid), congestion_control=zenoh.CongestionControl.DROP)
            if self.own_ids:
                self._events_pub = s.declare_publisher(
                    keys.events_key(self.fleet, self.own_ids[0]), congestion_control=zenoh.CongestionControl.DROP)
            if not self.read_only:
                self._formation_pub = s.declare_publisher(
                    keys.formation_key(self.fleet), congestion_control=zenoh.CongestionControl.DROP, express=True)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Withdraw the tokens and close the session (idempotent)."""
        session, self.session = self.session, None
        self._state_pubs.clear()
        self._tokens.clear()
        self._subscribers.clear()
        self._formation_pub = None
        self._status_pubs.clear()
        self._events_pub = None
        if session is not None:
            try:
                session.close()
            except Exception:  # closing twice or a dead runtime: nothing left to release
                log.debug("zenoh session close failed", exc_info=True)

    # ------------------------------------------------------------ callbacks (Zenoh threads: copy and enqueue only)
    def _enqueue(self, item: tuple) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            with self._overflow_lock:
                self._overflow += 1

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._enqueue((_DATA, str(sample.key_expr), sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE,
                       publisher_of(sample)))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        self._enqueue((_LIVELINESS, str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.DELETE, None))

    # ------------------------------------------------------------ control-loop side
    def poll(self, now_s: float) -> BusSnapshot:
        """Drain what arrived since the last poll (never blocks) and return the picture at ``now_s``."""
        while True:
            try:
                what, key, payload, deleted, publisher = self._queue.get_nowait()
            except queue.Empty:
                break
            if what == _DATA:
                self.view.apply_sample(key, payload, deleted, now_s, publisher)
            else:
                self.view.apply_liveliness(key, not deleted)
        with self._overflow_lock:
            overflow, self._overflow = self._overflow, 0
        if overflow:
            self.view.counters["dropped"] += overflow
            self.view.counters["dropped.queue_full"] += overflow
        self.view.counters["publish_errors"] = self._publish_errors
        return self.view.snapshot(now_s)

    @property
    def counters(self) -> dict[str, int]:
        c = dict(self.view.counters)
        c["publish_errors"] = self._publish_errors
        return c

    def _put(self, pub, msg) -> bool:
        if pub is None:  # not ours to publish (another vessel's, or a read-only participant)
            self._publish_errors += 1
            return False
        try:
            pub.put(encode(msg))
            return True
        except Exception:  # a closed session or an invalid message: count it, keep the loop running
            self._publish_errors += 1
            log.debug("publish failed", exc_info=True)
            return False

    def publish_state(self, state: VesselState) -> bool:
        """Publish the state of a vessel this process drives; False (and counted) if it failed."""
        return self._put(self._state_pubs.get(state.id), state)

    def publish_formation(self, formation: Formation) -> bool:
        return self._put(self._formation_pub, formation)

    def publish_status(self, status: VesselStatus) -> bool:
        """A vessel's status for the operator's picture (rate-limited by the caller)."""
        return self._put(self._status_pubs.get(status.id), status)

    def publish_events(self, log: EventLog) -> bool:
        """This process's latest events (``log.process``: its first vessel's id)."""
        return self._put(self._events_pub if log.process == next(iter(self.own_ids), None) else None, log)

    def publish_obstacle(self, obstacle: Obstacle) -> bool:
        """Publish an obstacle under its own key (e.g. the service's own sensors)."""
        if self.session is None:
            self._publish_errors += 1
            return False
        try:
            self.session.put(keys.obstacle_key(self.fleet, obstacle.source, obstacle.id), encode(obstacle),
                             source_info=source_info_of(self._formation_pub))
            return True
        except Exception:
            self._publish_errors += 1
            return False

    def take_notices(self) -> list[tuple[str, str]]:
        """(reason, what) of each sample dropped since the last take (usvlink.bus.view.BusView.take_notices)."""
        return self.view.take_notices()

    def answer_refusals(self) -> list[tuple[str, str, str]]:
        """Tell the publishers of the obstacles refused since the last call why (a Refusal on the bus, at
        most one per obstacle a second); returns (source, id, why) of each refusal."""
        refused = self.view.take_refusals()
        now = time.monotonic()
        for source, oid, why in refused:
            k = (source, oid)
            if self.session is None or now - self._refused_at.get(k, -REFUSAL_REPEAT_S) < REFUSAL_REPEAT_S:
                continue
            self._refused_at[k] = now
            try:
                self.session.put(keys.refusal_key(self.fleet, source, oid),
                                 encode(Refusal(source=source, id=oid, reason=why, by=",".join(self.own_ids),
                                                stamp_unix=time.time())))
            except Exception:
                self._publish_errors += 1
        if len(self._refused_at) > 10_000:  # forget old answers rather than grow
            self._refused_at = {k: t for k, t in self._refused_at.items() if now - t < REFUSAL_REPEAT_S}
        return refused

    def release_vessel(self, vessel_id: str) -> None:
        """Stop announcing ``vessel_id`` as driven by this process (its token disappears for everyone)."""
        token = self._tokens.pop(vessel_id, None)
        if token is not None:
            try:
                token.undeclare()
            except Exception:
                log.debug("token undeclare failed", exc_info=True)


def publisher_of(sample: zenoh.Sample) -> str | None:
    """The Zenoh session id a sample says it comes from (its source info), or None."""
    info = sample.source_info
    return None if info is None else str(info.source_id.zid)


def source_info_of(publisher: zenoh.Publisher) -> zenoh.SourceInfo:
    """Source info naming the publisher's session (a receiver reads its session id, not the entity or
    sequence number)."""
    return zenoh.SourceInfo(publisher.id, 0)
