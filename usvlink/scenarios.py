"""Seeded random scenarios for `usvlink campaign`.

One seed gives one :class:`ScenarioConfig`: 3-12 boats in a formation, 3-15
circular obstacles of radius 0.5-5 m between start and goal, some of them
moving, with the paper's speeds, turn rate, gains and hull (Tables 2-3).

Each seed first draws its layout kind (from a stream of its own, so that the
kind "shape" gives exactly the scenario the generator gave that seed before
the other kinds existed; CLASSIC draws only that kind):

- shape: a named shape at 2.5-4 m spacing;
- tight: a named shape whose neighbouring hulls at the slots are 0.1-1 m apart
  (down to the fitting limit, safety.hard_margin_m, plus the filter's sampling slack);
- random: random slots behind and beside the leader (some overlap: refused at load);
- column: in line astern, 3-12 boats, hulls 0.1-3 m apart;
- goal-obstacles: a named shape whose goal lies among obstacles (slots beside or
  inside them once the leader is there).

Each scenario is tagged (:class:`Layout`) with its kind and its tightness, the
hull gap at the slots (usvlink.planner.formation.tightest_slot_pair). Only
scenarios in which a single boat has a collision-free corridor from start to
goal are kept: the generator searches a path on an occupancy grid (the safe
planner's own search, usvlink.planner.stall.grid_path) with the obstacles, at
their start positions, grown by the hull's circumradius plus the safety margin,
and draws again (same seed stream) until one exists.

Start and goal areas are kept clear of obstacles, moving ones included for the
whole run, so that the formation fits at both ends whatever its final heading;
in goal-obstacles scenarios only the leader's own station at the goal is.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from usvlink.config import (BoatConfig, FormationConfig, GainsConfig, LimitsConfig, ObstacleConfig, PointConfig,
                            PoseConfig, SafetyConfig, ScenarioConfig, SlotConfig)
from usvlink.hull import hull_circumradius

# Paper Table 2-3 values: every generated scenario uses them, so campaign runs compare with the paper's.
PAPER_LIMITS = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15.0)
PAPER_GAINS = GainsConfig()
PAPER_BOAT = BoatConfig()
SHAPES_ANY_N = ("line-abreast", "column", "wedge", "diamond")
LAYOUTS = ("shape", "tight", "random", "column", "goal-obstacles")
# the layout kind is drawn from the seed's second stream: the first stays what it was before there were kinds
LAYOUT_STREAM = 13
# tightness by the hull gap at the slots (m): below the first bound "tight", then "close", then "open"
TIGHTNESS_BOUNDS_M = (0.5, 1.5)
TIGHTNESS = ("no fit", "tight", "close", "open")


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
    layouts: tuple[str, ...] = LAYOUTS                   # drawn with equal weight per seed
    # hull gap at the slots of a tight layout and of a column: from the fitting limit (safety.hard_margin_m,
    # 0.05 m) plus the filter's sampling slack (SAMPLE_TOLERANCE_M): hulls closer than that cannot be moved
    # alongside each other at all (the filter's sampled bound is conservative by half a sample step)
    tight_gap_m: tuple[float, float] = (0.1, 1.0)
    column_boats: tuple[int, int] = (3, 12)
    column_gap_m: tuple[float, float] = (0.1, 3.0)
    goal_obstacles: tuple[int, int] = (2, 4)             # of the obstacles, this many round the goal

    def __post_init__(self) -> None:
        for name in ("boats", "obstacles", "radius_m", "distance_m", "spacing_m", "moving_speed_mps", "tight_gap_m",
                     "column_boats", "column_gap_m", "goal_obstacles"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"{name}: {lo} > {hi}")
        if self.boats[0] < 1 or self.obstacles[0] < 0 or self.radius_m[0] <= 0:
            raise ValueError("boats >= 1, obstacles >= 0, radius_m > 0")
        if not set(self.shapes) <= set(SHAPES_ANY_N + ("paper-triangle",)):
            raise ValueError(f"unknown shapes in {self.shapes}")
        if not self.layouts or not set(self.layouts) <= set(LAYOUTS):
            raise ValueError(f"layouts: one or more of {LAYOUTS}, not {self.layouts}")


CLASSIC = GeneratorOptions(layouts=("shape",))
"""The generator before layout kinds: named shapes at 2.5-4 m only (every seed's scenario as it was)."""


SMALL = GeneratorOptions(boats=(3, 6), obstacles=(3, 6), radius_m=(0.5, 3.0), distance_m=(15.0, 20.0),
                         layouts=("shape",))
"""Quick scenarios for the test suite: fewer boats and obstacles, a shorter way."""


@dataclass(frozen=True)
class Layout:
    """What kind of formation a generated scenario has, and how tight it is."""

    kind: str              # one of LAYOUTS
    slot_gap_m: float      # hull to hull, the tightest pair with every boat at its slot (negative: overlap)
    tightness: str         # one of TIGHTNESS, by slot_gap_m (TIGHTNESS_BOUNDS_M; "no fit": below the hard margin)


@dataclass(frozen=True)
class Generated:
    config: ScenarioConfig
    layout: Layout


def tightness_of(slot_gap_m: float, hard_margin_m: float) -> str:
    """The tightness bucket of a hull gap at the slots."""
    if slot_gap_m < hard_margin_m:
        return TIGHTNESS[0]
    if slot_gap_m < TIGHTNESS_BOUNDS_M[0]:
        return TIGHTNESS[1]
    return TIGHTNESS[2] if slot_gap_m < TIGHTNESS_BOUNDS_M[1] else TIGHTNESS[3]


def _slot_gap(formation: FormationConfig, n: int) -> float:
    from usvlink.planner.formation import formation_offsets, tightest_slot_pair

    pair = tightest_slot_pair(formation_offsets(formation, n), PAPER_BOAT.length_m, PAPER_BOAT.width_m)
    return math.inf if pair is None else pair.clearance_m


def _formation_extent(formation: FormationConfig, n: int) -> float:
    from usvlink.planner.formation import formation_pairs

    return max((d for _, d in formation_pairs(formation, n)), default=0.0)


def _spacing_for_gap(shape: str, n: int, gap_m: float) -> float:
    """The spacing (to the mm, rounded up) at which a named shape's tightest hull gap at the slots is gap_m:
    every slot scales with the spacing, so the gap grows with it (bisection)."""
    lo, hi = 0.0, 10.0 + gap_m
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if _slot_gap(FormationConfig(shape=shape, spacing_m=mid, boats=n), n) < gap_m:
            lo = mid
        else:
            hi = mid
    return math.ceil(hi * 1000.0) / 1000.0


def _random_slots(rng: np.random.Generator, n: int) -> tuple[SlotConfig, ...]:
    """n - 1 slots drawn in a box behind and beside the leader (body frame, x ahead, y to port), 3-12 m^2 of
    it per boat, no two centres (the leader's included) closer than a distance drawn from 0.9-2.5 m: hulls of
    1 x 0.8 m may overlap end to end (a formation that does not fit, refused at load), never on one point."""
    k = n - 1
    apart = float(rng.uniform(0.9, 2.5))
    area = k * float(rng.uniform(3.0, 12.0))
    depth = math.sqrt(area * float(rng.uniform(0.5, 2.0)))
    width = area / depth
    pts = [np.zeros(2)]
    tries = 0
    while len(pts) < n and tries < 1000:
        tries += 1
        q = np.array([float(rng.uniform(-depth, 0.5)), float(rng.uniform(-0.5 * width, 0.5 * width))])
        if min(float(np.hypot(*(q - p))) for p in pts) >= apart:
            pts.append(q)
    while len(pts) < n:     # (a crowded box: the rest astern in a column)
        pts.append(np.array([min(float(p[0]) for p in pts) - max(apart, 1.5), 0.0]))
    # the paper's bearing convention (ERRATA 7): alpha - 90 deg is the bearing in the body frame
    return tuple(SlotConfig(bearing_deg=round((math.degrees(math.atan2(q[1], q[0])) + 90.0) % 360.0, 3),
                            distance_m=round(float(np.hypot(*q)), 3)) for q in pts[1:])


def _draw_formation(rng: np.random.Generator, o: GeneratorOptions, kind: str,
                    hard_margin_m: float) -> tuple[FormationConfig, str, float]:
    """The formation of a layout kind, a short description of it and its extent (the farthest slot from the
    leader). The kind "shape" makes exactly the draws the generator made before kinds existed (its extent from
    the spacing as drawn, not as rounded, as then)."""
    if kind in ("shape", "goal-obstacles"):
        n = int(rng.integers(o.boats[0], o.boats[1] + 1))
        shapes = [s for s in o.shapes if s != "paper-triangle" or n == 6] or list(SHAPES_ANY_N)
        shape = str(rng.choice(shapes))
        spacing = float(rng.uniform(*o.spacing_m))
        f = FormationConfig(shape=shape, spacing_m=round(spacing, 3), boats=n)
        return f, f"{n} boats {shape}", _formation_extent(replace(f, spacing_m=spacing), n)
    if kind == "tight":
        n = int(rng.integers(o.boats[0], o.boats[1] + 1))
        shapes = [s for s in o.shapes if s != "paper-triangle" or n == 6] or list(SHAPES_ANY_N)
        shape = str(rng.choice(shapes))
        gap = max(float(rng.uniform(*o.tight_gap_m)), hard_margin_m)
        f = FormationConfig(shape=shape, spacing_m=_spacing_for_gap(shape, n, gap), boats=n)
        return f, f"{n} boats {shape}, slot gap {gap:.2f} m", _formation_extent(f, n)
    if kind == "column":
        n = int(rng.integers(o.column_boats[0], o.column_boats[1] + 1))
        gap = max(float(rng.uniform(*o.column_gap_m)), hard_margin_m)
        f = FormationConfig(shape="column", spacing_m=_spacing_for_gap("column", n, gap), boats=n)
        return f, f"{n} boats column, slot gap {gap:.2f} m", _formation_extent(f, n)
    if kind == "random":
        n = int(rng.integers(o.boats[0], o.boats[1] + 1))
        f = FormationConfig(slots=_random_slots(rng, n))
        return f, f"{n} boats random slots", _formation_extent(f, n)
    raise ValueError(f"unknown layout kind {kind!r}")


def layout_kind(seed: int, options: GeneratorOptions) -> str:
    """The layout kind of ``seed``: drawn from its own stream, so the other draws are the same for every kind."""
    if len(options.layouts) == 1:
        return options.layouts[0]
    return str(np.random.default_rng([seed, LAYOUT_STREAM]).choice(list(options.layouts)))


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
    return generate_layout(seed, options, safety, planner).config


def generate_layout(seed: int, options: GeneratorOptions = GeneratorOptions(), safety: SafetyConfig | None = None,
                    planner: str = "safe") -> Generated:
    """The scenario of ``seed`` with its layout tag."""
    safety = safety or SafetyConfig()
    kind = layout_kind(seed, options)
    rng = np.random.default_rng(seed)
    o = options
    hull_r = hull_circumradius(PAPER_BOAT.length_m, PAPER_BOAT.width_m)
    inflate = hull_r + safety.margin_m
    for _ in range(o.max_tries):
        formation, what, extent = _draw_formation(rng, o, kind, safety.hard_margin_m)
        n = len(formation.slots) + 1 if formation.slots is not None else int(formation.boats)
        dist = float(rng.uniform(*o.distance_m))
        bearing = float(rng.uniform(-math.pi, math.pi))
        start = np.zeros(2)
        u = np.array([math.cos(bearing), math.sin(bearing)])
        goal = dist * u
        heading = bearing + float(rng.uniform(-math.radians(30), math.radians(30)))
        # keep the formation's area clear at both ends (any final heading) plus a band to manoeuvre
        clear = extent + hull_r + safety.margin_m + 1.0
        # goal-obstacles: only the leader's station is kept clear at the goal (its hull at any heading and the
        # margin, and a step to arrive), so that slots end beside or inside obstacles
        goal_clear = clear if kind != "goal-obstacles" else hull_r + safety.margin_m + 0.5
        band = max(6.0, extent + 4.0)
        horizon_s = 3.0 * dist / PAPER_LIMITS.leader_speed_mps
        m = int(rng.integers(o.obstacles[0], o.obstacles[1] + 1))
        at_goal = int(rng.integers(o.goal_obstacles[0], o.goal_obstacles[1] + 1)) if kind == "goal-obstacles" else 0
        obstacles: list[ObstacleConfig] = []
        attempts = 0
        while len(obstacles) < m and attempts < 50 * m:
            attempts += 1
            r = float(rng.uniform(*o.radius_m))
            if len(obstacles) < at_goal:
                # round the goal, its edge within the formation's extent of it: static
                a = float(rng.uniform(-math.pi, math.pi))
                c = goal + (r + float(rng.uniform(goal_clear, goal_clear + extent))) * np.array([math.cos(a), math.sin(a)])
                vel = np.zeros(2)
            else:
                along = float(rng.uniform(0.0, dist))
                across = float(rng.uniform(-band, band))
                c = start + along * u + across * np.array([-u[1], u[0]])
                vel = np.zeros(2)
                if rng.random() < o.moving_fraction:
                    sp = float(rng.uniform(*o.moving_speed_mps))
                    a = float(rng.uniform(-math.pi, math.pi))
                    vel = sp * np.array([math.cos(a), math.sin(a)])
            end = c + vel * horizon_s
            near_goal = goal_clear if not (vel.any()) else clear
            if (_segment_point_distance(c, end, start) < r + clear
                    or _segment_point_distance(c, end, goal) < r + near_goal):
                continue
            obstacles.append(ObstacleConfig(x_m=round(float(c[0]), 3), y_m=round(float(c[1]), 3), radius_m=round(r, 3),
                                            vx_mps=round(float(vel[0]), 4), vy_mps=round(float(vel[1]), 4)))
        if len(obstacles) < o.obstacles[0]:
            continue
        centres = np.array([[ob.x_m, ob.y_m] for ob in obstacles]).reshape(-1, 2)
        radii = np.array([ob.radius_m for ob in obstacles])
        if not corridor_exists(start, goal, centres, radii, inflate, o.corridor_cell_m):
            continue
        tag = "" if kind == "shape" else f" [{kind}]"
        cfg = ScenarioConfig(
            name=f"campaign seed {seed}: {what}, {len(obstacles)} obstacles "
                 f"({sum(1 for ob in obstacles if ob.vx_mps or ob.vy_mps)} moving), {dist:.1f} m{tag}",
            planner=planner,
            dt_s=1.0,
            goal=PointConfig(x_m=round(float(goal[0]), 3), y_m=round(float(goal[1]), 3)),
            limits=PAPER_LIMITS,
            gains=PAPER_GAINS,
            boat=PAPER_BOAT,
            formation=formation,
            start=PoseConfig(x_m=0.0, y_m=0.0, heading_deg=round(math.degrees(heading), 3)),
            obstacles=tuple(obstacles),
            max_iterations=int(math.ceil(3.0 * dist / PAPER_LIMITS.leader_speed_mps)) + 600,
            safety=safety,
        )
        gap = _slot_gap(formation, n)
        return Generated(cfg, Layout(kind, round(gap, 4), tightness_of(gap, safety.hard_margin_m)))
    raise RuntimeError(f"seed {seed}: no scenario with a free corridor in {o.max_tries} tries")
