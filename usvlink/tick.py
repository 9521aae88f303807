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
from dataclasses import dataclass, field
from typing import Callable, Optional

import numpy as np

from usvlink import planner as planner_pkg
from usvlink import tracking
from usvlink.hull import hull_circumradius, hull_obstacle_clearance
from usvlink.planner.model import FleetState, Obstacles, PlannerParams
from usvlink.planner.params import params_from_fleet
from usvlink.steering import led_heading

LOG_DIGITS = 6            # the run log's precision (usvlink.record), which the planner's inputs are rounded to
STATION_RESEND_S = 1.0    # vessel seconds between station-keeping position targets
# a vessel is held at its station once it stops this far inside its hold disc (and steered again once it
# has drifted out of the disc): room for its drift meanwhile
HOLD_INSIDE_M = 0.5
# A rudder boat held still is kept on its hold point along its own axis, with no turn asked (hold_command):
# told to creep on at CREEP_MPS ArduRover's speed controller keeps it at 0-2 cm/s ahead; told to stop (a zero
# body-frame velocity) it backs off at 7-10 cm/s (SITL). Either alone runs away over minutes (a leader held
# creeping beside an obstacle for 270 s went 6 m into it); a position target makes it circle (7.5-7.7 m).
CREEP_MPS = 0.01
HOLD_AHEAD_M = 0.2           # past its hold point by more than this, it is stopped (it backs off); else it creeps
# ... but only above ArduRover's ATC_STOP_SPEED (its default): slower, its stop controller cuts the throttle and
# SITL's hull coasts on (from 0.09 m/s, 3 m in a minute, emulated clutter5: into a rock), where creeping is speed
# control, which brakes it to 0-2 cm/s
STOP_SPEED_MPS = 0.1
# a rudder boat's velocity target leads its heading by at most this: enough for the planned turn at steerage
# speed (0.55 rad/s at 0.5 m/s and 0.93/s of response: 34 deg); led up to 90 deg, followers of the demo fleet on
# SITL weaved at speed (heading swinging 46-98 deg and back in 5 s) and one was driven into an obstacle
UNDERWAY_LEAD_RAD = math.radians(35.0)
HOLD_SAMPLE_M = 0.02         # the spacing of the poses checked ahead of a boat for its hold point
MIN_VELOCITY_MPS = 1e-3   # slower than this the planner holds a boat still: a heading (skid), its hold point (rudder)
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
    brake_decel_mps2: float = 1.0    # how far a boat coasts before it stops (as the safety filter kept clear)
    hold_radius_m: float = 0.0       # a vessel held at its station wanders this far from it (boat.hold_radius_m)
    rudder_response_per_s: Optional[float] = None  # a rudder boat's turn rate per rad its velocity target
    #                                                points off its heading, for led velocity targets

    @classmethod
    def from_config(cls, cfg) -> "TickSetup":
        """From a FleetConfig: the planner's parameters at the control rate."""
        return cls(cfg.planner, params_from_fleet(cfg, 1.0 / cfg.control_rate_hz),
                   hull_radius(cfg.boat), cfg.steering.atc_str_ang_p,
                   cfg.safety.brake_decel_mps2 or 1.0, cfg.boat.hold_wander_m,
                   cfg.steering.rudder_response_per_s or cfg.steering.atc_str_ang_p)

    def run_out_m(self, speed: float) -> float:
        """How far a boat at ``speed`` goes on before it stops."""
        return speed * speed / (2.0 * self.brake_decel_mps2)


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
    hold_xy: Optional[tuple] = None  # a vessel held still (rudder, or not following its targets): its hold point
    holding: bool = False          # own, at the goal: held at its station (not planned)
    tracking: tracking.Tracking = field(default_factory=tracking.Tracking)  # own: does it follow its targets?
    reach: Optional[list] = None   # not steered: circles (x, y, r) where it may be (usvlink.reach); None: its hull at xy
    was_row: bool = False
    alive: bool = True             # a peer: its liveliness token is there and its bus state recent (own: always)


