"""Station keeping at the goal: stations that keep held boats apart and off obstacles
(usvlink.planner.formation.resolve_stations, Mission.for_fleet), and the tick that holds a vessel
at its station only once it can get there in a straight line inside its hold disc, steering the
rest round the held vessels' discs (usvlink.tick.control_tick)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from hypothesis import given, settings, strategies as st

from usvlink.config import load_fleet
from usvlink.hull import hull_circumradius
from usvlink.mission import Mission
from usvlink.planner.formation import resolve_stations, world_slots
from usvlink.tick import CREEP_MPS, HOLD_INSIDE_M, ROW, FleetMember, PlannerMemory, TickSetup, control_tick

DATA = Path(__file__).resolve().parent / "data" / "replay"
WEDGE = np.array([[-4.0, 4.0], [-4.0, -4.0], [-8.0, 8.0], [-8.0, -8.0]])
NONE = (np.zeros((0, 2)), np.zeros(0))


def gaps(points: np.ndarray) -> np.ndarray:
    i, j = np.triu_indices(len(points), 1)
    return np.linalg.norm(points[i] - points[j], axis=1)


def test_slots_that_leave_room_for_the_hold_discs_are_the_stations():
    st_ = resolve_stations(np.array([10.0, 5.0]), 0.3, WEDGE, spacing_m=5.0, obstacle_centres=NONE[0],
                           obstacle_radii=NONE[1], clearance_m=3.0)
    assert st_.kept and st_.spread == 1.0
    assert np.allclose(st_.points[0], (10.0, 5.0))
    assert np.allclose(st_.points[1:], world_slots(np.array([10.0, 5.0]), 0.3, WEDGE))


def test_a_formation_too_tight_for_held_boats_is_grown_about_the_goal_keeping_its_shape():
    goal = np.array([0.0, 0.0])
    st_ = resolve_stations(goal, 0.0, WEDGE, spacing_m=8.0, obstacle_centres=NONE[0], obstacle_radii=NONE[1],
                           clearance_m=3.0)
    assert st_.kept and math.isclose(st_.spread, 8.0 / math.hypot(4.0, 4.0))
    assert np.allclose(st_.points[1:], WEDGE * st_.spread)  # the same shape, larger
    assert gaps(st_.points).min() >= 8.0 - 1e-6


def test_a_station_beside_an_obstacle_moves_off_it_and_the_others_keep_their_distance():
    goal = np.array([0.0, 0.0])
    # an obstacle on the first follower's slot (-4, 4)
    st_ = resolve_stations(goal, 0.0, WEDGE, spacing_m=5.0, obstacle_centres=np.array([[-4.5, 4.5]]),
                           obstacle_radii=np.array([1.5]), clearance_m=3.0)
    assert st_.kept
    assert np.linalg.norm(st_.points - (-4.5, 4.5), axis=1).min() >= 4.5 - 1e-6
    assert gaps(st_.points).min() >= 5.0 - 1e-6
    assert np.allclose(st_.points[0], goal)  # the leader's station stays the goal, clear of it


def test_water_too_tight_for_the_stations_is_said_not_hidden():
    # the goal in a pocket: a ring of obstacles 10 m out keeps every station within 4 m of the goal, no room
    # for five discs 5 m apart
    ring = np.array([[10.0 * math.cos(a), 10.0 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)])
    st_ = resolve_stations(np.zeros(2), 0.0, WEDGE, spacing_m=5.0, obstacle_centres=ring,
                           obstacle_radii=np.full(16, 3.0), clearance_m=3.0)
    assert not st_.kept
    assert (np.linalg.norm(st_.points[1:], axis=1) < 16.0).all()  # none leapt out of the pocket


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(-15, 15), st.floats(-15, 15)), min_size=1, max_size=7),
       st.lists(st.tuples(st.floats(-30, 30), st.floats(-30, 30), st.floats(0.5, 4.0)), max_size=4),
       st.floats(-math.pi, math.pi), st.floats(3.0, 8.0))
def test_stations_said_kept_keep_every_spacing_and_clearance(offsets, obstacles, heading, spacing):
    offsets = np.array(offsets, float)
    obs = np.array(obstacles, float).reshape(-1, 3)
    clearance = spacing / 2
    st_ = resolve_stations(np.zeros(2), heading, offsets, spacing_m=spacing, obstacle_centres=obs[:, :2],
                           obstacle_radii=obs[:, 2], clearance_m=clearance)
    assert len(st_.points) == len(offsets) + 1 and np.isfinite(st_.points).all()
    if st_.kept:
        assert gaps(st_.points).min() >= spacing - 1e-5
        if len(obs):
            d = np.linalg.norm(st_.points[:, None, :] - obs[None, :, :2], axis=-1) - obs[None, :, 2]
            assert d.min() >= clearance - 1e-5


def test_the_fleets_mission_asks_room_for_two_hold_discs_and_the_soft_margin():
    cfg = load_fleet(DATA / "fleet.yaml")
    m = Mission.for_fleet(cfg, [np.zeros(2)], np.zeros((2, 2)))
    reach = hull_circumradius(cfg.boat.length_m, cfg.boat.width_m) + cfg.boat.hold_wander_m
    assert math.isclose(m.station_spacing_m, 2 * reach + cfg.safety.margin_m)
    assert math.isclose(m.station_clearance_m, reach + cfg.safety.margin_m)


def test_the_arrival_says_when_the_stations_were_spread():
    m = Mission([np.zeros(2)], arrival_radius_m=2.0, station_keeping="position", slot_offsets=WEDGE,
                station_spacing_m=8.0, station_clearance_m=4.0)
    m.formation_heading = 0.0
    ms = [FleetMember(i, f"usv{i}", True) for i in range(5)]
    events = m.arrive(1.0, ms)
    assert events[0] == "leader at the goal: station keeping (position)"
    assert events[1].startswith("stations spread 1.41x about the goal")
    assert gaps(np.array([v.station_xy for v in ms])).min() >= 8.0 - 1e-6


# ---------------------------------------------------------------- the tick at the goal

def at_the_goal(cfg, positions):
    """Three own vessels, the leader's arrival done: stations set, each vessel at ``positions``."""
    setup = TickSetup.from_config(cfg)
    mission = Mission.for_fleet(cfg, [np.array([14.0, 16.0])], setup.params.slot_offsets)
    members = [FleetMember(i, f"usv{i}", True, heading=math.pi / 4, status=ROW, phase="active", vessel_t_s=10.0)
               for i in range(3)]
    mission.formation_heading = math.pi / 4
    mission.arrive(5.0, members, None)
    for m, xy in zip(members, positions):
        m.xy = xy(m.station_xy) if callable(xy) else xy
    return setup, mission, PlannerMemory(), members


