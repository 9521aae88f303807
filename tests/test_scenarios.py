"""The campaign's scenario generator: seeded, within its ranges, always with a free corridor."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usvlink.config import ScenarioConfig, SafetyConfig
from usvlink.hull import hull_circumradius
from usvlink.planner.params import params_from_scenario, scenario_boats
from usvlink.scenarios import SMALL, GeneratorOptions, corridor_exists, generate

SEEDS = range(40)


@pytest.fixture(scope="module")
def scenarios() -> list[ScenarioConfig]:
    return [generate(s) for s in SEEDS]


def test_same_seed_same_scenario():
    assert generate(7) == generate(7)
    assert generate(7) != generate(8)
    assert generate(3, SMALL) == generate(3, SMALL)


def test_ranges(scenarios):
    o = GeneratorOptions()
    shapes = set()
    moving = 0
    for cfg in scenarios:
        n = scenario_boats(cfg)
        assert o.boats[0] <= n <= o.boats[1]
        assert o.obstacles[0] <= len(cfg.obstacles) <= o.obstacles[1]
        for ob in cfg.obstacles:
            assert o.radius_m[0] <= ob.radius_m <= o.radius_m[1]
            sp = math.hypot(ob.vx_mps, ob.vy_mps)
            assert sp == 0 or o.moving_speed_mps[0] - 1e-4 <= sp <= o.moving_speed_mps[1] + 1e-4
            moving += sp > 0
        d = math.hypot(cfg.goal.x_m - cfg.start.x_m, cfg.goal.y_m - cfg.start.y_m)
        assert o.distance_m[0] - 1e-3 <= d <= o.distance_m[1] + 1e-3
        shapes.add(cfg.formation.shape)
        assert cfg.planner == "safe"
        params_from_scenario(cfg)          # a valid scenario for the planner
    assert moving > 0                       # some obstacles move
    assert len(shapes) >= 4


def test_obstacles_lie_between_start_and_goal(scenarios):
    for cfg in scenarios:
        g = np.array([cfg.goal.x_m, cfg.goal.y_m])
        u = g / np.linalg.norm(g)
        for ob in cfg.obstacles:
            along = float(np.dot([ob.x_m, ob.y_m], u))
            assert -1e-6 <= along <= np.linalg.norm(g) + 1e-6


def test_start_and_goal_areas_are_clear_for_the_whole_run(scenarios):
    from usvlink.planner import Obstacles, initial_state
    from usvlink.hull import hull_obstacle_clearance

    for cfg in scenarios:
        params = params_from_scenario(cfg)
        s = initial_state(params, cfg.start.x_m, cfg.start.y_m, math.radians(cfg.start.heading_deg))
        obs = Obstacles.from_config(cfg.obstacles)
        c = hull_obstacle_clearance(s.positions, s.headings, cfg.boat.length_m, cfg.boat.width_m, obs.centres, obs.radii)
        assert c.min() > 1.0
        # the moving ones never come near the goal within max_iterations
        for k in (0, cfg.max_iterations // 2, cfg.max_iterations):
            moved = obs.moved(k * cfg.dt_s)
            d = np.linalg.norm(moved.centres - [cfg.goal.x_m, cfg.goal.y_m], axis=1) - moved.radii
            assert d.min() > 1.0


def test_every_scenario_has_a_corridor_for_one_boat(scenarios):
    inflate = hull_circumradius(1.0, 0.8) + SafetyConfig().margin_m
    for cfg in scenarios:
        c = np.array([[o.x_m, o.y_m] for o in cfg.obstacles])
        r = np.array([o.radius_m for o in cfg.obstacles])
        assert corridor_exists([0, 0], [cfg.goal.x_m, cfg.goal.y_m], c, r, inflate, 0.5)


def test_corridor_check_rejects_a_closed_wall():
    ys = np.arange(-40.0, 40.1, 2.0)
    wall = np.stack([np.full_like(ys, 10.0), ys], axis=1)
    assert not corridor_exists([0, 0], [20, 0], wall, np.full(len(ys), 1.2), 0.94, 0.5)
    # a gap of 3 m in it lets one boat through
    keep = np.abs(ys) > 2.0
    assert corridor_exists([0, 0], [20, 0], wall[keep], np.full(keep.sum(), 1.2), 0.94, 0.5)


def test_options_are_checked():
    with pytest.raises(ValueError):
        GeneratorOptions(boats=(5, 3))
    with pytest.raises(ValueError):
        GeneratorOptions(shapes=("hexagon",))