class PlannerMemory:
    """The planner's memory between ticks, valid for the same rows in the same order."""

    __slots__ = ("memory", "row_ids")

    def __init__(self):
        self.memory = None
        self.row_ids: Optional[tuple] = None


@dataclass(slots=True)
class TickResult:
    rows: list          # the steered members (leader first)
    planned: list       # the members in the planner step, in its rows' order (at the goal: those not holding)
    lost: list          # the members that are obstacles at their last position
    obstacles: Obstacles
    result: object      # the planner's StepResult, or None (no step this tick)
    commands: dict      # member id -> command tuple
    events: list        # the mission's, texts
    goal: np.ndarray    # the goal this tick steered to (the next one, if it was reached)
    planner_ms: Optional[float] = None
    formation: Optional[tuple] = None  # the leader's reference followed: (goal index, heading, leader at goal)


def rounded(x: float) -> float:
    """A number as the planner and the run log take it."""
    return round(float(x), LOG_DIGITS)


def hull_radius(boat) -> float:
    """A BoatConfig's hull circle: a lost vessel is an obstacle this big."""
    return rounded(hull_circumradius(boat.length_m, boat.width_m))


def rounded_pose(x: float, y: float, heading: Optional[float], speed: float):
    return (rounded(x), rounded(y)), (None if heading is None else rounded(heading)), rounded(speed)


def fleet_obstacles(setup: TickSetup, external: tuple, lost: list, adrift: tuple = ()) -> Obstacles:
    """The config's and the bus's obstacles (``external``: centres, radii, velocities as lists, rounded
    with :func:`rounded` where they come from), then every lost member: the circles where it may be
    (its ``reach``), or a hull-sized obstacle where it last was; then every member not following its
    targets (``adrift``) as one moving as it was seen to."""
    c, r, vel = external
    if lost or adrift:
        c, r, vel = list(c), list(r), list(vel)
        for m in lost:
            for x, y, radius in (m.reach or ((*m.xy, setup.hull_radius_m),)):
                c.append((x, y))
                r.append(radius)
                vel.append((0.0, 0.0))
        for m in adrift:
            c.append(m.xy)
            r.append(setup.hull_radius_m)
            vel.append((rounded(m.speed * math.cos(m.heading)), rounded(m.speed * math.sin(m.heading))))
    if not c:
        return Obstacles.empty()
    return Obstacles(np.array(c, float), np.array(r, float), np.array(vel, float))


def planner_inputs(rows: list, formation_heading: Optional[float], memory: PlannerMemory,
                   slot_of: Optional[Callable] = None) -> tuple:
    positions = np.array([m.xy for m in rows], float)
    # measured headings, not the planner's own from the last tick: a boat lags behind the course it
    # is given, and a planner turning from where it thinks the boat points weaves it from side to
    # side (and would check its next motion for contacts from the wrong heading)
    headings = np.array([m.heading for m in rows], float)
    speeds = np.array([m.speed for m in rows], float)
    theta = formation_heading if formation_heading is not None else float(headings[0])
    mem = memory.memory if tuple(m.id for m in rows) == memory.row_ids else None
    slot_ids = np.array([m.index - 1 if slot_of is None else slot_of(m) for m in rows[1:]], dtype=np.int64)
    return FleetState(positions, headings, speeds, theta, mem), slot_ids


