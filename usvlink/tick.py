"""One control tick as a function: the fleet's rows, the planner's step, each vessel's command.

Inputs alone: the fleet members as the shell observed them at the tick (position,
heading and speed carried to now, whether each is steered, the vessel's clock), the
obstacles from outside the fleet (the config's and the bus's), the mission and the
planner's memory from the tick before. Out: a :class:`TickResult` with the commands
(``("velocity", vx, vy)``, ``("heading", rad)`` led for the autopilot (usvlink/steering.py),
``("position", x, y)`` at a station, ``("mode", "LOITER" | "HOLD")``), the planner's result
and the mission's events. Nothing is sent here, nor read: a recorded run (its run.jsonl)
replays through :func:`control_tick` to the same commands (tests/test_tick_replay.py).

The planner is given numbers as the run log records them (micrometre, microradian), so
the log holds exactly what it planned from.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Optional

import numpy as np

from usvlink import planner as planner_pkg
from usvlink.hull import hull_circumradius
from usvlink.planner.model import FleetState, Obstacles, PlannerParams
from usvlink.planner.params import params_from_fleet
from usvlink.steering import led_heading

LOG_DIGITS = 6            # the run log's precision (usvlink.record), which the planner's inputs are rounded to
STATION_RESEND_S = 1.0    # vessel seconds between station-keeping position targets
# a position target is driven to in a straight line (no avoidance): only this close to the station;
# farther away the planner keeps steering the vessel there (LOIT_RADIUS 2 m plus a metre)
STATION_NEAR_M = 3.0
MIN_VELOCITY_MPS = 1e-3   # slower than this the planner holds a boat still: a heading (skid) or its stopping point (rudder)
ROW = "row"
UNKNOWN = "unknown"       # neither steered nor an obstacle (no position, or a peer we have not heard of)
UNCERTAIN = "uncertain"   # ours, its position in doubt (usvlink.position_check): held, an obstacle where it may be


@dataclass(frozen=True)
class TickSetup:
    """What every tick needs from the config."""

    planner: str
    params: PlannerParams
    hull_radius_m: float             # a lost vessel is an obstacle this big
    atc_str_ang_p: Optional[float]   # the boats' ATC_STR_ANG_P, for led headings (None: not led)
    brake_decel_mps2: float = 1.0    # where a held rudder boat stops (the run-out the safety filter kept clear)

    @classmethod
    def from_config(cls, cfg) -> "TickSetup":
        """From a FleetConfig: the planner's parameters at the control rate."""
        return cls(cfg.planner, params_from_fleet(cfg, 1.0 / cfg.control_rate_hz),
                   hull_radius(cfg.boat), cfg.steering.atc_str_ang_p,
                   cfg.safety.brake_decel_mps2 or 1.0)


@dataclass(eq=False, slots=True)  # one per configured vessel, leader first; compared by identity
class FleetMember:
    """One vessel as the tick sees it. The shell sets the inputs before each tick; the tick keeps the
    station state."""

    index: int
    id: str
    own: bool                      # driven by this process (else a peer's, known from the bus)
    xy: Optional[tuple] = None     # local m, as of the tick (a lost vessel: where it last was)
    heading: float = 0.0           # ENU rad, measured
    speed: float = 0.0
    status: str = UNKNOWN          # "row": steered this tick; else why it is an obstacle at xy
    phase: str = "waiting"         # own: its VesselRules phase ("active": not yet in a station mode)
    vessel_t_s: float = 0.0        # own: the vessel's clock at the tick
    station_xy: Optional[tuple] = None
    next_station_vt: float = -math.inf
    hold_xy: Optional[tuple] = None  # a rudder boat the planner holds still: where it holds, until it moves
    reach: Optional[list] = None   # not steered: circles (x, y, r) where it may be (usvlink.reach); None: its hull at xy
    was_row: bool = False


class PlannerMemory:
    """The planner's memory between ticks, valid for the same rows in the same order."""

    __slots__ = ("memory", "row_ids")

    def __init__(self):
        self.memory = None
        self.row_ids: Optional[tuple] = None


@dataclass(slots=True)
class TickResult:
    rows: list          # the members in the planner step (leader first)
    lost: list          # the members that are obstacles at their last position
    obstacles: Obstacles
    result: object      # the planner's StepResult, or None (no step this tick)
    commands: dict      # member id -> command tuple
    events: list        # the mission's, texts
    goal: np.ndarray    # the goal this tick steered to (the next one, if it was reached)
    planner_ms: Optional[float] = None


def rounded(x: float) -> float:
    """A number as the planner and the run log take it."""
    return round(float(x), LOG_DIGITS)