def test_a_vessel_is_held_only_once_its_run_out_ends_inside_its_hold_disc():
    cfg = load_fleet(DATA / "fleet.yaml")
    r = cfg.boat.hold_wander_m
    setup, mission, memory, members = at_the_goal(cfg, [lambda s: s, lambda s: (s[0] - (r - HOLD_INSIDE_M - 0.1), s[1]),
                                                         lambda s: (s[0] - (r - HOLD_INSIDE_M - 0.1), s[1])])
    members[2].speed = 1.0  # 0.5 m of run-out: it would coast out of its disc
    tr = control_tick(setup, mission, memory, members, ([], [], []), 6.0)
    assert tr.commands["usv0"] == ("position", *members[0].station_xy)
    assert tr.commands["usv1"] == ("position", *members[1].station_xy)
    assert members[1].holding and not members[2].holding
    assert tr.planned == [members[2]] and tr.commands["usv2"][0] in ("velocity", "heading", "position")
    assert tr.commands["usv2"] != ("position", *members[2].station_xy)
    # a held vessel that has drifted about inside its disc stays held; out of it, it is steered again
    members[1].xy = (members[1].station_xy[0] + r - 0.1, members[1].station_xy[1])
    tr = control_tick(setup, mission, memory, members, ([], [], []), 6.05)
    assert members[1].holding and members[1] not in tr.planned
    members[1].xy = (members[1].station_xy[0] + r + 0.1, members[1].station_xy[1])
    tr = control_tick(setup, mission, memory, members, ([], [], []), 6.1)
    assert not members[1].holding and members[1] in tr.planned


