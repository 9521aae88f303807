"""The campaign's scenario generator: seeded, within its ranges, always with a free corridor."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usvlink.config import ScenarioConfig, SafetyConfig
from usvlink.hull import hull_circumradius
from usvlink.planner.params import params_from_scenario, scenario_boats
from usvlink.planner.safety import SAMPLE_TOLERANCE_M
from usvlink.scenarios import (CLASSIC, LAYOUTS, SMALL, GeneratorOptions, corridor_exists, generate, generate_layout,
                                layout_kind)

SEEDS = range(40)


@pytest.fixture(scope="module")
def made():
    return [generate_layout(s) for s in SEEDS]


@pytest.fixture(scope="module")
def scenarios(made) -> list[ScenarioConfig]:
    return [g.config for g in made]


def test_same_seed_same_scenario():
    assert generate(7) == generate(7)
    assert generate(7) != generate(8)
    assert generate(3, SMALL) == generate(3, SMALL)


def test_ranges(made):
    o = GeneratorOptions()
    shapes = set()
    moving = 0
    for g in made:
        cfg = g.config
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
        shapes.add(cfg.formation.shape or "slots")
        assert cfg.planner == "safe"
        params_from_scenario(cfg)          # a valid scenario for the planner
    assert moving > 0                       # some obstacles move
    assert len(shapes) >= 5
    assert {g.layout.kind for g in made} == set(LAYOUTS)


def test_the_kind_shape_is_the_generator_as_it_was():
    """Every seed of CLASSIC, and every seed of kind "shape" in the full generator, gives the scenario the
    generator gave it before the layout kinds (these fingerprints were taken from it)."""
    def fingerprint(cfg):
        return (cfg.formation.shape, cfg.formation.boats, cfg.formation.spacing_m, len(cfg.obstacles),
                cfg.obstacles[0].x_m, cfg.obstacles[-1].y_m, cfg.goal.x_m, cfg.start.heading_deg)
    before = {0: ("wedge", 11, 2.905, 11, -9.852, 15.078, -30.653, -155.254),
              7: ("wedge", 12, 3.846, 6, 22.598, -19.325, -7.061, -110.915)}
    for seed, fp in before.items():
        assert fingerprint(generate(seed, CLASSIC)) == fp
    shape_seeds = [s for s in range(40) if layout_kind(s, GeneratorOptions()) == "shape"]
    assert shape_seeds
    for s in shape_seeds:
        assert generate(s) == generate(s, CLASSIC)


def test_layout_tags_say_the_kind_and_the_gap_at_the_slots(made):
    from usvlink.planner.formation import formation_offsets, tightest_slot_pair

    hard = SafetyConfig().hard_margin_m
    for g in made:
        cfg = g.config
        pair = tightest_slot_pair(formation_offsets(cfg.formation, cfg.n_boats()), 1.0, 0.8)
        assert g.layout.slot_gap_m == pytest.approx(pair.clearance_m, abs=1e-4)
        if g.layout.kind in ("tight", "column"):
            # down to the fitting limit plus the filter's sampling slack, not below
            assert g.layout.slot_gap_m >= hard + SAMPLE_TOLERANCE_M - 1e-9
        if g.layout.kind == "tight":
            assert g.layout.slot_gap_m <= 1.0 + 0.01 and g.layout.tightness in ("tight", "close")
        if g.layout.kind == "random":
            assert cfg.formation.slots is not None
        assert (g.layout.tightness == "no fit") == (g.layout.slot_gap_m < hard)
    cols = [generate_layout(s) for s in range(500) if layout_kind(s, GeneratorOptions()) == "column"]
    assert {g.config.n_boats() for g in cols} == set(range(3, 13))


def test_obstacles_lie_between_start_and_goal_or_round_the_goal(made):
    for g in made:
        cfg = g.config
        goal = np.array([cfg.goal.x_m, cfg.goal.y_m])
        u = goal / np.linalg.norm(goal)
        near_goal = 0
        for ob in cfg.obstacles:
            along = float(np.dot([ob.x_m, ob.y_m], u))
            if -1e-6 <= along <= np.linalg.norm(goal) + 1e-6:
                continue
            assert g.layout.kind == "goal-obstacles"
            near_goal += 1
    goal_kind = [g for g in made if g.layout.kind == "goal-obstacles"]
    assert goal_kind


def test_goals_among_obstacles_put_slots_beside_or_inside_them():
    """Some goal-obstacles scenario has a slot at the goal (formation heading = the start's bearing to the goal)
    whose hull would come within the margin of an obstacle; the leader's own station is always clear."""
    from usvlink.hull import hull_obstacle_clearance
    from usvlink.planner.formation import formation_offsets, world_slots

    crowded = 0
    for s in range(120):
        g = generate_layout(s)
        if g.layout.kind != "goal-obstacles":
            continue
        cfg = g.config
        goal = np.array([cfg.goal.x_m, cfg.goal.y_m])
        h = math.atan2(goal[1], goal[0])
        pts = np.vstack([goal, world_slots(goal, h, formation_offsets(cfg.formation, cfg.n_boats()))])
        c = np.array([[o.x_m, o.y_m] for o in cfg.obstacles])
        r = np.array([o.radius_m for o in cfg.obstacles])
        gaps = hull_obstacle_clearance(pts, np.full(len(pts), h), 1.0, 0.8, c, r).min(axis=1)
        assert np.linalg.norm(c - goal, axis=1).min() - r[np.linalg.norm(c - goal, axis=1).argmin()] > 0.9
        crowded += gaps[1:].min() < SafetyConfig().margin_m
    assert crowded >= 3


def test_start_and_goal_areas_are_clear_for_the_whole_run(made):
    from usvlink.planner import Obstacles, initial_state
    from usvlink.hull import hull_obstacle_clearance

    for g in made:
        cfg = g.config
        params = params_from_scenario(cfg)
        s = initial_state(params, cfg.start.x_m, cfg.start.y_m, math.radians(cfg.start.heading_deg))
        obs = Obstacles.from_config(cfg.obstacles)
        c = hull_obstacle_clearance(s.positions, s.headings, cfg.boat.length_m, cfg.boat.width_m, obs.centres, obs.radii)
        assert c.min() > 1.0
        # the moving ones never come near the goal within max_iterations
        for k in (0, cfg.max_iterations // 2, cfg.max_iterations):
            moved = obs.moved(k * cfg.dt_s)
            d = np.linalg.norm(moved.centres - [cfg.goal.x_m, cfg.goal.y_m], axis=1) - moved.radii
            # (round a goal among obstacles only the leader's station is clear: its hull and margin, and a step)
            assert d.min() > (1.0 if g.layout.kind != "goal-obstacles" else 0.9)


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
    with pytest.raises(ValueError):
        GeneratorOptions(layouts=("spiral",))
    with pytest.raises(ValueError):
        GeneratorOptions(layouts=())
