"""The fleet as the tick sees it, made by the shell at each tick: our vessels from their links and
rules, peers from the bus, the config's and the bus's obstacles, all in the local frame (fixed by
the config's origin, or the leader's first fix)."""
from __future__ import annotations

import math
from typing import Callable, Optional

import numpy as np

from usvlink import bus_bridge
from usvlink.config import FleetConfig, GeoPointConfig, MissionConfig
from usvlink.geo import LocalFrame
from usvlink.position_check import CheckLimits, PositionCheck, Report, autopilot_doubt
from usvlink.reach import LostReach
from usvlink.report_timing import ReportTiming
from usvlink.tick import ROW, UNCERTAIN, UNKNOWN, hull_radius, rounded, rounded_pose

LOST_LOOKAHEAD_S = 0.5  # vessel s: a lost vessel's region as it will be this soon (usvlink.reach)


def point_to_local(p: GeoPointConfig, frame: LocalFrame) -> np.ndarray:
    if p.x_m is not None:
        return np.array([p.x_m, p.y_m], float)
    return np.array(frame.to_local(p.lat_deg * 1e7, p.lon_deg * 1e7), float)


def mission_goals(m: MissionConfig, frame: LocalFrame) -> list:
    """The mission's goal, or its waypoints, in the local frame."""
    return [point_to_local(p, frame) for p in ((m.goal,) if m.goal is not None else m.waypoints)]


