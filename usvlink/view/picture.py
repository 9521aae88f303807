"""The page's state, from bus snapshots (live) or run-log lines (replay): pure, no clock, no socket.

One JSON-ready dict for both (the browser draws it, usvlink/view/static/view.js), in the fleet's
local frame (east, north metres; headings ENU radians, counter-clockwise from east):

    source        "live" or "replay"
    fleet, t_s    the fleet's name; the mission clock (replay), or null (live)
    frame         whether positions are known (live: the config's origin or the leader's process's)
    boat          {length_m, width_m}
    leader        the leader's id
    mission_phase, goal_index, goal [x, y] | null, waypoints [[x, y], ...]
    vessels       [{id, leader, xy | null, heading_rad, speed_mps, mode, phase, detail, link_age_s,
                    bus_age_s, slot | null, trail [[x, y], ...]}], in config order; ``phase`` is
                  steered, hands-off, stale or uncertain (see :func:`shown_phase`)
    obstacles     [{id, source, xy, r_m, margin_m}]; ``margin_m``: the clearance the planner keeps
    events        [{t_s, vessel, text, process}], the latest, newest last
    counters      the bus's (live: drops, received samples)
"""
from __future__ import annotations

import math
from bisect import bisect_right
from collections import deque
from typing import Optional

from usvlink import bus_bridge
from usvlink.fleet_picture import mission_goals, point_to_local
from usvlink.geo import LocalFrame
from usvlink.tick import ROW, FleetMember

STEERED, HANDS_OFF, STALE, UNCERTAIN = "steered", "hands-off", "stale", "uncertain"
STATUS_RECENT_S = 3.0   # a vessel's status sample (2 Hz) older than this says nothing any more
TRAIL_POINTS = 600      # per vessel
TRAIL_STEP_M = 0.25     # a trail point every this far
EVENTS_SHOWN = 12


def shown_phase(tick_status: Optional[str], rules_phase: Optional[str] = None, reason: str = "") -> tuple[str, str]:
    """(phase, detail) for the page: steered (the planner steers it), hands-off (another hand took it:
    never commanded again), stale (its positions are too old: an obstacle where it last was), or
    uncertain (starting, in a failsafe, its process gone, or nothing known)."""
    if rules_phase == "hands-off" or tick_status == "hands-off":
        return HANDS_OFF, reason or "hands-off"
    if tick_status == ROW:
        return STEERED, rules_phase or "steered"
    if tick_status in ("stale", "peer-stale"):
        return STALE, "no fresh position" if tick_status == "stale" else "no recent state on the bus"
    detail = {"peer-gone": "its process left the bus", "peer-not-steered": "not steered by its process",
              "unknown": "no position yet", None: "not on the bus"}.get(tick_status, tick_status)
    return UNCERTAIN, rules_phase if rules_phase not in (None, "active", "station") else detail


def _xy(p) -> Optional[list]:
    if p is None or not all(math.isfinite(a) for a in p):
        return None
    return [round(float(p[0]), 2), round(float(p[1]), 2)]


def _trail_add(trail: deque, xy: Optional[list]) -> None:
    if xy is not None and (not trail or math.dist(trail[-1], xy) >= TRAIL_STEP_M):
        trail.append(xy)


def thinned_trail(points, step_m: float = TRAIL_STEP_M, keep: int = TRAIL_POINTS) -> list:
    """A track as a trail: a point every ``step_m``, the last ``keep`` of them (unknown points skipped)."""
    trail: deque = deque(maxlen=keep)
    for p in points:
        _trail_add(trail, _xy(p))
    return list(trail)


