"""planner: safe — room to turn, sliding, complete escape search, sub-goals that move a boat on.

These pin the fixes for the campaign's wedged boats: a hull pinned within the filter's sampling
slack of an obstacle or another hull could not turn either way and, without reverse, stayed there.
"""
from __future__ import annotations

import math

import numpy as np
from hypothesis import assume, given, settings as hsettings, strategies as st

from usvlink.config import FormationConfig, LimitsConfig, PointConfig, ScenarioConfig, SlotConfig
from usvlink.hull import hull_circumradius
from usvlink.planner import FleetState, Obstacles, step
from usvlink.planner.params import params_from_scenario
from usvlink.planner.safe import CAP_SHARE_BOAT, CAP_SHARE_OBSTACLE, Room, room_to_turn_cap, slide_along
from usvlink.planner.safety import SAMPLE_TOLERANCE_M
from usvlink.planner.stall import Capsules, grid_path, lookahead_point

LIMITS = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15.0)
R = hull_circumradius(1.0, 0.8)
FLOOR = 0.05 + SAMPLE_TOLERANCE_M        # default hard margin + the filter's sampling slack


def _obstacle(x, y, r, vx=0.0, vy=0.0) -> Obstacles:
    return Obstacles(np.array([[x, y]], float), np.array([r], float), np.array([[vx, vy]], float))


def _circle_gap(p, c, reach):
    return float(np.hypot(*(np.asarray(p) - np.asarray(c)))) - reach


# ---------------------------------------------------------------- the speed cap

@hsettings(max_examples=200, deadline=None)
@given(d=st.floats(FLOOR, 3.0), bearing=st.floats(-math.pi, math.pi), heading=st.floats(-math.pi, math.pi),
       v=st.floats(0.0, 0.2))
def test_cap_closes_at_most_its_share_of_the_room_on_an_obstacle(d, bearing, heading, v):
    # a boat whose circle is d from an obstacle's edge, going straight at any heading and speed
    pos = np.array([[math.cos(bearing), math.sin(bearing)]]) * (2.0 + R + d)
    room = Room.of(1, _obstacle(0.0, 0.0, 2.0), 1.0, R, np.zeros((0, 2)), None)
    capped = room_to_turn_cap(pos, np.array([heading]), np.array([v]), 1.0, room, FLOOR)[0]
    assert 0.0 <= capped <= v
    end = pos[0] + capped * np.array([math.cos(heading), math.sin(heading)])
    h0 = d - FLOOR
    assert _circle_gap(end, (0, 0), 2.0 + R) - FLOOR >= (1 - CAP_SHARE_OBSTACLE) * h0 - 1e-9


def test_cap_leaves_a_boat_going_away_or_past_at_its_speed():
    room = Room.of(1, _obstacle(0.0, 0.0, 2.0), 1.0, R, np.zeros((0, 2)), None)
    pos = np.array([[2.0 + R + 0.12, 0.0]])              # 0.02 m above the floor
    away = room_to_turn_cap(pos, np.array([0.0]), np.array([0.2]), 1.0, room, FLOOR)[0]
    along = room_to_turn_cap(pos, np.array([math.pi / 2]), np.array([0.2]), 1.0, room, FLOOR)[0]
    towards = room_to_turn_cap(pos, np.array([math.pi]), np.array([0.2]), 1.0, room, FLOOR)[0]
    assert away == 0.2
    # going past, the distance first shrinks by less than a millimetre: capped a little at most
    assert along > 0.05
    assert towards < 0.011                              # half of 0.02 m


def test_cap_between_boats_gives_each_a_quarter_and_skips_the_boat_itself():
    # two boats heading at each other 0.5 m above the floor: each may close a quarter of it
    pos = np.array([[0.0, 0.0], [2 * R + FLOOR + 0.5, 0.0]])
    room = Room.of(2, Obstacles.empty(), 1.0, R, pos, np.array([0, 1]))
    capped = room_to_turn_cap(pos, np.array([0.0, math.pi]), np.array([0.2, 0.2]), 1.0, room, FLOOR)
    assert np.allclose(capped, CAP_SHARE_BOAT * 0.5)
    end = pos + capped[:, None] * np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert _circle_gap(end[0], end[1], 2 * R) - FLOOR >= 0.5 * 0.5 - 1e-9


def test_cap_leaves_a_moving_obstacle_that_came_nearer_by_itself_to_the_filter():
    # the obstacle moves onto the boat faster than any cap could help: the speed is not touched
    obs = _obstacle(0.0, 0.0, 2.0, vx=0.5)
    pos = np.array([[2.0 + R + 0.2, 0.0]])
    room = Room.of(1, obs, 1.0, R, np.zeros((0, 2)), None)
    assert room_to_turn_cap(pos, np.array([0.5]), np.array([0.2]), 1.0, room, FLOOR)[0] == 0.2


# ---------------------------------------------------------------- sliding

