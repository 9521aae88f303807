"""Seeded random scenarios for `usvlink campaign`.

One seed gives one :class:`ScenarioConfig`: 3-12 boats in a named formation,
3-15 circular obstacles of radius 0.5-5 m between start and goal, some of them
moving, with the paper's speeds, turn rate, gains and hull (Tables 2-3). Only
scenarios in which a single boat has a collision-free corridor from start to
goal are kept: the generator searches a path on an occupancy grid (the safe
planner's own search, usvlink.planner.stall.grid_path) with the obstacles, at
their start positions, grown by the hull's circumradius plus the safety margin,
and draws again (same seed stream) until one exists.

Start and goal areas are kept clear of obstacles, moving ones included for the
whole run, so that the formation fits at both ends whatever its final heading.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from usvlink.config import (BoatConfig, FormationConfig, GainsConfig, LimitsConfig, ObstacleConfig, PointConfig,
                            PoseConfig, SafetyConfig, ScenarioConfig)
from usvlink.hull import hull_circumradius

# Paper Table 2-3 values: every generated scenario uses them, so campaign runs compare with the paper's.
PAPER_LIMITS = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15.0)
PAPER_GAINS = GainsConfig()
PAPER_BOAT = BoatConfig()
SHAPES_ANY_N = ("line-abreast", "column", "wedge", "diamond")


@dataclass(frozen=True)
class GeneratorOptions:
    """Ranges the generator draws from (inclusive)."""

    boats: tuple[int, int] = (3, 12)
    obstacles: tuple[int, int] = (3, 15)
    radius_m: tuple[float, float] = (0.5, 5.0)
    distance_m: tuple[float, float] = (30.0, 50.0)      # start to goal
    spacing_m: tuple[float, float] = (2.5, 4.0)         # formation spacing
    shapes: tuple[str, ...] = SHAPES_ANY_N + ("paper-triangle",)
    moving_fraction: float = 0.2                         # share of obstacles that move
    moving_speed_mps: tuple[float, float] = (0.01, 0.05)
    corridor_cell_m: float = 0.5
    max_tries: int = 200

    def __post_init__(self) -> None:
        for name in ("boats", "obstacles", "radius_m", "distance_m", "spacing_m", "moving_speed_mps"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: {lo} > {hi}")
        if self.boats[0] < 1 or self.obstacles[0] < 0 or self.radius_m[0] <= 0:
            raise ValueError("boats >= 1, obstacles >= 0, radius_m > 0")
        if not set(self.shapes) <= set(SHAPES_ANY_N + ("paper-triangle",)):
            raise ValueError(f"unknown shapes in {self.shapes}")


SMALL = GeneratorOptions(boats=(3, 6), obstacles=(3, 6), radius_m=(0.5, 3.0), distance_m=(15.0, 20.0))
"""Quick scenarios for the test suite: fewer boats and obstacles, a shorter way."""


def _formation_extent(shape: str, n: int, spacing: float) -> float:
    from usvlink.planner.formation import shape_pairs

    pairs = shape_pairs(shape, n, spacing)
    return max((d for _, d in pairs), default=0.0)


def _segment_point_distance(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> float:
    ab = b - a
    den = float(ab @ ab)
    t = 0.0 if den == 0 else min(1.0, max(0.0, float((p - a) @ ab) / den))
    return float(np.linalg.norm(p - (a + t * ab)))


def corridor_exists(start: np.ndarray, goal: np.ndarray, centres: np.ndarray, radii: np.ndarray,
                    inflate_m: float, cell_m: float) -> bool:
    """A single boat can get from start to goal: a grid path around the circles grown by inflate_m."""
    from usvlink.planner.stall import Capsules, grid_path

    caps = Capsules(np.asarray(centres, float).reshape(-1, 2), np.asarray(centres, float).reshape(-1, 2),
                    np.asarray(radii, float).reshape(-1))
    return grid_path(np.asarray(start, float), np.asarray(goal, float), caps, inflate_m, cell_m) is not None


def generate(seed: int, options: GeneratorOptions = GeneratorOptions(), safety: SafetyConfig | None = None,
             planner: str = "safe") -> ScenarioConfig:
    """The scenario of ``seed`` (deterministic for a given seed and options)."""
    safety = safety or SafetyConfig()
    rng = np.random.default_rng(seed)
    o = options
    hull_r = hull_circumradius(PAPER_BOAT.length_m, PAPER_BOAT.width_m)
    inflate = hull_r + safety.margin_m
    for _ in range(o.max_tries):
        n = int(rng.integers(o.boats[0], o.boats[1] + 1))
        shapes = [s for s in o.shapes if s != "paper-triangle" or n == 6] or list(SHAPES_ANY_N)
        shape = str(rng.choice(shapes))
        spacing = float(rng.uniform(*o.spacing_m))
        extent = _formation_extent(shape, n, spacing)
        dist = float(rng.uniform(*o.distance_m))
        bearing = float(rng.uniform(-math.pi, math.pi))
        start = np.zeros(2)
        u = np.array([math.cos(bearing), math.sin(bearing)])
        goal = dist * u
        heading = bearing + float(rng.uniform(-math.radians(30), math.radians(30)))
        # keep the formation's area clear at both ends (any final heading) plus a band to manoeuvre
        clear = extent + hull_r + safety.margin_m + 1.0
        band = max(6.0, extent + 4.0)
        horizon_s = 3.0 * dist / PAPER_LIMITS.leader_speed_mps
        m = int(rng.integers(o.obstacles[0], o.obstacles[1] + 1))
        obstacles: list[ObstacleConfig] = []
        attempts = 0
        while len(obstacles) < m and attempts < 50 * m:
            attempts += 1
            r = float(rng.uniform(*o.radius_m))
            along = float(rng.uniform(0.0, dist))
            across = float(rng.uniform(-band, band))
            c = start + along * u + across * np.array([-u[1], u[0]])
            vel = np.zeros(2)
            if rng.random() < o.moving_fraction:
                sp = float(rng.uniform(*o.moving_speed_mps))
                a = float(rng.uniform(-math.pi, math.pi))
                vel = sp * np.array([math.cos(a), math.sin(a)])
            end = c + vel * horizon_s
            if (_segment_point_distance(c, end, start) < r + clear
                    or _segment_point_distance(c, end, goal) < r + clear):
                continue
            obstacles.append(ObstacleConfig(x_m=round(float(c[0]), 3), y_m=round(float(c[1]), 3), radius_m=round(r, 3),
                                            vx_mps=round(float(vel[0]), 4), vy_mps=round(float(vel[1]), 4)))
        if len(obstacles) < o.obstacles[0]:
            continue
        centres = np.array([[ob.x_m, ob.y_m] for ob in obstacles]).reshape(-1, 2)
        radii = np.array([ob.radius_m for ob in obstacles])
        if not corridor_exists(start, goal, centres, radii, inflate, o.corridor_cell_m):
            continue
        return ScenarioConfig(
            name=f"campaign seed {seed}: {n} boats {shape}, {len(obstacles)} obstacles "
                 f"({sum(1 for ob in obstacles if ob.vx_mps or ob.vy_mps)} moving), {dist:.1f} m",
            planner=planner,
            dt_s=1.0,
            goal=PointConfig(x_m=round(float(goal[0]), 3), y_m=round(float(goal[1]), 3)),
            limits=PAPER_LIMITS,
            gains=PAPER_GAINS,
            boat=PAPER_BOAT,
            formation=FormationConfig(shape=shape, spacing_m=round(spacing, 3), boats=n),
            start=PoseConfig(x_m=0.0, y_m=0.0, heading_deg=round(math.degrees(heading), 3)),
            obstacles=tuple(obstacles),
            max_iterations=int(math.ceil(3.0 * dist / PAPER_LIMITS.leader_speed_mps)) + 600,
            safety=safety,
        )
    raise RuntimeError(f"seed {seed}: no scenario with a free corridor in {o.max_tries} tries")