class LivePage:
    """The page of a live fleet from its bus snapshots (usvlink.bus.BusView with ``picture=True``) and
    its config (the vessels in order, the config's obstacles, the mission's waypoints, the margins).
    Keeps the trails and the events seen; ``now`` is the caller's clock, that of the snapshot."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.members = [FleetMember(i, v.id, False) for i, v in enumerate(cfg.vessels)]
        self.frame: Optional[LocalFrame] = (LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)
                                            if cfg.origin is not None else None)
        self.trails = {m.id: deque(maxlen=TRAIL_POINTS) for m in self.members}
        self.events: deque = deque(maxlen=EVENTS_SHOWN)
        self._seen: dict[str, tuple] = {}  # process -> (seq, events) of its last event log
        self.margin_m = cfg.safety.margin_m if cfg.planner == "safe" else 0.0

    def _take_events(self, snap) -> None:
        for process, (log, _) in sorted(snap.event_logs.items()):
            seen, last = self._seen.get(process, (0, None))
            if log.seq < seen or (log.seq == seen and log.events != last):  # the process started again
                seen = 0
            new = min(log.seq - seen, len(log.events))
            for t_s, vessel, text in log.events[len(log.events) - new:]:
                self.events.append({"t_s": t_s, "vessel": vessel, "text": text, "process": process})
            self._seen[process] = (log.seq, log.events)

    def page(self, snap, now: float) -> dict:
        f = snap.formation
        if self.frame is None and f is not None and f.origin_lat_deg is not None:
            self.frame = LocalFrame.from_degrees(f.origin_lat_deg, f.origin_lon_deg)
        self._take_events(snap)
        frame = self.frame
        leader = f.leader_id if f is not None else self.members[0].id
        vessels = []
        for m in self.members:
            bus_bridge.peer_member(m, snap, frame, now, 1.0, self.cfg.mavlink.telemetry_timeout_s)
            peer = snap.peers.get(m.id)
            st, st_rx = snap.statuses.get(m.id, (None, None))
            recent = st is not None and now - st_rx <= STATUS_RECENT_S
            if recent and m.status not in ("peer-stale", "peer-gone"):
                phase, detail = shown_phase(st.status, st.phase, st.reason)
            else:
                phase, detail = shown_phase(m.status)
            xy = _xy(m.xy) if peer is not None and frame is not None else None
            _trail_add(self.trails[m.id], xy)
            slot = None
            if recent and st.slot_lat_deg is not None and frame is not None:
                slot = _xy(frame.to_local(st.slot_lat_deg * 1e7, st.slot_lon_deg * 1e7))
            vessels.append({
                "id": m.id, "leader": m.id == leader, "xy": xy,
                "heading_rad": round(m.heading, 4) if xy is not None else None,
                "speed_mps": round(m.speed, 2) if xy is not None else None,
                "mode": (st.mode if recent and st.mode else peer.state.mode if peer is not None else ""),
                "phase": phase, "detail": detail,
                "link_age_s": st.link_age_s if recent else None,
                "bus_age_s": round(peer.age_s(now), 2) if peer is not None else None,
                "slot": slot, "trail": list(self.trails[m.id])})
        obstacles = []
        waypoints, goal = [], None
        if frame is not None:
            for i, o in enumerate(self.cfg.obstacles):
                obstacles.append({"id": f"config-{i}", "source": "config", "xy": _xy(point_to_local(o, frame)),
                                  "r_m": o.radius_m, "margin_m": self.margin_m})
            for ao in snap.obstacles:
                x, y, r, _, _ = ao.to_local(frame, now)
                obstacles.append({"id": f"{ao.obstacle.source}/{ao.obstacle.id}", "source": ao.obstacle.source,
                                  "xy": _xy((x, y)), "r_m": r, "margin_m": self.margin_m})
            waypoints = [_xy(p) for p in mission_goals(self.cfg.mission, frame)]
            if f is not None and f.goal_lat_deg is not None:
                goal = _xy(frame.to_local(f.goal_lat_deg * 1e7, f.goal_lon_deg * 1e7))
            elif waypoints:
                goal = waypoints[min(f.goal_index if f is not None else 0, len(waypoints) - 1)]
        return {
            "source": "live", "fleet": self.cfg.fleet, "t_s": None, "frame": frame is not None,
            "boat": {"length_m": self.cfg.boat.length_m, "width_m": self.cfg.boat.width_m},
            "leader": leader, "mission_phase": f.phase if f is not None else "",
            "goal_index": f.goal_index if f is not None else 0, "goal": goal, "waypoints": waypoints,
            "vessels": vessels, "obstacles": obstacles, "events": list(self.events),
            "counters": dict(snap.counters)}


class ReplayPages:
    """The pages of a recorded run (usvlink.record's run log: its header and step lines), one per
    step, built when asked for (a trail is the track up to the step)."""

    def __init__(self, header: dict, steps: list):
        if not steps:
            raise ValueError("a run log without steps")
        self.header = header
        self.steps = steps
        n = len(steps[0]["positions"])
        self.ids = list(header.get("vessels") or [f"boat{i}" for i in range(n)])
        self.t_s = [s["t_s"] for s in steps]
        self.margin_m = float(header.get("margin_m", 0.0))
        self._n_static = len(header.get("obstacles") or [])
        # the obstacles in force at each step (a line repeats them only when they change)
        self._obstacles = []
        current = header.get("obstacles") or []
        for s in steps:
            if s.get("obstacles") is not None:
                current = s["obstacles"]
            self._obstacles.append(current)
        self._events = []  # (step index, event), in order
        for k, s in enumerate(steps):
            self._events.extend((k, e) for e in s.get("events") or ())
        self._events_k = [k for k, _ in self._events]

    @property
    def duration_s(self) -> float:
        return self.t_s[-1] - self.t_s[0]

    def index_at(self, t_s: float) -> int:
        """The last step at or before mission time ``t_s``."""
        return max(0, bisect_right(self.t_s, t_s) - 1)

    def page(self, k: int) -> dict:
        s = self.steps[k]
        h = self.header
        status, phases, modes = s.get("status"), s.get("phases") or {}, s.get("modes") or {}
        vessels = []
        for i, vid in enumerate(self.ids):
            xy = _xy(s["positions"][i]) if s["positions"][i][0] is not None else None
            slot = s["slots"][i]
            tick_status = status.get(vid) if status is not None else ROW
            phase, detail = shown_phase(tick_status, phases.get(vid))
            heading = s["headings"][i]
            vessels.append({
                "id": vid, "leader": i == 0, "xy": xy, "heading_rad": heading,
                "speed_mps": s["speeds"][i], "mode": modes.get(vid, ""), "phase": phase, "detail": detail,
                "link_age_s": None, "bus_age_s": None,
                "slot": _xy(slot) if slot[0] is not None else None,
                "trail": thinned_trail(st["positions"][i] if st["positions"][i][0] is not None else None
                                       for st in self.steps[max(0, k - 4 * TRAIL_POINTS):k + 1])})
        obstacles = []
        for j, row in enumerate(self._obstacles[k]):
            static = j < self._n_static
            obstacles.append({"id": f"config-{j}" if static else f"run-{j}", "source": "config" if static else "run",
                              "xy": _xy(row[:2]), "r_m": row[2], "margin_m": self.margin_m})
        waypoints = [_xy(p) for p in h.get("waypoints") or [h["goal"]]]
        first = bisect_right(self._events_k, k)
        events = [{"t_s": e.get("t_s"), "vessel": e.get("vessel", ""), "text": e.get("event", ""), "process": ""}
                  for _, e in self._events[max(0, first - EVENTS_SHOWN):first]]
        return {
            "source": "replay", "fleet": h.get("fleet", ""), "t_s": s["t_s"], "frame": True,
            "boat": h.get("boat", {"length_m": 1.0, "width_m": 0.5}), "leader": self.ids[0],
            "mission_phase": s.get("phase", ""), "goal_index": s.get("goal_index", 0), "goal": _xy(s.get("goal") or h["goal"]),
            "waypoints": waypoints, "vessels": vessels, "obstacles": obstacles, "events": events,
            "counters": {}, "step": k, "steps": len(self.steps)}