def plan(setup: TickSetup, mission, memory: PlannerMemory, rows: list, obstacles: Obstacles,
         timer: Optional[Callable[[], float]] = None, stations: Optional[np.ndarray] = None,
         goal: Optional[np.ndarray] = None):
    """One planner step on the rows; (result, planner ms or None). ``stations``: at the goal, each row's
    fixed station (the safe planner steers to them, not to slots round a leader that wanders), and
    ``goal`` the first row's (the mission's goal when not given)."""
    state, slot_ids = planner_inputs(rows, mission.formation_heading, memory, mission.slot_of)
    mission.formation_heading = state.formation_heading
    t0 = timer() if timer is not None else 0.0
    result = planner_pkg.step(setup.planner, setup.params, state, mission.goal if goal is None else goal, obstacles,
                              slot_ids, stations)
    ms = (timer() - t0) * 1000 if timer is not None else None
    if mission.leader_own:
        mission.formation_heading = float(result.state.formation_heading)
    memory.memory = result.state.memory
    memory.row_ids = tuple(m.id for m in rows)
    return result, ms


def steer(setup: TickSetup, m: FleetMember, result, k: int, obstacles: Optional[Obstacles] = None) -> tuple:
    """Row k's planned motion: a velocity target, or, where the planner holds the boat still (turning on
    the spot or stopped), a heading-only target, led so that the autopilot's heading controller turns
    the boat as far as planned; a zero velocity would turn it north.

    A rudder boat (boat.steering: rudder) turns only under way, at its autopilot's pace: told the
    planned course, ArduRover turned SITL's boat at 2 deg/s where 32 were planned, so its velocity
    targets are led too, by the turn rate the boat really makes per radian of target error
    (steering.rudder_response_per_s: under ArduRover's stock tuning half its ATC_STR_ANG_P), at most
    UNDERWAY_LEAD_RAD ahead; held still, it could not turn to a heading, and a position target makes
    it circle back to the point (it cannot stop on it): it is kept on its hold point along its own
    axis (:func:`hold_command`)."""
    vx, vy = (float(a) for a in result.velocities[k])
    speed = math.hypot(vx, vy)
    rudder = setup.params.rudder
    if speed >= MIN_VELOCITY_MPS:
        m.hold_xy = None
        if rudder:
            course = led_heading(m.heading, math.atan2(vy, vx), float(result.wanted_headings[k]),
                                 setup.rudder_response_per_s, setup.params.dt_s, UNDERWAY_LEAD_RAD)
            return ("velocity", speed * math.cos(course), speed * math.sin(course))
        return ("velocity", vx, vy)
    if rudder:
        return hold_command(setup, m, obstacles)
    return ("heading", led_heading(m.heading, float(result.state.headings[k]), float(result.wanted_headings[k]),
                                   setup.atc_str_ang_p, setup.params.dt_s))


def hold_command(setup: TickSetup, m: FleetMember, obstacles: Optional[Obstacles] = None) -> tuple:
    """The command that holds a vessel still, of its kind: a skid boat keeps its heading (it stops and
    pivots if need be); a rudder boat is kept on its hold point (where it would stop straight ahead when
    the hold began, the same until it is planned again) along its own axis: it creeps on at CREEP_MPS,
    which ArduRover keeps at 0-2 cm/s, until it is HOLD_AHEAD_M past the point; then, if it is faster
    than STOP_SPEED_MPS, it is stopped, which backs it off, until it is back within that. Neither asks
    a turn it cannot make; both are streamed, as velocity targets expire. ``obstacles``: the hold
    point is kept where creeping on to HOLD_AHEAD_M past it keeps the hard margin (:func:`hold_point`)."""
    if not setup.params.rudder:
        return ("heading", float(m.heading))
    c, s = math.cos(m.heading), math.sin(m.heading)
    hx, hy = hold_point(setup, m, obstacles)
    past = (m.xy[0] - hx) * c + (m.xy[1] - hy) * s
    if past > HOLD_AHEAD_M and m.speed > STOP_SPEED_MPS:
        return ("stop",)
    return ("velocity", CREEP_MPS * c, CREEP_MPS * s)


