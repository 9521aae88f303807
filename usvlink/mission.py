"""The mission: a pure state machine over goals, who leads, arrival, station keeping and the end.

Phases: starting -> underway -> at-goal (station keeping at the final goal); leader-lost
(the leader is not steered this tick: followers hold position where they are) and back;
stalled (the planner gave up: the run ends, every vessel to HOLD, exit status 1); the
shell's shutdown sets stopping. Waypoints are visited goal by goal.

Who leads: ``leadership`` (usvlink/leadership.py: succession, failover, terms, the slot
table), the first configured vessel in term 1; without one (a Mission made bare) always the
first vessel. ``leader_own``: this process drives the leader and may lead, so it decides the
goal and the planned formation heading; otherwise the leader's agent does, through the bus's
formation reference (:meth:`Mission.follow`).

No clock: times are mission seconds (vessel seconds since the service started), given.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from usvlink.hull import hull_circumradius
from usvlink.leadership import Leadership
from usvlink.planner.formation import resolve_stations

STATION_SETTLED_MPS = 0.5  # at the goal a vessel this slow inside the arrival radius has settled at its station
SETTLE_MIN_S = 3.0         # with position station keeping, settled no sooner than this after the arrival
SETTLE_MODE_S = 2.0        # with LOITER or HOLD station keeping: settled this long after the arrival
SETTLE_MAX_S = 60.0        # settled or not, --exit-at-goal stops this long after the arrival
STALL_STOP_REASON = "planner stalled"


class Mission:
    """The mission's state; each method returns the events it caused (texts, usually none)."""

    __slots__ = ("goals", "arrival_radius_m", "station_keeping", "slot_offsets", "station_spacing_m",
                 "station_clearance_m", "_leader_own", "leadership", "waiting_for", "led_by", "goal_index", "phase",
                 "at_final_goal", "at_goal_t_s", "formation_heading", "stop_reason", "exit_status")

    def __init__(self, goals: list, *, arrival_radius_m: float, station_keeping: str, slot_offsets: np.ndarray,
                 station_spacing_m: float = 0.0, station_clearance_m: float = 0.0, leader_own: bool = True):
        self.goals = goals  # local frame, one or more (np.ndarray [x, y])
        self.arrival_radius_m = arrival_radius_m
        self.station_keeping = station_keeping  # position | loiter | hold
        self.slot_offsets = slot_offsets
        # stations at the goal: at least this far apart, and this far from every obstacle's edge
        self.station_spacing_m = station_spacing_m
        self.station_clearance_m = station_clearance_m
        self._leader_own = leader_own
        self.leadership = None  # usvlink.leadership.Leadership, or None: the first vessel leads
        self.waiting_for: Optional[str] = None  # before the formation got under way: what it waited for
        self.led_by: Optional[tuple] = None     # (leader id, term) of the last tick under way
        self.goal_index = 0
        self.phase = "starting"
        self.at_final_goal = False
        self.at_goal_t_s: Optional[float] = None
        self.formation_heading: Optional[float] = None  # ENU rad, the planned one
        self.stop_reason: Optional[str] = None  # the mission ended the run (None: it goes on)
        self.exit_status = 0

    @classmethod
    def for_fleet(cls, cfg, goals: list, slot_offsets: np.ndarray, own_ids: Optional[set] = None) -> "Mission":
        """The mission of a FleetConfig: room at the stations for each held boat's hull anywhere in its
        hold disc (boat.hold_radius_m), two such discs the soft margin apart, and as far off obstacles;
        leadership among the config's vessels, ``own_ids`` driven by this process (default: all)."""
        reach = hull_circumradius(cfg.boat.length_m, cfg.boat.width_m) + cfg.boat.hold_wander_m
        mission = cls(goals, arrival_radius_m=cfg.mission.arrival_radius_m,
                      station_keeping=cfg.mission.station_keeping, slot_offsets=slot_offsets,
                      station_spacing_m=2.0 * reach + cfg.safety.margin_m,
                      station_clearance_m=reach + cfg.safety.margin_m)
        order = [v.id for v in cfg.vessels]
        mission.leadership = Leadership(order, set(order) if own_ids is None else set(own_ids), cfg.leader_timeout_s,
                                        startup_grace_s=cfg.startup.wait_timeout_s)
        return mission

    @property
    def goal(self) -> np.ndarray:
        return self.goals[self.goal_index]

    @property
    def leader_own(self) -> bool:
        """This process drives the leader and may lead now."""
        return self.leadership.leading if self.leadership is not None else self._leader_own

    def leader_of(self, members: list):
        """The member that leads (members in config order)."""
        if self.leadership is None:
            return members[0]
        return members[self.leadership.rank[self.leadership.leader_id]]

    def slot_of(self, m) -> Optional[int]:
        """A follower's slot (an index into the formation's slots), or None: it has none now."""
        if self.leadership is None:
            return m.index - 1
        return self.leadership.slot_of(m.id)

    def lead(self, t_s: float, members: list, references=(), claims=()) -> tuple:
        """Who leads this tick (usvlink.leadership); (events, the formation to follow or None): the
        current leader's reference when another process drives it."""
        if self.leadership is None or self.at_final_goal:  # at the goal each boat keeps its own station
            return [], None
        lead = self.leadership
        events = lead.update(t_s, members, references, self.formation_heading, self.slot_offsets, claims)
        r = lead.reference
        if lead.leading or lead.deposed or r is None or (r.leader_id, r.term) != (lead.leader_id, lead.term) \
                or members[lead.rank[r.leader_id]].own:
            return events, None
        return events, (r.goal_index, r.heading_rad, r.leader_at_goal)

    @property
    def quorum(self) -> bool:
        """A majority of the fleet is alive as this process sees it (always, without leadership)."""
        return self.leadership is None or self.leadership.quorum

    def follow(self, goal_index: int, heading_rad: float, leader_at_goal: bool, t_s: float, members,
               obstacles=None) -> list:
        """The leader's process decided the goal and the planned formation heading (its bus record)."""
        self.goal_index = min(goal_index, len(self.goals) - 1)
        self.formation_heading = heading_rad
        if leader_at_goal and goal_index >= len(self.goals) - 1 and not self.at_final_goal:
            return self.arrive(t_s, members, obstacles)
        return []

    def leader_lost(self, why: str = "leader lost") -> list:
        """The leader is not steered this tick (stale, hands-off, its process gone), or this process may
        not follow anyone (``why``: fewer than a majority alive)."""
        if self.phase == "starting" and why != "leader lost":  # not under way yet: waits for a reference, a majority
            if self.waiting_for != why:
                self.waiting_for = why
                return [f"formation waits ({why}): boats keep station where they are"]
            return []
        if self.phase != "leader-lost":
            self.phase = "leader-lost"
            return [f"{why}: followers keep station where they are"]
        return []

    def formation_runs(self) -> list:
        """The leader is steered: the formation is (again) under way. The caller clears the hold-here
        stations on "leader back"."""
        lead = self.leadership
        led_by = None if lead is None else (lead.leader_id, lead.term)
        if self.phase in ("starting", "leader-lost"):
            back = self.phase == "leader-lost"
            self.phase = "underway"
            before, self.led_by = self.led_by, led_by
            if back and led_by is not None and before is not None and before != led_by:
                return [f"formation resumes under {led_by[0]} (term {led_by[1]})"]
            if back:
                return ["leader back: formation resumes"]
        self.led_by = led_by
        return []

    def planned(self, stalled: bool, stall_reason: Optional[str]) -> list:
        """The planner's verdict on this tick: a stall ends the run (said once)."""
        if stalled and self.phase != "stalled":
            self.phase = "stalled"
            self.stop_reason = STALL_STOP_REASON
            self.exit_status = 1
            return [f"planner reports the leader stalled: {stall_reason}; the run ends, HOLD to every vessel"]
        return []

    def leader_moved(self, leader_xy, leader_at_goal: bool, t_s: float, members, obstacles=None) -> list:
        """After a formation step of our own leader: the next waypoint, or the arrival at the last."""
        d = math.hypot(leader_xy[0] - float(self.goal[0]), leader_xy[1] - float(self.goal[1]))
        if d <= self.arrival_radius_m or leader_at_goal:
            if self.goal_index < len(self.goals) - 1:
                self.goal_index += 1
                return [f"waypoint {self.goal_index} of {len(self.goals)} reached; next goal"]
            return self.arrive(t_s, members, obstacles)
        return []

    def arrive(self, t_s: float, members, obstacles=None) -> list:
        """The leader at the final goal: every vessel's station, fixed from now on (the leader's the goal,
        the others their slots turned with the planned formation heading), spread where held boats
        would not keep their distance from each other or from the ``obstacles`` (planner Obstacles, or
        None) at the slots themselves."""
        self.at_final_goal = True
        self.at_goal_t_s = t_s
        self.phase = "at-goal"
        goal = self.goals[-1]
        centres = np.zeros((0, 2)) if obstacles is None else obstacles.centres
        radii = np.zeros(0) if obstacles is None else obstacles.radii
        st = resolve_stations(goal, self.formation_heading or 0.0, self.slot_offsets, spacing_m=self.station_spacing_m,
                              obstacle_centres=centres, obstacle_radii=radii, clearance_m=self.station_clearance_m)
        leader = self.leader_of(members)
        for m in members:
            slot = None if m is leader else self.slot_of(m)
            k = 0 if m is leader else None if slot is None else slot + 1  # the goal, then the slots
            m.station_xy = None if k is None else tuple(float(a) for a in st.points[k])
        events = [f"leader at the goal: station keeping ({self.station_keeping})"]
        if st.spread > 1.0 + 1e-9:
            events.append(f"stations spread {st.spread:.2f}x about the goal: held boats keep "
                          f"{self.station_spacing_m:.1f} m apart")
        if not st.kept:
            events.append(f"stations too tight round the goal: not every one is {self.station_spacing_m:.1f} m "
                          f"from the others and {self.station_clearance_m:.1f} m from obstacles")
        return events

    def settled(self, members, t_s: float) -> bool:
        """Has the formation settled at its stations (``--exit-at-goal`` stops then)? With position
        station keeping every active vessel of ours within the arrival radius of its station and slow."""
        if not self.at_final_goal:
            return False
        waited = t_s - (self.at_goal_t_s or 0.0)
        if waited > SETTLE_MAX_S:
            return True
        if self.station_keeping != "position":
            return waited > SETTLE_MODE_S
        for m in members:
            if not m.own or m.phase != "active" or m.station_xy is None or m.xy is None:
                continue
            if math.dist(m.xy, m.station_xy) > self.arrival_radius_m \
                    or abs(m.speed) > STATION_SETTLED_MPS:  # passing through its station is not there yet
                return False
        return waited > SETTLE_MIN_S
