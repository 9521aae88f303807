"""Between the fleet bus (usvlink.bus) and the tick: peers as fleet members and bus obstacles in the
local frame on the way in; our vessels and, with the leader, the formation on the way out, and the
operator's picture (statuses, events: `usvlink view`) at a low rate.

Imports nothing of Zenoh until it publishes (the bus is optional).
"""
from __future__ import annotations

import math
import time
from typing import Optional

from usvlink.geo import compass_to_enu_rad, enu_to_compass_rad
from usvlink.hull import hull_obstacle_clearance
from usvlink.mavlink.link import carried_forward
from usvlink.planner.stall import segment_distance_1
from usvlink.tick import ROW, UNKNOWN, FleetMember, rounded, rounded_pose


def peer_member(m: FleetMember, snap, frame, now: float, speedup: float, timeout_s: float, lost=None,
                alive_timeout_s: float = math.inf) -> None:
    """A vessel another process drives, as its last bus record shows it: steered ("row", carried forward
    to now, as our own vessels are: the peer ticks at its own phase), or an obstacle where it is; where
    its record is old (or its process gone), an obstacle where it can have driven since
    (``lost``: a usvlink.reach.LostReach). Alive (for leadership): its token is there and its record
    at most ``alive_timeout_s`` vessel seconds old."""
    p = snap.peers.get(m.id) if snap is not None else None
    if p is None or frame is None:
        m.status = UNKNOWN
        m.alive = False
        return
    s = p.state
    x, y = frame.to_local(s.lat_deg * 1e7, s.lon_deg * 1e7)
    age = p.age_s(now) * speedup
    m.alive = p.alive and age <= alive_timeout_s
    recent = age <= timeout_s
    steered = p.alive and recent and s.commanded and s.fresh
    if steered:
        x, y = carried_forward(x, y, s.ve_mps, s.vn_mps, age, timeout_s)
    m.xy, m.heading, m.speed = rounded_pose(x, y, compass_to_enu_rad(math.radians(s.heading_deg)), s.speed_mps)
    m.status = ROW if steered else "peer-" + ("gone" if not p.alive else "stale" if not recent else "not-steered")
    m.reach = None
    if lost is not None and (not recent or not p.alive):
        m.reach = [(rounded(cx), rounded(cy), rounded(r)) for cx, cy, r in lost.circles(x, y, s.ve_mps, s.vn_mps, age)]


def judge_obstacle(o, frame, members, mission, boat) -> tuple[float, Optional[str]]:
    """A bus obstacle (usvlink.bus.schema.Obstacle) for the bus view's cap and refusals: its distance from
    the fleet's path (m: from the leader, or the first vessel placed, through the goals still ahead; 0
    before the frame is known), and why it is refused (a hull inside it: the planner needs every hull
    clear of every obstacle to start a step) or None."""
    if frame is None:
        return 0.0, None
    x, y = frame.to_local(o.lat_deg * 1e7, o.lon_deg * 1e7)
    placed = [m for m in members if m.xy is not None]
    if placed:
        gaps = hull_obstacle_clearance([m.xy for m in placed], [m.heading for m in placed], boat.length_m,
                                       boat.width_m, [(x, y)], [o.radius_m])[:, 0]
        inside = [m.id for m, g in zip(placed, gaps) if g < 0]
        if inside:
            return 0.0, f"it covers {', '.join(inside)} (radius {o.radius_m:g} m)"
    path = [m.xy for m in placed[:1]] + [tuple(g) for g in mission.goals[mission.goal_index:]]
    d = min([math.dist((x, y), p) for p in path] +
            [segment_distance_1((x, y), (x, y), a, b) for a, b in zip(path, path[1:])], default=0.0)
    return max(d - o.radius_m, 0.0), None


def add_bus_obstacles(snap, frame, now: float, known: set, centres: list, radii: list, velocities: list):
    """Append the bus's live obstacles (local frame, moved on to now) to the lists; (news, keys): an event
    text for each obstacle new since ``known`` or gone from it, and the keys live now."""
    news = []
    keys = {ao.key for ao in snap.obstacles}
    for ao in snap.obstacles:
        if ao.key not in known:
            o = ao.obstacle
            news.append(f"obstacle {o.source}/{o.id} from the bus: r {o.radius_m:g} m, ttl {o.ttl_s:g} s")
    for k in known - keys:
        news.append(f"obstacle {k[0]}/{k[1]} gone (expired or withdrawn)")
    for ao in snap.obstacles:
        x, y, rad, vx, vy = ao.to_local(frame, now)
        centres.append((rounded(x), rounded(y)))
        radii.append(rounded(rad))
        velocities.append((rounded(vx), rounded(vy)))
    return news, keys


