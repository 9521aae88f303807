"""planner: safe at the goal (issue 13 item 2): stations of its own resolved against obstacles and each other
and assigned to the followers where they are, a final approach that cannot dither, a filter that lets a boat
go straight on when every turn is refused, room to turn that lets a boat pass a neighbour abeam; and the
extended generator's seeds that used to fail, settled with no contact."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings as hsettings, strategies as st

from usvlink.config import FormationConfig, LimitsConfig, PointConfig, PoseConfig, ScenarioConfig
from usvlink.hull import hull_circumradius
from usvlink.planner import FleetState, Obstacles, initial_state, step
from usvlink.planner.formation import formation_offsets, world_slots
from usvlink.planner.params import params_from_scenario
from usvlink.planner.safe import (FINAL_APPROACH_M, Room, final_approach, own_stations, room_to_turn_cap, settings,
                                  speed_factor)
from usvlink.planner.safety import SAMPLE_TOLERANCE_M

LIMITS = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15.0)
R = hull_circumradius(1.0, 0.8)
FLOOR = 0.05 + SAMPLE_TOLERANCE_M
NO_OBSTACLES = Obstacles(np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))


def _params(formation: FormationConfig, obstacles=()):
    cfg = ScenarioConfig(goal=PointConfig(x_m=0.0, y_m=0.0), limits=LIMITS, formation=formation, obstacles=obstacles)
    return params_from_scenario(cfg)


# ---------------------------------------------------------------- stations

def test_own_stations_move_a_slot_off_an_obstacle_and_keep_a_tight_formation_as_it_is():
    # a column with hulls 0.1 m apart: its slots are the stations (not spread), except the one an obstacle covers
    formation = FormationConfig(shape="column", spacing_m=1.1, boats=4)
    params = _params(formation)
    st_ = settings(params)
    offsets = formation_offsets(formation, 4)
    leader = np.array([5.0, 2.0])
    slots = world_slots(leader, 0.0, offsets)
    plain = own_stations(params, st_, np.vstack([leader, slots]), 0.0, offsets, NO_OBSTACLES)
    assert np.allclose(plain[0], leader) and np.allclose(plain[1:], slots)
    # an obstacle of 0.5 m 0.6 m astern of the last slot
    obstacle = Obstacles(np.array([slots[2] + (-0.6, 0.0)]), np.array([0.5]), np.zeros((1, 2)))
    moved = own_stations(params, st_, np.vstack([leader, slots]), 0.0, offsets, obstacle)
    assert np.allclose(moved[1:3], slots[:2])
    assert np.linalg.norm(moved[3] - obstacle.centres[0]) >= 0.5 + R + st_.margin_m - 1e-9
    # moved, it keeps room for hulls at any heading from every other station
    assert np.linalg.norm(moved[:3] - moved[3], axis=1).min() >= 2 * R + st_.margin_m - 1e-9


def test_own_stations_go_to_the_followers_where_they_are_with_the_least_total_distance():
    formation = FormationConfig(shape="line-abreast", spacing_m=3.0, boats=5)
    params = _params(formation)
    offsets = formation_offsets(formation, 5)
    leader = np.zeros(2)
    slots = world_slots(leader, 0.0, offsets)
    # followers 1 and 4 came round obstacles out of order: each sits near the other's slot
    pos = np.vstack([leader, slots[3] + 0.3, slots[1], slots[2], slots[0] - 0.3])
    got = own_stations(params, settings(params), pos, 0.0, offsets, NO_OBSTACLES)
    assert np.allclose(got[1], slots[3]) and np.allclose(got[4], slots[0])
    assert np.allclose(got[2:4], slots[1:3])


# ---------------------------------------------------------------- the final approach

@hsettings(max_examples=200, deadline=None)
@given(d=st.floats(0.02, FINAL_APPROACH_M), bearing=st.floats(-math.pi, math.pi), heading=st.floats(-math.pi, math.pi))
def test_every_moving_step_of_the_final_approach_shortens_the_way_to_the_station(d, bearing, heading):
    params = _params(FormationConfig(shape="column", spacing_m=3.0, boats=2))
    st_ = settings(params)
    station = np.array([[1.0, -2.0]])
    pos = station + d * np.array([[math.cos(bearing), math.sin(bearing)]])
    room = Room.of_parts(1, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), R, np.zeros((0, 2)), None)
    h, v, want = final_approach(params, st_, pos, np.array([heading]), station, np.array([d]), None, room, FLOOR)
    assert abs(math.remainder(float(h[0]) - heading, 2 * math.pi)) <= params.max_turn_rad + 1e-9
    assert 0.0 <= v[0] <= params.follower_max_speed_mps + 1e-12
    new = pos + v[0] * params.dt_s * np.array([[math.cos(h[0]), math.sin(h[0])]])
    if v[0] > 0:
        assert np.linalg.norm(new - station) < d
    # speed_factor is what makes it so: no speed while the heading is 90 deg or more off
    err = math.remainder(float(want[0] - h[0]), 2 * math.pi)
    assert v[0] <= params.follower_max_speed_mps * float(speed_factor(np.array([err]), st_)[0]) + 1e-12


def _run(cfg: ScenarioConfig, steps: int):
    params = params_from_scenario(cfg)
    state = initial_state(params, cfg.start.x_m, cfg.start.y_m, math.radians(cfg.start.heading_deg))
    obs = Obstacles.from_config(cfg.obstacles)
    goal = np.array([cfg.goal.x_m, cfg.goal.y_m])
    res = None
    for _ in range(steps):
        res = step("safe", params, state, goal, obs)
        state = res.state
        if res.in_slot.all() or res.stalled:
            break
    return res


def test_a_follower_whose_slot_ends_inside_an_obstacle_settles_at_its_station_beside_it():
    from usvlink.config import ObstacleConfig

    # the leader arrives at the goal heading +x; its follower's slot (3 m astern) lies inside a 1 m obstacle
    cfg = ScenarioConfig(goal=PointConfig(x_m=8.0, y_m=0.0), limits=LIMITS,
                         formation=FormationConfig(shape="column", spacing_m=3.0, boats=2),
                         start=PoseConfig(x_m=0.0, y_m=0.0, heading_deg=0.0),
                         obstacles=(ObstacleConfig(x_m=5.0, y_m=0.3, radius_m=1.0),), max_iterations=800)
    res = _run(cfg, 800)
    assert res.in_slot.all() and not res.stalled
    station = res.slots[1]
    assert np.hypot(*(station - (5.0, 0.3))) >= 1.0 + R + cfg.safety.margin_m - 1e-6   # moved off it
    assert np.hypot(*(res.state.positions[1] - station)) <= 0.01


# ---------------------------------------------------------------- the filter and room to turn

def test_a_leader_boxed_by_its_tight_wedge_goes_straight_on_instead_of_standing_for_good():
    # hulls 0.12 m apart at the slots: the leader's turn towards the goal would swing its stern corners into
    # its followers both ways; it used to stand still for good
    cfg = ScenarioConfig(goal=PointConfig(x_m=10.0, y_m=-30.0), limits=LIMITS,
                         formation=FormationConfig(shape="wedge", spacing_m=1.304, boats=7),
                         start=PoseConfig(x_m=0.0, y_m=0.0, heading_deg=-88.0))
    res = _run(cfg, 30)
    assert np.hypot(*res.state.positions[0]) > 1.0


def test_room_to_turn_lets_a_boat_pass_a_neighbour_abeam_whose_circle_is_below_the_floor():
    # a neighbour abeam, circles overlapping (a tight line abreast): heading a hair towards it the boat used to be
    # capped at zero; now a step that ends no nearer than it starts is let through, and one that ends nearer is not
    neighbour = np.array([[0.0, 1.2]])
    room = Room.of_parts(1, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), R, neighbour, None)
    pos = np.zeros((1, 2))
    for heading, v, passes in ((math.radians(0.5), 0.1, True), (math.radians(60.0), 0.1, False)):
        capped = room_to_turn_cap(pos, np.array([heading]), np.array([v]), 1.0, room, FLOOR)[0]
        end = pos[0] + capped * np.array([math.cos(heading), math.sin(heading)])
        assert np.hypot(*(end - neighbour[0])) >= 1.2 - 1e-9
        assert (capped == v) == passes


# ---------------------------------------------------------------- the seeds that failed

@pytest.mark.parametrize("seed", [0, 27, 29, 60, 71, 88, 92])
def test_extended_generator_seeds_that_failed_now_settle_without_contact(seed):
    """Seeds of the extended generator that stalled or timed out before the goal-phase changes (column 0.88 m
    gaps, goals among obstacles, tight shapes, a leader hovering off a goal beside an obstacle)."""
    from usvlink.campaign import run_one

    r = run_one((seed, "safe", "full", {}))
    assert r["complete"], r["stall_reason"]
    assert r["contacts_obstacle"] == 0 and r["contacts_boat"] == 0