def station_keep(mode: str, rows: list, commands: dict, setup: Optional[TickSetup] = None,
                 obstacles: Optional[Obstacles] = None) -> None:
    """Position targets at the stations (``mode`` "position": re-sent every STATION_RESEND_S of the
    vessel's clock; a rudder boat, given ``setup``, is held where it is instead, :func:`hold_command`,
    off ``obstacles``), or the station mode ("loiter", "hold") once."""
    for m in rows:
        if not m.own or m.station_xy is None:
            continue
        if mode == "position" and setup is not None and setup.params.rudder:
            commands[m.id] = hold_command(setup, m, obstacles)
        elif mode == "position":
            if m.vessel_t_s >= m.next_station_vt:
                m.next_station_vt = m.vessel_t_s + STATION_RESEND_S
                commands[m.id] = ("position", float(m.station_xy[0]), float(m.station_xy[1]))
        elif m.phase == "active":
            commands[m.id] = ("mode", "LOITER" if mode == "loiter" else "HOLD")


def holds_at_station(setup: TickSetup, m: FleetMember) -> bool:
    """At the goal: is the vessel held at its station rather than steered there by the planner?

    Held, it stays inside its hold disc (boat.hold_radius_m round the station; the stations keep such
    discs apart and off obstacles): a skid boat by position targets at its station, which it drives to
    in a straight line, with no avoidance, and holds within about a metre (SITL); a rudder boat by
    stopping where it is (:func:`hold_command`), as a position target makes it circle. So it is held
    only once its run-out ends HOLD_INSIDE_M inside that disc, and steered again by the planner once it
    has drifted out of it. A peer (another process's vessel) counts as held whenever it is inside its
    disc."""
    d = math.dist(m.xy, m.station_xy)
    if not m.own:
        return d <= setup.hold_radius_m
    if m.holding:
        m.holding = d <= setup.hold_radius_m
    elif d + setup.run_out_m(m.speed) <= setup.hold_radius_m - HOLD_INSIDE_M:
        m.holding = True
        m.hold_xy = None               # a rudder boat's hold point: where it stops from here
        m.next_station_vt = -math.inf  # its first position target now
    return m.holding


def hold_discs(setup: TickSetup, obstacles: Obstacles, held: list) -> Obstacles:
    """The obstacles, and every held vessel's hold disc (its hull round anywhere in its disc)."""
    if not held:
        return obstacles
    c = np.array([m.station_xy for m in held], float)
    r = np.full(len(held), setup.hull_radius_m + setup.hold_radius_m)
    return Obstacles(np.concatenate([obstacles.centres.reshape(-1, 2), c]), np.concatenate([obstacles.radii, r]),
                     np.concatenate([obstacles.velocities.reshape(-1, 2), np.zeros((len(held), 2))]))


