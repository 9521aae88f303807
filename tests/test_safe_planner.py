"""planner: safe — no orbiting, local minima escaped or reported, moving obstacles, the paper scenario."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from usvlink.config import (FormationConfig, LimitsConfig, ObstacleConfig, PointConfig, PoseConfig, ScenarioConfig,
                            SlotConfig, load_scenario)
from usvlink.planner import FleetState, Obstacles, step
from usvlink.planner.params import params_from_scenario
from usvlink.planner.safe import SafeMemory, hull_repulsion, settings, speed_factor
from usvlink.planner.stall import Capsules, grid_path
from usvlink.simulate import run_scenario

from conftest import CONFIGS

PAPER_LIMITS = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15.0)


def scenario(obstacles=(), goal=(20.0, 0.0), boats=1, planner="safe", max_iterations=1500, **kw) -> ScenarioConfig:
    return ScenarioConfig(goal=PointConfig(x_m=goal[0], y_m=goal[1]), limits=PAPER_LIMITS, planner=planner,
                          formation=FormationConfig(shape="wedge", boats=boats),
                          obstacles=tuple(ObstacleConfig(x_m=x, y_m=y, radius_m=r) for x, y, r in obstacles),
                          max_iterations=max_iterations, **kw)


def outcome(cfg: ScenarioConfig) -> dict:
    m = run_scenario(cfg).metrics
    complete = m["reached_goal"] and m["all_in_slot_iteration"] is not None
    # never looped on silently: it either finished or said why not, before max_iterations
    assert complete or (m["stalled"] and m["stall_reason"]), m
    assert m["iterations"] < cfg.max_iterations
    assert m["contacts"] == 0, m
    return m


# ---------------------------------------------------------------- no orbiting

def _beside_the_slot(planner: str, steps: int = 300):
    """A follower whose slot is 0.6 m to its port side (the leader parked at the goal)."""
    cfg = ScenarioConfig(goal=PointConfig(x_m=0.0, y_m=0.0), limits=PAPER_LIMITS, planner=planner,
                         formation=FormationConfig(slots=(SlotConfig(bearing_deg=270.0, distance_m=3.0),)))
    params = params_from_scenario(cfg)
    slot = np.array([-3.0, 0.0])
    state = FleetState(np.array([[0.0, 0.0], slot + [0.0, -0.6]]), np.zeros(2), np.zeros(2), 0.0)
    goal = np.zeros(2)
    for i in range(steps):
        r = step(planner, params, state, goal, Obstacles.empty())
        state = r.state
        if r.in_slot.all():
            return i + 1
    return None


def test_paper_follower_orbits_a_slot_beside_it():
    # the failure the safe planner removes (ERRATA, last section): turning radius 0.77 m > 0.3 m
    assert _beside_the_slot("paper") is None


def test_safe_follower_reaches_a_slot_beside_it():
    n = _beside_the_slot("safe")
    assert n is not None and n <= 60


def test_speed_falls_off_with_heading_error():
    params = params_from_scenario(scenario())
    st = settings(params)
    f = speed_factor(np.radians([0.0, 20.0, 55.0, 90.0, 180.0]), st)
    assert f[0] == f[1] == 1.0
    assert 0.0 < f[2] < 1.0
    assert f[3] == f[4] == 0.0
    # each moving step shortens the distance: step <= d * f(e) < 2 d cos(e) for e < 90 deg
    e = np.radians(np.linspace(0, 89.9, 500))
    assert np.all(speed_factor(e, st) < 2 * np.cos(e))


# ---------------------------------------------------------------- influence and hull

def test_influence_range_covers_turning_radius_and_two_steps():
    st = settings(params_from_scenario(scenario()))
    v, omega = 0.2, math.radians(15.0)
    assert st.influence_m == pytest.approx(v / omega + 2 * v)
    assert st.influence_m > 1.0          # the paper's rho_0 is too short for a follower to turn away


def test_repulsion_measures_from_the_hull_and_the_margin():
    params = params_from_scenario(scenario())
    st = settings(params)
    caps = Capsules.predicted(np.array([[2.6, 0.0]]), np.array([1.0]), np.zeros((1, 2)), 0.0)
    pos, heads = np.zeros((1, 2)), np.zeros(1)
    # hull gap 2.6 - 0.5 - 1 = 1.1 m, rho = 1.1 - margin 0.3 = 0.8 m < rho_0: repelled, away from the
    # obstacle; the paper measures 1.6 m from the boat's centre, beyond its 1 m, and sees nothing
    f, rep, _ = hull_repulsion(params, st, pos, heads, np.array([[10.0, 0]]), caps, np.zeros((0, 2)), np.zeros(0), None)
    assert rep[0] and f[0, 0] < 0
    # beyond margin + rho_0 nothing
    far = Capsules.predicted(np.array([[2.0 + st.margin_m + st.influence_m + 0.05, 0.0]]), np.array([1.0]),
                             np.zeros((1, 2)), 0.0)
    f0, rep0, _ = hull_repulsion(params, st, pos, heads, np.array([[10.0, 0]]), far, np.zeros((0, 2)), np.zeros(0), None)
    assert not rep0[0] and np.allclose(f0, 0)
    # turned 90 deg the hull is 0.4 m long in x: the gap grows by 0.1 m and the push weakens
    f2, _, _ = hull_repulsion(params, st, pos, heads + math.pi / 2, np.array([[10.0, 0]]), caps, np.zeros((0, 2)),
                              np.zeros(0), None)
    assert np.linalg.norm(f2) < np.linalg.norm(f)


def test_moving_obstacle_repels_from_where_it_will_be():
    params = params_from_scenario(scenario())
    st = dataclasses.replace(settings(params), horizon_s=30.0)    # the sweep ends 1.5 m short of the boat
    pos, heads = np.zeros((1, 2)), np.zeros(1)
    centre = np.array([[0.0, 6.0]])
    still = Capsules.predicted(centre, np.array([1.0]), np.zeros((1, 2)), st.horizon_s)
    coming = Capsules.predicted(centre, np.array([1.0]), np.array([[0.0, -0.15]]), st.horizon_s)
    tgt = np.array([[10.0, 0.0]])
    f0, r0, _ = hull_repulsion(params, st, pos, heads, tgt, still, np.zeros((0, 2)), np.zeros(0), None)
    f1, r1, _ = hull_repulsion(params, st, pos, heads, tgt, coming, np.zeros((0, 2)), np.zeros(0), None)
    assert not r0[0] and np.allclose(f0, 0)
    assert r1[0] and f1[0, 1] < 0        # pushed away (south) from the obstacle's predicted path


def test_moving_obstacle_crossing_the_route_no_contact():
    # a 2 m circle crossing the leader's route; it would arrive at the route when the boats do
    cfg = scenario(goal=(30.0, 0.0), boats=4, max_iterations=1200)
    crossing = ObstacleConfig(x_m=15.0, y_m=-10.0, radius_m=2.0, vx_mps=0.0, vy_mps=0.067)
    cfg = dataclasses.replace(cfg, obstacles=(crossing,))
    m = outcome(cfg)
    assert m["reached_goal"]


# ---------------------------------------------------------------- local minima

def _u_shape(cx: float, opening: str = "west", r: float = 1.0, width: float = 6.0, depth: float = 5.0):
    """Circles of radius r in a U whose open side faces the start (west)."""
    pts = []
    ys = np.arange(-width / 2, width / 2 + 1e-9, 1.6 * r)
    for y in ys:                                   # the bottom of the U
        pts.append((cx, float(y), r))
    xs = np.arange(cx - depth, cx, 1.6 * r)
    for x in xs:                                   # the two arms
        pts.append((float(x), -width / 2, r))
        pts.append((float(x), width / 2, r))
    return pts


def test_paper_leader_stalls_in_a_u_shape():
    cfg = scenario(obstacles=_u_shape(12.0), goal=(20.0, 0.0), planner="paper", max_iterations=1500)
    m = run_scenario(cfg).metrics
    assert not m["reached_goal"]


def test_safe_leader_escapes_a_u_shape():
    cfg = scenario(obstacles=_u_shape(12.0), goal=(20.0, 0.0), boats=1, max_iterations=2500)
    m = outcome(cfg)
    assert m["reached_goal"]


def test_safe_formation_in_a_u_shape_escapes_or_says_why():
    # three boats in a dead end can box each other in (no reverse): escape, or a stall with its reason
    outcome(scenario(obstacles=_u_shape(12.0), goal=(20.0, 0.0), boats=3, max_iterations=2500))


def test_goal_behind_a_wall_of_circles_is_reached_round_its_end():
    wall = [(10.0, float(y), 1.0) for y in np.arange(-8.0, 8.1, 1.5)]
    m = outcome(scenario(obstacles=wall, goal=(16.0, 0.0), boats=3, max_iterations=2500))
    assert m["reached_goal"]


def test_goal_walled_in_is_reported_stalled_with_a_reason():
    ring = [(12.0 + 4.0 * math.cos(a), 4.0 * math.sin(a), 1.0) for a in np.linspace(0, 2 * math.pi, 16, endpoint=False)]
    m = outcome(scenario(obstacles=ring, goal=(12.0, 0.0), boats=1, max_iterations=2500))
    assert m["stalled"] and not m["reached_goal"]
    assert "no free path" in m["stall_reason"]


def test_escape_none_reports_the_local_minimum():
    from usvlink.config import SafetyConfig

    cfg = scenario(obstacles=_u_shape(12.0), goal=(20.0, 0.0), max_iterations=2500,
                   safety=SafetyConfig(escape="none"))
    m = outcome(cfg)
    assert m["stalled"] and "leader" in m["stall_reason"]


def test_grid_path_goes_round_and_reports_none_when_closed():
    caps = Capsules(np.array([[5.0, 0.0]]), np.array([[5.0, 0.0]]), np.array([2.0]))
    path = grid_path(np.zeros(2), np.array([10.0, 0.0]), caps, 0.9, 0.5)
    assert path is not None
    np.testing.assert_allclose(path[0], [0, 0])
    np.testing.assert_allclose(path[-1], [10, 0])
    # every leg keeps 0.9 m from the circle's edge (string pulling uses line of sight)
    from usvlink.planner.stall import segment_distance
    d = segment_distance(path[:-1], path[1:], caps.a, caps.b)
    assert np.all(d >= 2.0 + 0.9 - 1e-9)
    ring = np.array([[10 + 3 * math.cos(a), 3 * math.sin(a)] for a in np.linspace(0, 2 * math.pi, 24, endpoint=False)])
    closed = Capsules(ring, ring, np.full(len(ring), 1.0))
    assert grid_path(np.zeros(2), np.array([10.0, 0.0]), closed, 0.9, 0.5) is None


# ---------------------------------------------------------------- the paper's scenario

def test_paper_scenario_with_safe_planner():
    cfg = load_scenario(CONFIGS / "paper-obstacles-safe.yaml")
    assert cfg.planner == "safe"
    m = run_scenario(cfg).metrics
    assert m["contacts"] == 0
    assert m["reached_goal"] and m["all_in_slot_iteration"] is not None
    # comparable time to goal: the paper's 613 iterations, within 10 %
    assert abs(m["leader_at_goal_iteration"] - 613) <= 61
    assert min(m["min_clearance_obstacle_m"]) > 0 and m["min_clearance_boats_m"] > 0


def test_paper_configs_say_planner_paper_and_the_default_is_safe():
    for name in ("paper-obstacles.yaml", "paper-no-obstacles.yaml"):
        assert "planner: paper" in (CONFIGS / name).read_text()
        assert load_scenario(CONFIGS / name).planner == "paper"
    assert ScenarioConfig(goal=PointConfig(x_m=1, y_m=1), limits=PAPER_LIMITS).planner == "safe"


def test_memory_is_carried_and_fresh_when_missing():
    params = params_from_scenario(scenario(boats=3))
    from usvlink.planner import initial_state
    s0 = initial_state(params, 0, 0, 0)
    r = step("safe", params, s0, np.array([20.0, 0]), Obstacles.empty())
    assert isinstance(r.state.memory, SafeMemory)
    assert r.reference[0] == "goal" and list(r.reference[1:]) == ["slot", "slot"]
    assert np.allclose(r.velocities, (r.state.positions - s0.positions) / params.dt_s)


@pytest.mark.parametrize("planner", ["paper", "safe"])
def test_wanted_headings_are_where_a_boat_turns_to_and_its_heading_where_it_holds(planner):
    """A follower 12 m north of its slot, facing north, turns by one step towards the heading of its
    force (south, to its slot) and says it wants that heading; one in its slot wants its own."""
    cfg = ScenarioConfig(goal=PointConfig(x_m=0.0, y_m=0.0), limits=PAPER_LIMITS, planner=planner,
                         formation=FormationConfig(slots=(SlotConfig(bearing_deg=270.0, distance_m=3.0),
                                                          SlotConfig(bearing_deg=90.0, distance_m=3.0))))
    params = params_from_scenario(cfg)
    north = math.pi / 2
    state = FleetState(np.array([[0.0, 0.0], [-3.0, 12.0], [3.0, 0.0]]), np.array([0.0, north, 0.4]),
                       np.zeros(3), 0.0)
    r = step(planner, params, state, np.zeros(2), Obstacles.empty())
    assert r.wanted_headings.shape == (3,)
    assert r.wanted_headings[1] == pytest.approx(-north)                      # south, to its slot at (-3, 0)
    assert abs(r.state.headings[1] - north) == pytest.approx(params.max_turn_rad)  # one step of the way
    assert r.wanted_headings[2] == r.state.headings[2] == 0.4                  # in its slot: holds its heading