def hull_radius(boat) -> float:
    """A BoatConfig's hull circle: a lost vessel is an obstacle this big."""
    return rounded(hull_circumradius(boat.length_m, boat.width_m))


def rounded_pose(x: float, y: float, heading: Optional[float], speed: float):
    return (rounded(x), rounded(y)), (None if heading is None else rounded(heading)), rounded(speed)


def fleet_obstacles(setup: TickSetup, external: tuple, lost: list) -> Obstacles:
    """The config's and the bus's obstacles (``external``: centres, radii, velocities as lists, rounded
    with :func:`rounded` where they come from), then every lost member: the circles where it may be
    (its ``reach``), or a hull-sized obstacle where it last was."""
    c, r, vel = external
    if lost:
        c, r, vel = list(c), list(r), list(vel)
        for m in lost:
            for x, y, radius in (m.reach or ((*m.xy, setup.hull_radius_m),)):
                c.append((x, y))
                r.append(radius)
                vel.append((0.0, 0.0))
    if not c:
        return Obstacles.empty()
    return Obstacles(np.array(c, float), np.array(r, float), np.array(vel, float))


def planner_inputs(rows: list, formation_heading: Optional[float], memory: PlannerMemory) -> tuple:
    positions = np.array([m.xy for m in rows], float)
    # measured headings, not the planner's own from the last tick: a boat lags behind the course it
    # is given, and a planner turning from where it thinks the boat points weaves it from side to
    # side (and would check its next motion for contacts from the wrong heading)
    headings = np.array([m.heading for m in rows], float)
    speeds = np.array([m.speed for m in rows], float)
    theta = formation_heading if formation_heading is not None else float(headings[0])
    mem = memory.memory if tuple(m.id for m in rows) == memory.row_ids else None
    slot_ids = np.array([m.index - 1 for m in rows[1:]], dtype=np.int64)
    return FleetState(positions, headings, speeds, theta, mem), slot_ids


def plan(setup: TickSetup, mission, memory: PlannerMemory, rows: list, obstacles: Obstacles,
         timer: Optional[Callable[[], float]] = None, stations: Optional[np.ndarray] = None):
    """One planner step on the rows; (result, planner ms or None). ``stations``: at the goal, each row's
    fixed station (the safe planner steers to them, not to slots round a leader that wanders)."""
    state, slot_ids = planner_inputs(rows, mission.formation_heading, memory)
    mission.formation_heading = state.formation_heading
    t0 = timer() if timer is not None else 0.0
    result = planner_pkg.step(setup.planner, setup.params, state, mission.goal, obstacles, slot_ids, stations)
    ms = (timer() - t0) * 1000 if timer is not None else None
    if mission.leader_own:
        mission.formation_heading = float(result.state.formation_heading)
    memory.memory = result.state.memory
    memory.row_ids = tuple(m.id for m in rows)
    return result, ms


def steer(setup: TickSetup, m: FleetMember, result, k: int) -> tuple:
    """Row k's planned motion: a velocity target, or, where the planner holds the boat still (turning on
    the spot or stopped), a heading-only target, led so that the autopilot's heading controller turns
    the boat as far as planned; a zero velocity would turn it north.

    A rudder boat (boat.steering: rudder) turns only under way, at its autopilot's pace: told the
    planned course, ArduRover turned SITL's boat at 2 deg/s where 32 were planned, so its velocity
    targets are led too; and held still it could not turn to a heading, nor does a zero speed hold it
    (it coasts, and its loiter wanders): it holds the point where it stops straight ahead with a
    position target, the same point until the planner moves it again."""
    vx, vy = (float(a) for a in result.velocities[k])
    speed = math.hypot(vx, vy)
    rudder = setup.params.rudder
    if speed >= MIN_VELOCITY_MPS:
        m.hold_xy = None
        if rudder:
            course = led_heading(m.heading, math.atan2(vy, vx), float(result.wanted_headings[k]),
                                 setup.atc_str_ang_p, setup.params.dt_s)
            return ("velocity", speed * math.cos(course), speed * math.sin(course))
        return ("velocity", vx, vy)
    if rudder:
        return held(setup, m)
    return ("heading", led_heading(m.heading, float(result.state.headings[k]), float(result.wanted_headings[k]),
                                   setup.atc_str_ang_p, setup.params.dt_s))


def hold_command(setup: TickSetup, xy: tuple, heading: float, speed: float) -> tuple:
    """The safe command of a boat's kind, to hold it still where it is: a rudder boat the point where it
    stops straight ahead (a position target), a skid boat its heading (it stops and keeps pointing there)."""
    if setup.params.rudder:
        run_out = speed * speed / (2.0 * setup.brake_decel_mps2)
        return ("position", float(xy[0] + run_out * math.cos(heading)), float(xy[1] + run_out * math.sin(heading)))
    return ("heading", float(heading))