def control_tick(setup: TickSetup, mission, memory: PlannerMemory, members: list, external: tuple, t_s: float,
                 formation: Optional[tuple] = None, timer: Optional[Callable[[], float]] = None,
                 references: tuple = (), claims=()) -> TickResult:
    """One control tick. ``references``: the formation references (usvlink.leadership.Reference) heard
    on the bus and the peers' ``claims`` of who leads ((leader id, term) each), from which the mission's
    leadership decides who leads and what to follow;
    ``formation``: (goal index, formation heading ENU rad, leader at goal) to follow as given (a run log
    of a follower process replayed); ``timer`` (perf_counter) times the planner step when given."""
    events: list = judge_tracking(members)
    said, followed = mission.lead(t_s, members, references, claims)
    events += said
    formation = formation if followed is None else followed
    leader = mission.leader_of(members)
    adrift = [m for m in members if m.own and m.status == ROW and not m.tracking.following]
    # a steered follower without a slot (back, and the leader has not given it one yet) is held: an obstacle
    unslotted = [m for m in members if m.status == ROW and m is not leader and m not in adrift
                 and mission.slot_of(m) is None]
    rows = [m for m in members if m.status == ROW and m not in adrift and m not in unslotted]
    if leader in rows:
        rows.remove(leader)
        rows.insert(0, leader)
    lost = [m for m in members if m.status != ROW and m.status != UNKNOWN]
    obstacles = fleet_obstacles(setup, external, lost + unslotted, adrift)
    # what a held boat keeps off, the config's and the bus's obstacles (the planner keeps the boats apart):
    # fleet_obstacles puts them first
    n_rocks = len(external[1])
    rocks = Obstacles(obstacles.centres[:n_rocks], obstacles.radii[:n_rocks], obstacles.velocities[:n_rocks])
    commands: dict = {m.id: hold_at_stopping_point(setup, m, rocks) for m in adrift}
    for m in unslotted:
        if m.own:
            commands[m.id] = hold_command(setup, m, rocks)
    result = None
    planner_ms = None
    planned: list = []
    if formation is not None:
        events += mission.follow(*formation, t_s, members, obstacles)
    goal = mission.goal
    if mission.at_final_goal:
        if mission.station_keeping == "position":
            placed = [m for m in rows if m.station_xy is not None]
            held = [m for m in placed if holds_at_station(setup, m)]
            planned = [m for m in placed if m not in held]
            if planned:
                # the rest are steered to their stations round obstacles and the held vessels' discs: the
                # first of them plans as the leader does, its station its goal
                stations = np.array([m.station_xy for m in planned], float)
                result, planner_ms = plan(setup, mission, memory, planned, hold_discs(setup, obstacles, held),
                                          timer, stations, goal=stations[0])
                events += mission.planned(bool(result.stalled), result.stall_reason)
                for k, m in enumerate(planned):
                    if m.own:
                        commands[m.id] = steer(setup, m, result, k, rocks)
            station_keep("position", held, commands, setup, rocks)
        else:
            station_keep(mission.station_keeping, rows, commands)
    elif not rows or rows[0] is not leader or not mission.quorum or not (mission.leader_own or formation is not None):
        # no leader steered, none to follow (a new leader's reference still to come), or no majority
        events += mission.leader_lost("fewer than a majority alive" if not mission.quorum else
                                      f"no word from {leader.id} yet" if leader.status == UNKNOWN else
                                      "leader lost" if not rows or rows[0] is not leader else
                                      f"{leader.id} listens to the bus before it leads" if leader.own else
                                      f"no formation reference from {leader.id} yet")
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
        planned = rows
        result, planner_ms = plan(setup, mission, memory, rows, obstacles, timer)
        events += mission.planned(bool(result.stalled), result.stall_reason)
        for k, m in enumerate(rows):
            if m.own:
                commands[m.id] = steer(setup, m, result, k, rocks)
                # (a skid boat the planner gives no speed turns on the spot: it is not held)
                held = setup.params.rudder and float(np.hypot(*result.velocities[k])) < MIN_VELOCITY_MPS
                said = tracking.held_by_planner(m.tracking, m.id, m.vessel_t_s, held)
                if said is not None:
                    events.append(said)
        if mission.leader_own and mission.stop_reason is None:
            events += mission.leader_moved(leader.xy, bool(result.leader_at_goal), t_s, members, obstacles)
    for m in lost:
        if m.own and m.status == UNCERTAIN:  # in doubt where it is: held, not steered into the others
            commands[m.id] = hold_command(setup, m, rocks)
    for m in members:
        m.was_row = m.status == ROW
        if m.own:
            tracking.sent(m.tracking, commands.get(m.id))
    return TickResult(rows, planned, lost, obstacles, result, commands, events, goal, planner_ms, formation)


def member_slots(members: list, planned: list, result, at_goal: bool) -> list:
    """(member, xy) of where each member should be now: its planned row's slot, and at the goal every
    member's station (the planner's first row there has its own step as its slot)."""
    out = {}
    if result is not None:
        for k, m in enumerate(planned):
            out[m.index] = (m, tuple(result.slots[k]))
    if at_goal:
        for m in members:
            if m.station_xy is not None:
                out[m.index] = (m, m.station_xy)
    return list(out.values())