def test_slide_takes_out_the_inward_part_near_the_floor_only():
    room = Room.of(1, _obstacle(0.0, 0.0, 2.0), 1.0, R, np.zeros((0, 2)), None)
    near = np.array([[2.0 + R + FLOOR + 0.1, 0.0]])
    far = np.array([[2.0 + R + FLOOR + 1.0, 0.0]])
    push_in = np.array([[-3.0, 1.0]])
    assert np.allclose(slide_along(near, push_in, room, FLOOR, 0.2), [[0.0, 1.0]])
    assert np.allclose(slide_along(far, push_in, room, FLOOR, 0.2), push_in)     # outside 0.2 / share
    push_out = np.array([[3.0, 1.0]])
    assert np.allclose(slide_along(near, push_out, room, FLOOR, 0.2), push_out)
    # straight in: nothing would be left, the force keeps its direction (the cap holds the boat)
    assert np.allclose(slide_along(near, np.array([[-3.0, 0.0]]), room, FLOOR, 0.2), [[-3.0, 0.0]])


# ---------------------------------------------------------------- the planner keeps the room

def _params(n_followers: int):
    slots = tuple(SlotConfig(bearing_deg=180.0 + 40.0 * (k - (n_followers - 1) / 2), distance_m=2.5)
                  for k in range(n_followers))
    cfg = ScenarioConfig(goal=PointConfig(x_m=30.0, y_m=0.0), limits=LIMITS, formation=FormationConfig(slots=slots))
    return params_from_scenario(cfg)


@hsettings(max_examples=60, deadline=None)
@given(jx=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       ys=st.lists(st.floats(-1.6, 1.6), min_size=3, max_size=3),
       heads=st.lists(st.floats(-math.pi, math.pi), min_size=3, max_size=3),
       speeds=st.lists(st.floats(0.0, 0.1), min_size=3, max_size=3))
def test_a_step_never_takes_a_boat_below_the_room_to_turn(jx, ys, heads, speeds):
    # three boats abreast between static obstacles, pushed about by each other and their attractors
    obstacles = Obstacles(np.array([[0.0, 2.6], [2.0, -2.6], [-2.5, -2.8]]), np.array([1.0, 1.0, 1.2]),
                          np.zeros((3, 2)))
    pos = np.column_stack([np.array([-2.0, 0.0, 2.0]) + jx, ys])
    c_obs = np.linalg.norm(pos[:, None] - obstacles.centres[None], axis=-1) - obstacles.radii - R
    c_boat = np.linalg.norm(pos[:, None] - pos[None], axis=-1) - 2 * R + np.eye(3) * 1e9
    assume(c_obs.min() >= FLOOR and c_boat.min() >= FLOOR)
    state = FleetState(pos, np.array(heads), np.array(speeds), float(heads[0]))
    params = _params(2)
    for _ in range(3):
        state = step("safe", params, state, np.array([30.0, 0.0]), obstacles).state
        p = state.positions
        c_obs = np.linalg.norm(p[:, None] - obstacles.centres[None], axis=-1) - obstacles.radii - R
        c_boat = np.linalg.norm(p[:, None] - p[None], axis=-1) - 2 * R + np.eye(3) * 1e9
        assert c_obs.min() >= FLOOR - 1e-9
        assert c_boat.min() >= FLOOR - 1e-9


# ---------------------------------------------------------------- escape search and sub-goals

def _wall_with_gap(gap_m: float, offset_m: float) -> Capsules:
    """A north-south wall of overlapping circles across x = 0 with one gap of gap_m centred at y = offset_m."""
    r = 1.0
    top = [offset_m + gap_m / 2 + r + 1.5 * k for k in range(60)]
    bottom = [offset_m - gap_m / 2 - r - 1.5 * k for k in range(60)]
    c = np.array([[0.0, y] for y in top + bottom])
    return Capsules(c, c, np.full(len(c), r))


def test_complete_search_finds_a_gap_that_falls_between_cell_centres():
    inflate = R + 0.3
    gap = 2 * inflate + 0.1                      # a boat fits, with 5 cm to spare each side
    start, target = np.array([-8.0, 0.0]), np.array([8.0, 0.0])
    missed = 0
    for offset in np.linspace(0.0, 0.5, 11):     # every alignment of the gap with the 0.5 m cells
        caps = _wall_with_gap(gap, offset)
        sound = grid_path(start, target, caps, inflate, 0.5)
        complete = grid_path(start, target, caps, inflate, 0.5, complete=True)
        missed += sound is None
        assert complete is not None, offset
        assert np.all(np.abs(complete[:, 0]) < 9.0)         # through the gap, not round the wall's ends
    assert missed > 0                            # the sound grid (the generator's) misses some of them


def test_complete_search_still_sees_a_closed_gap():
    inflate = R + 0.3
    caps = _wall_with_gap(2 * inflate - 0.8, 0.25)
    assert grid_path(np.array([-8.0, 0.0]), np.array([8.0, 0.0]), caps, inflate, 0.5, complete=True) is None


def test_sub_goal_is_never_the_path_point_the_boat_stands_on():
    # only the first path point (where the boat is) is visible past the obstacle: take the next one
    caps = Capsules(np.array([[2.0, 0.5]]), np.array([[2.0, 0.5]]), np.array([1.0]))
    path = np.array([[0.0, 0.0], [4.0, 0.0], [6.0, 3.0]])
    point, k = lookahead_point(np.array([0.05, 0.0]), path, caps, R + 0.3)
    assert k == 1 and np.allclose(point, path[1])