def held(setup: TickSetup, m: FleetMember) -> tuple:
    """:func:`hold_command` for a member; a rudder boat's point stays the same until it is steered again."""
    if setup.params.rudder:
        if m.hold_xy is None:
            m.hold_xy = hold_command(setup, m.xy, m.heading, m.speed)[1:]
        return ("position", float(m.hold_xy[0]), float(m.hold_xy[1]))
    return hold_command(setup, m.xy, m.heading, m.speed)


def station_keep(mode: str, rows: list, commands: dict) -> None:
    """Position targets at the stations (``mode`` "position": re-sent every STATION_RESEND_S of the
    vessel's clock), or the station mode ("loiter", "hold") once."""
    for m in rows:
        if not m.own or m.station_xy is None:
            continue
        if mode == "position":
            if m.vessel_t_s >= m.next_station_vt:
                m.next_station_vt = m.vessel_t_s + STATION_RESEND_S
                commands[m.id] = ("position", float(m.station_xy[0]), float(m.station_xy[1]))
        elif m.phase == "active":
            commands[m.id] = ("mode", "LOITER" if mode == "loiter" else "HOLD")


def control_tick(setup: TickSetup, mission, memory: PlannerMemory, members: list, external: tuple, t_s: float,
                 formation: Optional[tuple] = None, timer: Optional[Callable[[], float]] = None) -> TickResult:
    """One control tick. ``formation``: (goal index, formation heading ENU rad, leader at goal) from the
    leader's process when another process drives the leader; ``timer`` (perf_counter) times the
    planner step when given."""
    rows = [m for m in members if m.status == ROW]
    lost = [m for m in members if m.status != ROW and m.status != UNKNOWN]
    obstacles = fleet_obstacles(setup, external, lost)
    commands: dict = {}
    events: list = []
    result = None
    planner_ms = None
    leader = members[0]
    if formation is not None:
        events += mission.follow(*formation, t_s, members)
    goal = mission.goal
    if mission.at_final_goal:
        far = []
        if mission.station_keeping == "position" and rows and rows[0] is leader:
            far = [m for m in rows if m.own and m.station_xy is not None and m.xy is not None
                   and math.dist(m.xy, m.station_xy) > STATION_NEAR_M]
        if far:  # still on its way to its station: the planner steers it round obstacles, to the station
            stations = np.array([m.station_xy if m.station_xy is not None else m.xy for m in rows], float)
            result, planner_ms = plan(setup, mission, memory, rows, obstacles, timer, stations)
            events += mission.planned(bool(result.stalled), result.stall_reason)
            for k, m in enumerate(rows):
                if m in far:
                    commands[m.id] = steer(setup, m, result, k)
                    m.next_station_vt = -math.inf  # a position target as soon as it is near
        station_keep(mission.station_keeping, [m for m in rows if m not in far], commands)
    elif not rows or rows[0] is not leader:
        events += mission.leader_lost()
        for m in rows:
            if m.own and m.station_xy is None:
                m.station_xy = m.xy
        station_keep("position", rows, commands)  # where they are
    else:
        back = mission.formation_runs()
        if back:
            events += back
            for m in rows:
                m.station_xy = None
        result, planner_ms = plan(setup, mission, memory, rows, obstacles, timer)
        events += mission.planned(bool(result.stalled), result.stall_reason)
        for k, m in enumerate(rows):
            if m.own:
                commands[m.id] = steer(setup, m, result, k)
        if leader.own and mission.stop_reason is None:
            events += mission.leader_moved(leader.xy, bool(result.leader_at_goal), t_s, members)
    for m in lost:
        if m.own and m.status == UNCERTAIN:  # in doubt where it is: held, not steered into the others
            commands[m.id] = held(setup, m)
    for m in members:
        m.was_row = m.status == ROW
    return TickResult(rows, lost, obstacles, result, commands, events, goal, planner_ms)


def warm_up(setup: TickSetup, mission, memory: PlannerMemory, members: list, external: tuple) -> None:
    """One planner step on the fleet as it is, the result thrown away and nothing changed (the planner
    is pure): the first real tick would otherwise pay for imports and cold caches (about 20 ms)."""
    rows = [m for m in members if m.status == ROW]
    if rows:
        lost = [m for m in members if m.status != ROW and m.status != UNKNOWN]
        state, slot_ids = planner_inputs(rows, mission.formation_heading, memory)
        planner_pkg.step(setup.planner, setup.params, state, mission.goal, fleet_obstacles(setup, external, lost),
                         slot_ids)