def judge_tracking(members: list) -> list:
    """Each own steered vessel's motion against the target it was sent (usvlink.tracking); the events."""
    events = []
    for m in members:
        if not m.own:
            continue
        if m.status != ROW:
            m.tracking = tracking.Tracking()  # judged afresh once it is steered again
            continue
        said = tracking.observe(m.tracking, m.id, m.vessel_t_s, m.speed, m.heading)
        if said is not None:
            events.append(said)
            m.hold_xy = None  # held from where it is now / planned afresh
    return events


def hold_point(setup: TickSetup, m: FleetMember, obstacles: Optional[Obstacles] = None) -> tuple:
    """Where a vessel held still is held: where it stops straight ahead when the hold begins, the same
    point until it is planned again; given ``obstacles``, far enough short of where its hull would come
    within the hard margin of one that creeping on to HOLD_AHEAD_M past the point still leaves
    HOLD_AHEAD_M to that margin (the point is behind the boat if it is that close already, and the boat
    is backed off). A rudder boat held creeping with its bow at an obstacle's margin went on into it
    (emulated clutter9: 0.85 m into a rock in 100 s)."""
    if m.hold_xy is None:
        ahead = setup.run_out_m(m.speed)
        if obstacles is not None and len(obstacles.radii):
            reach = ahead + 2.0 * HOLD_AHEAD_M
            ahead = min(ahead, clear_ahead_m(setup, m.xy, m.heading, obstacles, reach) - 2.0 * HOLD_AHEAD_M)
        m.hold_xy = (m.xy[0] + ahead * math.cos(m.heading), m.xy[1] + ahead * math.sin(m.heading))
    return m.hold_xy


def clear_ahead_m(setup: TickSetup, xy: tuple, heading: float, obstacles: Obstacles, reach_m: float) -> float:
    """How far (up to ``reach_m``) a hull can go straight ahead from ``xy`` keeping the hard margin from
    every obstacle (0 when it does not keep it here)."""
    p = setup.params
    margin = p.safety.hard_margin_m
    centres, radii = obstacles.centres.reshape(-1, 2), obstacles.radii
    near = np.hypot(*(centres - np.asarray(xy, float)).T) - radii <= reach_m + setup.hull_radius_m + margin
    if not near.any():
        return reach_m
    s = np.arange(0.0, reach_m + HOLD_SAMPLE_M, HOLD_SAMPLE_M)
    poses = np.asarray(xy, float) + s[:, None] * np.array([math.cos(heading), math.sin(heading)])
    gap = hull_obstacle_clearance(poses, np.full(len(s), heading), p.boat_length_m, p.boat_width_m,
                                  centres[near], radii[near]).min(axis=1)
    bad = np.flatnonzero(gap < margin)
    return reach_m if not len(bad) else float(s[bad[0] - 1]) if bad[0] > 0 else 0.0


def hold_at_stopping_point(setup: TickSetup, m: FleetMember, obstacles: Optional[Obstacles] = None) -> tuple:
    """A position target at its hold point (a vessel that does not follow velocity targets)."""
    x, y = hold_point(setup, m, obstacles)
    return ("position", float(x), float(y))


def warm_up(setup: TickSetup, mission, memory: PlannerMemory, members: list, external: tuple) -> None:
    """One planner step on the fleet as it is, the result thrown away and nothing changed (the planner
    is pure): the first real tick would otherwise pay for imports and cold caches (about 20 ms)."""
    rows = [m for m in members if m.status == ROW]
    if rows:
        lost = [m for m in members if m.status != ROW and m.status != UNKNOWN]
        state, slot_ids = planner_inputs(rows, mission.formation_heading, memory, mission.slot_of)
        planner_pkg.step(setup.planner, setup.params, state, mission.goal, fleet_obstacles(setup, external, lost),
                         slot_ids)
