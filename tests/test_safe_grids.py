"""The safe planner's neighbour grids and batched per-boat work give exactly what the brute-force computations
give: bit for bit, on random scenes (hypothesis) and on the benchmark's scenes."""
from __future__ import annotations

import heapq
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usvlink.hull import planar_norm
from usvlink.planner.stall import MAX_GRID_CELLS, SQRT2, Capsules, _shorten, closest_on_segments, grid_path


def _same(a, b) -> bool:
    if a is None or b is None:
        return a is None and b is None
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 300), st.integers(0, 40), st.sampled_from([1.0, 100.0]))
def test_cell_index_gives_every_pair_within_reach_once_in_row_major_order(seed, m, n, spread):
    """Points spread wide (the box much larger than the points: looked up in the sorted keys) or not (a
    table of every cell), queries of any reach, inside the points' box or off it."""
    from usvlink.planner.neighbours import CellIndex
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-50, 50, (m, 2)) * spread
    q = rng.uniform(-60, 60, (n, 2)) * spread ** 0.5
    reach = rng.uniform(0, 20, n)
    qi, cj = CellIndex(pts, float(rng.uniform(0.5, 10))).near(q, reach)
    within = planar_norm(q[:, None, :] - pts[None]) <= reach[:, None]
    got = set(zip(qi.tolist(), cj.tolist()))
    assert set(zip(*(x.tolist() for x in np.nonzero(within)))) <= got and len(got) == len(qi)
    assert (np.diff(qi * max(m, 1) + cj) > 0).all()


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 300), st.integers(0, 30), st.sampled_from([0.0, 3.0, 40.0]))
def test_cell_index_along_a_segment_gives_every_point_within_reach_of_it_once(seed, m, n, length):
    """Segments of any length and direction (vertical and horizontal ones too), points near and far."""
    from usvlink.planner.neighbours import CellIndex
    from usvlink.planner.stall import segment_distance
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-50, 50, (m, 2)) * (30.0 if seed % 4 == 0 else 1.0)
    a = rng.uniform(-60, 60, (n, 2))
    b = a + rng.normal(size=(n, 2)) * length
    if n > 1:
        b[0, 0], b[1, 1] = a[0, 0], a[1, 1]
    reach = rng.uniform(0, 10, n)
    qi, cj = CellIndex(pts, float(rng.uniform(0.5, 10))).along(a, b, reach)
    got = set(zip(qi.tolist(), cj.tolist()))
    within = segment_distance(a[:, None], b[:, None], pts[None], pts[None]) <= reach[:, None]
    assert set(zip(*(x.tolist() for x in np.nonzero(within)))) <= got and len(got) == len(qi)