def test_a_vessel_steered_to_its_station_keeps_out_of_the_held_vessels_discs():
    """usv2 starts beyond usv1's station, which lies on its straight way home; usv1 is held there. Moved as
    commanded (the planner's kinematic model) it goes round usv1's disc to its own station."""
    cfg = load_fleet(DATA / "fleet.yaml")
    setup, mission, memory, members = at_the_goal(cfg, [lambda s: s, lambda s: s, None])
    s1, s2 = np.array(members[1].station_xy), np.array(members[2].station_xy)
    start = s1 + (s1 - s2) / np.linalg.norm(s1 - s2) * 6.0  # 6 m beyond usv1's station, away from its own
    members[2].xy, members[2].heading = tuple(start), math.atan2(*(s2 - start)[::-1])
    disc = setup.hull_radius_m + setup.hold_radius_m
    dt = setup.params.dt_s
    closest = math.inf
    for k in range(600):
        tr = control_tick(setup, mission, memory, members, ([], [], []), 6.0 + k * dt)
        for m in members:
            m.vessel_t_s += dt
        if members[2].holding:
            break
        kind, *cmd = tr.commands["usv2"]
        if kind == "velocity":
            vx, vy = cmd
            m2 = members[2]
            m2.xy = (m2.xy[0] + vx * dt, m2.xy[1] + vy * dt)
            m2.speed = math.hypot(vx, vy)
            if m2.speed > 1e-9:
                m2.heading = math.atan2(vy, vx)
        elif kind == "heading":
            members[2].heading, members[2].speed = cmd[0], 0.0
        closest = min(closest, math.dist(members[2].xy, s1) - setup.hull_radius_m)
    assert members[2].holding, "never reached its station"
    assert closest >= disc - 0.05  # its circle never inside the held vessel's disc (less the sampling slack)


def test_a_rudder_boat_is_held_on_its_hold_point_along_its_axis_not_by_a_position_target():
    """SITL's motorboat given a position target where it stands circles back to it (7.5-7.7 m out at up to
    1.4 m/s). Held at its station it is kept on its hold point along its own axis: it creeps on at 1 cm/s
    (ArduRover keeps that at 0-2 cm/s) until it is 0.2 m past the point, then it is stopped (a zero velocity
    in its own frame, which ArduRover answers by backing off at a few cm/s); no turn is ever asked."""
    import dataclasses
    cfg = load_fleet(DATA / "fleet.yaml")
    cfg = dataclasses.replace(cfg, boat=dataclasses.replace(cfg.boat, steering="rudder"))
    assert cfg.boat.hold_wander_m == 2.0
    setup, mission, memory, members = at_the_goal(cfg, [lambda s: s, lambda s: s, lambda s: (s[0] + 0.5, s[1])])
    for m, h in zip(members, (0.3, 1.0, -2.0)):
        m.heading = h
    members[1].speed = 1.0  # 0.5 m of run-out: its hold point is half a metre ahead
    tr = control_tick(setup, mission, memory, members, ([], [], []), 6.0)
    assert tr.planned == [] and all(m.holding for m in members)
    for m in members:
        kind, vx, vy = tr.commands[m.id]
        assert kind == "velocity" and math.isclose(math.hypot(vx, vy), CREEP_MPS)
        assert math.isclose(math.atan2(vy, vx), m.heading, abs_tol=1e-9)
    m1 = members[1]
    hold = m1.hold_xy
    for ahead, want in ((0.6, "velocity"), (0.69, "velocity"), (0.71, "stop"), (1.5, "stop")):
        m1.xy = (m1.station_xy[0] + ahead * math.cos(1.0), m1.station_xy[1] + ahead * math.sin(1.0))
        cmd = control_tick(setup, mission, memory, members, ([], [], []), 6.1).commands["usv1"]
        assert cmd[0] == want and m1.hold_xy == hold, (ahead, cmd)  # the point stays where it was set
    # streamed every tick (velocity targets time out after GUID_TIMEOUT), not once a second
    assert set(control_tick(setup, mission, memory, members, ([], [], []), 6.2).commands) == {"usv0", "usv1", "usv2"}