class FleetPicture:
    """``members``: every configured vessel (usvlink.tick.FleetMember), leader first; ``own``: the
    usvlink.links.Vessel of each we drive; ``event(now, text, vessel=None)`` says what changed."""

    def __init__(self, cfg: FleetConfig, members: list, own: list, mission, speedup: float,
                 event: Callable, frame: Optional[LocalFrame] = None):
        self.cfg = cfg
        self.members = members
        self.leader = members[0]
        self.own = own
        self.mission = mission
        self.speedup = speedup
        self.event = event
        self.frame = frame
        self.static: Optional[tuple] = None  # the config's obstacles: (centres, radii) in the local frame
        self._bus_obstacles: set = set()  # the keys of the bus's obstacles at the last look
        self.lost_reach = LostReach(cfg.mavlink.telemetry_timeout_s + cfg.boat.guid_timeout_s,
                                    cfg.safety.brake_decel_mps2 or 1.0, hull_radius(cfg.boat), LOST_LOOKAHEAD_S)
        pc = cfg.position_check
        limits = CheckLimits(pc.max_speed_mps, pc.max_accel_mps2, math.radians(pc.max_turn_rate_dps), pc.noise_m,
                             pc.noise_mps, pc.settle_s)
        self.checks = {v.id: PositionCheck(limits) for v in own}
        self.timings = {v.id: ReportTiming(cfg.control_rate_hz) for v in own}
        for v in own:
            v.link.listeners.append(self._checker(v))
        if frame is not None:
            self._frame_known()

    def _checker(self, v) -> Callable:
        """The link listener that checks each of a vessel's position reports, and hears its autopilot's
        own doubt (EKF_STATUS_REPORT, GPS_RAW_INT)."""
        check, link = self.checks[v.id], v.link
        ekf = {"flags": None, "pos_ratio": None}

        def on_message(msg, now: float) -> None:
            kind = msg.get_type()
            text = None
            if kind == "GLOBAL_POSITION_INT":
                t = link.telemetry
                if t is None or t.x_m is None or t.time_boot_ms != msg.time_boot_ms:
                    return  # no local frame yet, or a reordered report the link dropped
                self.timings[v.id].report(t.time_boot_ms / 1000.0, now * self.speedup)
                was = check.uncertain
                text = check.report(Report(t.time_boot_ms / 1000.0, t.x_m, t.y_m, t.vx_mps, t.vy_mps))
                if text is not None or was != check.uncertain:
                    v.member.hold_xy = None  # a hold point in the other track's frame would drive the hull away
            elif kind in ("EKF_STATUS_REPORT", "GPS_RAW_INT"):
                if kind == "EKF_STATUS_REPORT":
                    ekf["flags"], ekf["pos_ratio"] = msg.flags, msg.pos_horiz_variance
                doubt = autopilot_doubt(ekf["flags"], ekf["pos_ratio"], link.gps_fix_type)
                text = check.autopilot(link.vehicle_time_s(now), doubt)
                if text is not None:
                    v.member.hold_xy = None
            if text is not None and v.rules.steered:  # before, a fix or an EKF origin still to come is start-up
                self.event(now, text, v.id)

        return on_message

    def _frame_known(self) -> None:
        self.mission.goals = mission_goals(self.cfg.mission, self.frame)
        self.static = ([tuple(rounded(a) for a in point_to_local(o, self.frame)) for o in self.cfg.obstacles],
                       [rounded(o.radius_m) for o in self.cfg.obstacles])

    def ensure_frame(self, now: float, snap=None) -> bool:
        """The local frame, once known: the config's origin, else the leader's first fix (ours, or the
        origin its process publishes)."""
        if self.frame is not None:
            return True
        lat = lon = None
        lv = self.own[0] if self.leader.own else None
        if lv is not None and lv.link.telemetry is not None and lv.link.has_gps_fix:
            lat, lon = lv.link.telemetry.lat_e7, lv.link.telemetry.lon_e7
        elif snap is not None and snap.formation is not None and snap.formation.origin_lat_deg is not None:
            lat, lon = snap.formation.origin_lat_deg * 1e7, snap.formation.origin_lon_deg * 1e7
        if lat is None:
            return False
        self.frame = LocalFrame(lat, lon)
        for v in self.own:
            v.link.relocalise(self.frame)
        self._frame_known()
        self.event(now, f"local origin at the leader's first fix {lat * 1e-7:.7f}, {lon * 1e-7:.7f}")
        return True

    def observe(self, now: float, snap, loop_behind: bool = False) -> None:
        """Every member as of now: our vessels from their links and rules, peers from the bus.
        ``loop_behind``: the control loop itself is late, so it read the datagrams late (no evidence of
        the link's latency)."""
        timeout_s = self.cfg.mavlink.telemetry_timeout_s
        for v in self.own:
            link, m, rules = v.link, v.member, v.rules
            fresh = link.is_fresh(now)
            t = link.telemetry
            if t is not None and t.x_m is not None:
                # as it is now; a stale vessel stays an obstacle where it last was
                x, y, heading = link.pose_now(now, carry=fresh)
                xy, heading, speed = rounded_pose(x, y, heading, t.speed_mps)
                m.xy, m.speed = xy, speed
                if heading is not None:
                    m.heading = heading
            text = rules.on_tick(fresh, link.telemetry_age_s(now))
            if text is not None:
                self.event(now, text, v.id)
            timing = self.timings[v.id]
            if rules.steered and fresh:  # loss and latency of its reports, judged only while it streams to us
                text = timing.check(link.vehicle_time_s(now), judge_latency=not loop_behind)
                if text is not None:
                    self.event(now, text, v.id)
            else:
                timing.restart()
            status = rules.status(fresh)
            m.status = status if status == ROW or m.xy is not None else UNKNOWN
            m.reach = None
            if m.xy is not None and not fresh:  # it may have driven on: where it can be by now
                m.reach = self.lost_reach.circles(m.xy[0], m.xy[1], t.vx_mps, t.vy_mps, link.telemetry_age_s(now))
            elif m.status == ROW and self.checks[v.id].uncertain:
                m.status = UNCERTAIN
                m.reach = [(x, y, self.lost_reach.hull_radius_m + grow) for x, y, grow in
                           self.checks[v.id].places(m.xy[0], m.xy[1], link.vehicle_time_s(now))]
            if m.reach is not None:
                m.reach = [(rounded(x), rounded(y), rounded(r)) for x, y, r in m.reach]
            m.phase = rules.phase
            m.vessel_t_s = link.vehicle_time_s(now)
        for m in self.members:
            if not m.own:
                bus_bridge.peer_member(m, snap, self.frame, now, self.speedup, timeout_s, self.lost_reach,
                                       self.cfg.leader_timeout_s)

    def external_obstacles(self, now: float, snap) -> tuple:
        """The config's obstacles and the bus's, as (centres, radii, velocities) lists."""
        c, r = list(self.static[0]), list(self.static[1])
        vel = [(0.0, 0.0)] * len(c)
        if snap is not None:
            news, self._bus_obstacles = bus_bridge.add_bus_obstacles(snap, self.frame, now, self._bus_obstacles,
                                                                     c, r, vel)
            for text in news:
                self.event(now, text)
        return c, r, vel

    def references(self, now: float, snap) -> tuple:
        """The formation references on the bus (usvlink.leadership.Reference) and the peers' claims of
        who leads (leader id, term), recent ones only."""
        return (bus_bridge.references(snap, self.frame, now, self.speedup, self.cfg.leader_timeout_s),
                bus_bridge.claims(snap, now, self.speedup, self.cfg.leader_timeout_s))