def _grid_path_as_first_written(start: np.ndarray, target: np.ndarray, caps: Capsules, inflate_m: float, cell_m: float,
              pad_m: float | None = None, tight_inflate_m: float | None = None,
              tight_cost: float = 10.0, partial: bool = False, tight_radius_m: float = 1.5,
              complete: bool = False) -> np.ndarray | None:
    """grid_path as first written (every capsule against every cell, A* on numpy arrays): the reference.

    A* on an occupancy grid from start to target around capsules grown by inflate_m.

    With ``tight_inflate_m`` (< inflate_m), cells between the two growths and
    within ``tight_radius_m`` of a start inside the full growth are not blocked but cost
    ``tight_cost`` times more: a boat squeezed into a tight spot can still find
    its way out; everywhere else the path keeps the full growth.
    Returns the path (P, 2) from start to target, shortened by line of sight
    (at the full growth, so it never cuts through a gap the search kept closed), or None when none exists; with ``partial``, the path
    to the reachable cell nearest the target instead (None only if that is the start).
    The start and target cells count as free (a boat may start inside the grown band).
    With ``complete``, a cell is blocked only if its centre is within inflate_m minus half a cell
    diagonal of a capsule (cells in that slack band cost ``tight_cost`` times more): then every
    continuous path that keeps inflate_m passes only through free cells, 4-connected, so the search
    never reports "no path" where a boat could go (a gap a little wider than two growths can
    otherwise fall between the cell centres). Without it (the campaign generator) the grid is sound
    instead: a path it finds keeps about inflate_m everywhere.
    """
    start = np.asarray(start, float)
    target = np.asarray(target, float)
    if pad_m is None:
        # room to go round the largest obstacle on either side of the start-target box; if that is
        # not enough, once more with twice the room before saying there is no way
        pad_m = 10.0 + 2.0 * float(caps.r.max(initial=0.0)) + 2.0 * inflate_m
        path = _grid_path_as_first_written(start, target, caps, inflate_m, cell_m, pad_m, tight_inflate_m, tight_cost, False,
                         tight_radius_m, complete)
        if path is None:
            path = _grid_path_as_first_written(start, target, caps, inflate_m, cell_m, 2 * pad_m, tight_inflate_m, tight_cost,
                             partial, tight_radius_m, complete)
        return path
    lo = np.minimum(start, target) - pad_m
    hi = np.maximum(start, target) + pad_m
    cell = max(cell_m, float(np.max(hi - lo)) / MAX_GRID_CELLS)
    nx = int(math.ceil((hi[0] - lo[0]) / cell)) + 1
    ny = int(math.ceil((hi[1] - lo[1]) / cell)) + 1
    xs = lo[0] + cell * np.arange(nx)
    ys = lo[1] + cell * np.arange(ny)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    centres = np.stack([gx.ravel(), gy.ravel()], axis=-1)
    block = inflate_m - (0.5 * SQRT2 * cell if complete else 0.0)
    tight = block if tight_inflate_m is None else min(tight_inflate_m, block)
    occupied = np.zeros(len(centres), bool)
    narrow = np.zeros(len(centres), bool)
    # the tight growth only helps a boat that is squeezed now (its start is inside the full growth,
    # or so near it that the cells round it are)
    squeezed = len(caps) > 0 and bool(np.min(planar_norm(
        start - closest_on_segments(start[None], caps.a, caps.b)) - caps.r) <= inflate_m + SQRT2 * cell)
    near_start = (planar_norm(centres - start) <= tight_radius_m) & squeezed
    for j in range(len(caps)):
        near = closest_on_segments(centres, caps.a[j], caps.b[j])
        d = planar_norm(centres - near) - caps.r[j]
        occupied |= d <= np.where(near_start, tight, block)
        narrow |= d <= inflate_m
    cost = np.where(narrow & ~occupied, tight_cost, 1.0).reshape(nx, ny)
    occupied = occupied.reshape(nx, ny)

    def cell_of(p):
        return (int(round((p[0] - lo[0]) / cell)), int(round((p[1] - lo[1]) / cell)))

    s, t = cell_of(start), cell_of(target)
    occupied[s] = False
    occupied[t] = False
    free = ~occupied
    # A*, octile heuristic, no corner cutting
    g = np.full((nx, ny), np.inf)
    parent = -np.ones((nx, ny), dtype=np.int64)
    g[s] = 0.0

    def h(c):
        dx, dy = abs(c[0] - t[0]), abs(c[1] - t[1])
        return (dx + dy) + (SQRT2 - 2) * min(dx, dy)

    heap = [(h(s), 0.0, s)]
    moves = [(1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
             (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2)]
    found = False
    best, best_h = s, h(s)
    while heap:
        _, gc, c = heapq.heappop(heap)
        if c == t:
            found = True
            break
        hc = h(c)
        if hc < best_h:
            best, best_h = c, hc
        if gc > g[c]:
            continue
        cx, cy = c
        for dx, dy, w in moves:
            x, y = cx + dx, cy + dy
            if not (0 <= x < nx and 0 <= y < ny) or not free[x, y]:
                continue
            if dx and dy and not (free[cx + dx, cy] and free[cx, cy + dy]):
                continue
            ng = gc + w * 0.5 * (cost[cx, cy] + cost[x, y])
            if ng < g[x, y]:
                g[x, y] = ng
                parent[x, y] = cx * ny + cy
                heapq.heappush(heap, (ng + h((x, y)), ng, (x, y)))
    if not found:
        if not partial or best == s:
            return None
        t = best
        target = np.array([lo[0] + cell * t[0], lo[1] + cell * t[1]])
    cells = [t]
    while cells[-1] != s:
        k = parent[cells[-1]]
        cells.append((int(k // ny), int(k % ny)))
    cells.reverse()
    pts = np.array([[lo[0] + cell * cx, lo[1] + cell * cy] for cx, cy in cells])
    pts[0], pts[-1] = start, target
    return _shorten(pts, caps, inflate_m)




@st.composite
def path_searches(draw):
    """1-40 capsules (some moving, some overlapping, some far outside the search box) round a start and a target
    up to 30 m apart, the planner's growths and cells, sound or complete, partial or not."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    m = draw(st.integers(1, 40))
    spread = draw(st.sampled_from([8.0, 20.0, 60.0]))
    a = rng.uniform(-spread, spread, (m, 2))
    b = a + rng.normal(size=(m, 2)) * 2.0 * rng.integers(0, 2, (m, 1))
    caps = Capsules(a, b, rng.uniform(0.3, 3.0, m))
    start = rng.uniform(-10, 10, 2)
    target = start + rng.uniform(-30, 30, 2)
    inflate = draw(st.sampled_from([0.94, 0.5, 1.3]))
    cell = draw(st.sampled_from([0.5, 0.3, 1.0]))
    tight = draw(st.sampled_from([None, 0.45]))
    return start, target, caps, inflate, cell, dict(tight_inflate_m=tight, partial=draw(st.booleans()),
                                                   complete=draw(st.booleans()))


@settings(max_examples=120, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path_searches())
def test_grid_path_with_capsule_windows_and_flat_a_star_is_the_first_written(search):
    start, target, caps, inflate, cell, kw = search
    assert _same(grid_path(start, target, caps, inflate, cell, **kw),
                 _grid_path_as_first_written(start, target, caps, inflate, cell, **kw))


# ---------------------------------------------------------------- the whole step, grids against brute force

from dataclasses import replace  # noqa: E402

from usvlink.config import BoatConfig, FormationConfig, GainsConfig, LimitsConfig, SafetyConfig  # noqa: E402
from usvlink.planner import FleetState, Obstacles, initial_state, neighbours, safe  # noqa: E402
from usvlink.planner.params import build_params  # noqa: E402

BRUTE_FORCE = 10**15


@st.composite
def scenes(draw):
    """2-9 boats (skid or rudder steering, braking or not, a formation turn rate and feed forward or not) in a
    formation among 0-14 circles (some moving, some close together: gap fillers), a goal beyond, followers
    scattered round their slots; with fixed stations (station keeping at the goal) or without. Short stall
    windows, so that escapes (searches, sub-goals, the leader's track) come within the steps run."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(2, 9))
    m = draw(st.integers(0, 14))
    rudder = draw(st.booleans())
    safety = SafetyConfig(stall_window_s=draw(st.sampled_from([3.0, 6.0, 60.0])), give_up_s=20.0,
                          brake_decel_mps2=draw(st.sampled_from([None, 0.5])),
                          formation_turn_rate_dps=draw(st.sampled_from([None, 10.0])),
                          slot_time_constant_s=draw(st.sampled_from([None, 2.0])))
    params = build_params(dt_s=draw(st.sampled_from([0.5, 1.0])),
                          limits=LimitsConfig(leader_speed_mps=0.3, follower_max_speed_mps=0.6, max_turn_rate_dps=20),
                          gains=GainsConfig(),
                          boat=BoatConfig(steering="rudder" if rudder else "skid", turn_radius_m=0.9,
                                          steerage_speed_mps=0.2),
                          formation=FormationConfig(shape=draw(st.sampled_from(["diamond", "line-abreast", "column", "wedge"])),
                                                    spacing_m=draw(st.sampled_from([2.5, 3.0, 5.0]))),
                          n_boats=n, safety=safety)
    state = initial_state(params, 0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))
    jitter = rng.normal(size=(n, 2)) * draw(st.sampled_from([0.0, 0.5, 2.0]))
    jitter[0] = 0.0
    state = FleetState(state.positions + jitter, state.headings + rng.normal(size=n) * 0.3,
                       rng.uniform(0, 0.3, n), state.formation_heading)
    goal = rng.uniform(-25, 25, 2)
    centres = rng.uniform(-20, 20, (m, 2))
    if m > 1:
        centres[1] = centres[0] + [rng.uniform(2.0, 4.5), 0.0]          # a narrow gap (a filler)
    radii = rng.uniform(0.3, 2.5, m)
    clear = np.array([(np.hypot(*(state.positions - c).T) > r + 1.2).all() for c, r in zip(centres, radii)], bool)
    centres, radii = centres[clear].reshape(-1, 2), radii[clear]
    vel = rng.normal(size=(len(radii), 2)) * 0.2 * rng.integers(0, 2, (len(radii), 1))
    stations = None
    if draw(st.booleans()):
        stations = goal + rng.normal(size=(n, 2)) * 4.0
        stations[0] = goal
    return params, state, goal, Obstacles(centres, radii, vel), stations, draw(st.integers(4, 14))


def _run(params, state, goal, obstacles, stations, steps, grid_min_pairs):
    old = neighbours.GRID_MIN_PAIRS
    neighbours.GRID_MIN_PAIRS = grid_min_pairs
    params = replace(params, grid_min_pairs=grid_min_pairs)
    out = []
    try:
        for _ in range(steps):
            r = safe.step(params, state, goal, obstacles, None, stations)
            state = r.state
            mem = state.memory
            out.append([state.positions, state.headings, state.speeds, np.array(state.formation_heading), r.slots,
                        r.velocities, r.in_slot, r.repelled, r.reference, r.wanted_headings, r.forces["attraction"],
                        r.forces["repulsion"], np.array(str(r.stall_reason)), mem.turn_sign, mem.trail,
                        np.array([str(p) for p in mem.progress]), np.array(list(mem.escape_steps))]
                       + [np.zeros(0) if p is None else p for p in mem.paths])
            obstacles = obstacles.moved(params.dt_s)
    finally:
        neighbours.GRID_MIN_PAIRS = old
    return out


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(scenes())
def test_the_step_on_neighbour_grids_decides_as_on_every_pair(scene):
    """Every output of every step, and what the planner carries from step to step, bit for bit."""
    params, state, goal, obstacles, stations, steps = scene
    dense = _run(params, state, goal, obstacles, stations, steps, BRUTE_FORCE)
    grid = _run(params, state, goal, obstacles, stations, steps, 0)
    for k, (a, b) in enumerate(zip(dense, grid)):
        assert len(a) == len(b), k
        for f, (x, y) in enumerate(zip(a, b)):
            assert _same(x, y), (k, f)


# ---------------------------------------------------------------- per-boat work done for all boats at once

def _capsules(rng, m):
    a = rng.uniform(0, 12, (m, 2))
    return Capsules(a, a + rng.normal(size=(m, 2)) * rng.integers(0, 2, (m, 1)), rng.uniform(0.2, 2.0, m))


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_sight_and_look_ahead_for_all_boats_at_once_are_each_boats_own(seed, grid):
    """line_of_sight_each and lookahead_points (each boat's own circle left out) give what line_of_sight and
    lookahead_point give boat by boat against the capsules and the other boats' circles (safe._with_boats),
    with the grids or on every pair; paths with ties in distance, boats on a path point."""
    from usvlink.planner import safe as safe_planner
    from usvlink.planner.stall import line_of_sight, line_of_sight_each, lookahead_point, lookahead_points
    rng = np.random.default_rng(seed)
    caps = _capsules(rng, int(rng.integers(0, 9)))
    n = int(rng.integers(1, 7))
    pos = rng.uniform(0, 12, (n, 2))
    paths = [np.round(rng.uniform(0, 12, (int(rng.integers(1, 8)), 2)) * 2) / 2 for _ in range(n)]
    if n > 1:
        paths[1][0] = paths[1][-1]                  # two points as near as each other
        pos[0] = paths[0][0]
    targets = rng.uniform(0, 12, (n, 2))
    old = neighbours.GRID_MIN_PAIRS
    neighbours.GRID_MIN_PAIRS = 0 if grid else BRUTE_FORCE
    try:
        every = safe_planner._with_boats(caps, pos, None, 0.64)
        own = len(caps) + np.arange(n)
        seen = line_of_sight_each(pos, targets, every, 0.5, own)
        ahead = lookahead_points(pos, paths, every, 0.5, own)
        for i in range(n):
            mine = safe_planner._with_boats(caps, pos, i, 0.64)
            assert seen[i] == line_of_sight(pos[i], targets[i][None], mine, 0.5)[0]
            point, k = lookahead_point(pos[i], paths[i], mine, 0.5)
            assert ahead[i][1] == k and _same(ahead[i][0], point)
    finally:
        neighbours.GRID_MIN_PAIRS = old


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_trail_points_for_all_boats_at_once_are_the_argmin_over_each_boats_seen_points(seed, grid):
    from usvlink.planner import safe as safe_planner
    from usvlink.planner.stall import line_of_sight
    rng = np.random.default_rng(seed)
    caps = _capsules(rng, int(rng.integers(1, 6)))
    pts = np.cumsum(rng.normal(size=(int(rng.integers(2, 60)), 2)) * 0.4, axis=0) + 6.0
    behind = np.concatenate([[0.0], np.cumsum(planar_norm(pts[1:] - pts[:-1]))])
    if seed % 3 == 0:
        behind = np.round(behind)                                      # ties: the first in track order wins
    ps = rng.uniform(0, 12, (int(rng.integers(1, 8)), 2))
    wants = rng.uniform(0, behind[-1] + 1.0, len(ps))
    old = neighbours.GRID_MIN_PAIRS
    neighbours.GRID_MIN_PAIRS = 0 if grid else BRUTE_FORCE
    try:
        for batch in (1, 3, 12):
            got = safe_planner._trail_points(ps, pts, behind, wants, caps, 0.5, batch)
            for p, want, j in zip(ps, wants, got):
                seen = line_of_sight(p, pts, caps, 0.5)
                expected = int(np.nonzero(seen)[0][np.argmin(np.abs(behind[seen] - want))]) if seen.any() else None
                assert j == expected
    finally:
        neighbours.GRID_MIN_PAIRS = old