def claims(snap, now: float, speedup: float, timeout_s: float) -> list:
    """(leader id, term) as each peer's agent sees it, from its bus state at most ``timeout_s`` vessel
    seconds old (usvlink.leadership.Leadership.update)."""
    if snap is None:
        return []
    return [(p.state.leader_id, p.state.term) for p in snap.peers.values()
            if p.alive and p.state.term > 0 and p.state.leader_id and p.age_s(now) * speedup <= timeout_s]


def references(snap, frame, now: float, speedup: float, timeout_s: float) -> tuple:
    """The formation references heard on the bus at most ``timeout_s`` vessel seconds ago, one per leader,
    in the local frame (usvlink.leadership.Reference)."""
    from usvlink.leadership import Reference

    if snap is None or frame is None:
        return ()
    return tuple(Reference(f.leader_id, f.term, f.seq, f.goal_index, compass_to_enu_rad(math.radians(f.heading_deg)),
                           f.leader_at_goal, f.slots)
                 for f, received in snap.formations if (now - received) * speedup <= timeout_s)


def publish(bus, frame, vessels, mission, members: list, now: float, seq: int = 0) -> bool:
    """Our vessels (hands-off ones too, commanded: false: they stay in everyone's picture) and, when we
    lead, the formation reference (its sequence number ``seq``); True when a reference went out.
    ``vessels``: the shell's (member, rules, link) of each vessel we drive."""
    from usvlink.bus import Formation, VesselState

    lead = mission.leadership
    for v in vessels:
        m = v.member
        if m.xy is None:
            continue
        t = v.link.telemetry
        lat, lon = frame.to_global(*m.xy)
        bus.publish_state(VesselState(
            id=m.id, lat_deg=lat * 1e-7, lon_deg=lon * 1e-7,
            heading_deg=math.degrees(enu_to_compass_rad(m.heading)) % 360.0,
            speed_mps=min(m.speed, 100.0), vn_mps=max(-100.0, min(100.0, t.vy_mps)) if t else 0.0,
            ve_mps=max(-100.0, min(100.0, t.vx_mps)) if t else 0.0, mode=v.link.mode_name[:32],
            commanded=v.rules.steered and m.was_row,
            fresh=v.link.is_fresh(now), stamp_unix=time.time(), leader_id=lead.leader_id if lead else "",
            term=lead.term if lead else 0))
    if mission.leader_own and mission.formation_heading is not None:
        leader = mission.leader_of(members)
        term = mission.leadership.term if mission.leadership is not None else 1
        g = frame.to_global(*mission.goal)
        return bus.publish_formation(Formation(
            leader_id=leader.id, term=term, seq=seq,
            heading_deg=math.degrees(enu_to_compass_rad(mission.formation_heading)) % 360.0,
            goal_index=mission.goal_index, goal_lat_deg=g[0] * 1e-7, goal_lon_deg=g[1] * 1e-7,
            origin_lat_deg=frame.origin_lat_e7 * 1e-7, origin_lon_deg=frame.origin_lon_e7 * 1e-7,
            leader_at_goal=mission.at_final_goal, phase=mission.phase[:32],
            slots={m.id: mission.slot_of(m) for m in members
                   if m is not leader and mission.slot_of(m) is not None}, stamp_unix=time.time()))
    return False


def publish_picture(bus, frame, vessels, slots: dict, events: list, now: float) -> None:
    """The operator's picture: each of our vessels' status (rules phase, tick status, link age, the
    slot the planner gives it: ``slots`` {id: local xy}) and this process's latest ``events`` (the
    recorder's, {t_s, event, vessel}), named after its first vessel."""
    from usvlink.bus.schema import EVENT_TEXT_MAX, EVENTS_MAX, EventLog, VesselStatus

    stamp = time.time()
    for v in vessels:
        slot = slots.get(v.id)
        slot_lat = slot_lon = None
        if slot is not None and frame is not None:
            slot_lat, slot_lon = (a * 1e-7 for a in frame.to_global(*slot))
        age = v.link.telemetry_age_s(now)
        bus.publish_status(VesselStatus(
            id=v.id, phase=v.rules.phase[:32], status=v.member.status[:32], mode=v.link.mode_name[:32],
            link_age_s=round(min(max(age, 0.0), 1e6), 3) if math.isfinite(age) else None,
            slot_lat_deg=slot_lat, slot_lon_deg=slot_lon,
            reason=(v.rules.hands_off_reason or "")[:EVENT_TEXT_MAX], stamp_unix=stamp))
    if vessels:
        bus.publish_events(EventLog(
            process=vessels[0].id, seq=len(events), stamp_unix=stamp,
            events=[[e["t_s"], e.get("vessel", ""), e["event"][:EVENT_TEXT_MAX]] for e in events[-EVENTS_MAX:]]))
