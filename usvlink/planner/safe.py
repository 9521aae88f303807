"""`planner: safe`, the production planner: the paper's structure, without its failure modes.

It keeps the paper's method (ERRATA.md readings): APF attraction and repulsion
(Eqs 1-5, 7, 16), the capped attraction (Eqs 8, 17), virtual-structure slots
(Eqs 6, 15), leader-follower (the leader moves first, followers update
simultaneously, ERRATA 12), the turn limit (Eqs 12-13, 21-22) and speed
limits (Eqs 14, 25). Each departure is marked ``DEPARTURE`` below with its reason;
docs/departures.md gives their measured effect.

Per step: the leader's proposal, through the safety filter; the slots from the
leader's new pose; the followers' proposals, through the filter (leader's
motion committed first); progress, stall detection and escapes (stall.py).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np

from usvlink.hull import (clip, einsum, hull_circumradius, planar_norm, planar_stack, rect_circle_clearance,
                          rect_rect_clearance, rect_rect_clearance_few)
# Eq 4's law for pairs with a given rho (forces.py); the safe planner gives it the hull gap minus the margin
from usvlink.planner.forces import _pair_forces, attraction, capped_attraction
from usvlink.planner.assignment import min_cost_assignment
from usvlink.planner.formation import resolve_stations, world_slots
from usvlink.planner.model import FleetState, Obstacles, PlannerParams, StepResult, in_slot_flags
from usvlink.planner.neighbours import CellIndex, pairs_within, use_grid
from usvlink.planner.paper import advance, desired_heading, follower_speed, limit_turn, wrap_angle
from usvlink.planner.safety import SAMPLE_TOLERANCE_M, motion_filter, rudder_turn_limit
from usvlink.planner.stall import (Capsules, Progress, closest_on_segments, grid_path, line_of_sight, line_of_sight_each,
                                   lookahead_point, lookahead_points, path_to_go, push_out, stall_kind, update_progress)

# Tangential (vortex) weight relative to the repulsion: how hard a boat slides round an
# obstacle that stands between it and its attractor.
VORTEX_GAIN = 1.0
# How much the boat's own heading counts when choosing the side to go round (hysteresis).
SIDE_HEADING_WEIGHT = 0.5
# A follower counts as out of formation (its progress is watched) beyond this many metres from its slot.
FOLLOWER_WATCH_M = 1.0
# The leader's track is kept as points this far apart, this far back beyond the farthest slot.
TRAIL_STEP_M = 0.25
TRAIL_EXTRA_M = 10.0
# Points of the track looked at for sight at a time, nearest the wanted distance behind the leader first.
TRAIL_BATCH = 12
# Room to turn: per step a boat's circle may close at most this share of its clearance above the floor
# on an obstacle, and on another boat (which may close as much itself in the same step).
CAP_SHARE_OBSTACLE = 0.5
CAP_SHARE_BOAT = 0.25
# At the goal a follower this near its station, with it in sight, drives straight at it (final_approach).
FINAL_APPROACH_M = 3.0


# ---------------------------------------------------------------- derived settings

@dataclass(frozen=True)
class SafeSettings:
    margin_m: float
    hard_margin_m: float
    influence_m: float          # rho_0 beyond the margin
    boat_influence_m: float     # rho_0 between boats (never reaching into a neighbour's slot)
    hull_radius_m: float        # circumradius of the hull
    full_speed_err: float       # rad
    stop_err: float             # rad
    horizon_s: float
    window_steps: int
    progress_m: float
    give_up_steps: int
    escape: bool
    grid_cell_m: float
    filter_on: bool
    brake_decel_mps2: float | None   # the filter also keeps each boat's braking run-out clear
    formation_turn_rad: float | None  # rad/s: how fast the formation's heading may turn (None: the leader's)
    slot_tau_s: float | None          # followers' feed-forward time constant (None: Eq 25 with dt)


# settings() of the last few parameter sets: they are fixed for a run, so derive them once
_SETTINGS_CACHE: dict[int, tuple[PlannerParams, "SafeSettings"]] = {}


def settings(params: PlannerParams) -> SafeSettings:
    """The derived settings of ``params`` (memoised per parameter object: a pure function of it)."""
    hit = _SETTINGS_CACHE.get(id(params))
    if hit is not None and hit[0] is params:
        return hit[1]
    if len(_SETTINGS_CACHE) >= 8:
        _SETTINGS_CACHE.clear()
    derived = _derive_settings(params)
    _SETTINGS_CACHE[id(params)] = (params, derived)
    return derived


def _derive_settings(params: PlannerParams) -> SafeSettings:
    s = params.safety
    v_max = max(params.leader_speed_mps, params.follower_max_speed_mps)
    omega = params.max_turn_rate_rad_s
    # DEPARTURE (influence range): the paper's rho_0 = 1 m is less than a follower needs to turn
    # away (about six steps to turn 90 deg, ERRATA). Here rho_0 covers the turning radius v/omega
    # plus two steps of travel (one to notice, one to act: the kinematic stopping distance), and
    # never less than the configured gains.influence_m.
    derived = v_max / omega + 2.0 * v_max * params.dt_s
    influence = s.influence_m if s.influence_m is not None else max(params.influence_m, derived)
    window = max(1, int(math.ceil(s.stall_window_s / params.dt_s)))
    hull_r = hull_circumradius(params.boat_length_m, params.boat_width_m)
    # DEPARTURE (boat-boat range): the boats' repulsion must not reach a boat sitting in its slot,
    # or the slot becomes unreachable (the APF equilibrium sits beside it and the follower dithers
    # there). The range stops short of the closest pair of slots, whatever the hulls' headings.
    slots = np.vstack([np.zeros((1, 2)), params.slot_offsets])
    boat_influence = influence
    if len(slots) > 1:
        d = planar_norm(slots[:, None, :] - slots[None, :, :])
        d_min = float(d[~np.eye(len(slots), dtype=bool)].min())
        boat_influence = float(np.clip(d_min - 2 * hull_r - s.margin_m - s.hard_margin_m, 0.1 * influence, influence))
    return SafeSettings(
        margin_m=s.margin_m, hard_margin_m=s.hard_margin_m, influence_m=influence,
        boat_influence_m=boat_influence, hull_radius_m=hull_r,
        full_speed_err=math.radians(s.full_speed_heading_error_deg),
        stop_err=math.radians(max(s.stop_heading_error_deg, s.full_speed_heading_error_deg + 1e-6)),
        horizon_s=s.prediction_horizon_s, window_steps=window, progress_m=s.stall_progress_m,
        give_up_steps=max(window, int(math.ceil(s.give_up_s / params.dt_s))),
        escape=s.escape == "subgoal", grid_cell_m=s.grid_cell_m, filter_on=s.safety_filter,
        brake_decel_mps2=s.brake_decel_mps2,
        formation_turn_rad=None if s.formation_turn_rate_dps is None else math.radians(s.formation_turn_rate_dps),
        slot_tau_s=s.slot_time_constant_s)


@dataclass(frozen=True)
class _Scene:
    """What a step derives from the obstacles alone (read-only arrays, shared between steps)."""

    caps: Capsules               # the obstacles as capsules over the prediction horizon
    caps_apf: Capsules           # ... and the field's gap fillers
    filter_growth: np.ndarray    # (M,) the filter's growth of each obstacle
    room_end: np.ndarray         # (M, 2) the obstacles' centres at the end of the step (Room)
    room_reach: np.ndarray       # (M,) centre distance at which a hull's circle touches each obstacle (Room)

    @functools.cached_property
    def obstacle_index(self) -> CellIndex:
        """The obstacles' centres in a cell index (Room's neighbour grid)."""
        return CellIndex(self.caps.a, max(1.0, 2.0 * float(self.room_reach.max(initial=0.0))))


# _scene() of the last few obstacle sets: the obstacles of a run seldom change from one step to the next
_SCENE_CACHE: dict[tuple, tuple[PlannerParams, _Scene]] = {}


def _scene(params: PlannerParams, st: SafeSettings, obstacles: Obstacles) -> _Scene:
    """The scene of ``obstacles`` (memoised on their values and the parameter object: a pure function of them)."""
    c, r, v = obstacles.centres, obstacles.radii, obstacles.velocities
    key = (id(params), len(r), c.tobytes(), r.tobytes(), v.tobytes())
    hit = _SCENE_CACHE.get(key)
    if hit is not None and hit[0] is params:
        return hit[1]
    if len(_SCENE_CACHE) >= 8:
        _SCENE_CACHE.clear()
    # copies: a caller may change its arrays in place later, and the cache must not see it
    c = np.array(c, float).reshape(-1, 2)
    r = np.array(r, float).reshape(-1)
    v = np.array(v, float).reshape(-1, 2)
    caps = Capsules.predicted(c, r, v, st.horizon_s)
    caps_apf = _with_gap_fillers(caps, _min_gap(params, st), params.grid_min_pairs)
    # DEPARTURE (moving obstacles, filter): the filter keeps each boat clear of a moving obstacle grown
    # by how far it moves while the boat turns round (pi / omega_m) and takes two steps, so that a boat
    # is warned while it can still turn away; it contains the obstacle, so the guarantee is kept.
    t_turn = math.pi / max(params.max_turn_rate_rad_s, 1e-9) + 2.0 * params.dt_s
    scene = _Scene(caps, caps_apf, planar_norm(v) * t_turn, c + v * params.dt_s, r + st.hull_radius_m)
    for a in (caps.a, caps.b, caps.r, caps_apf.a, caps_apf.b, caps_apf.r, scene.filter_growth, scene.room_end,
              scene.room_reach):
        a.flags.writeable = False
    _SCENE_CACHE[key] = (params, scene)
    return scene


def _min_gap(params: PlannerParams, st: SafeSettings) -> float:
    """Gaps the field and the search treat as closed: narrower than the hull's circle with the margin on
    both sides, plus the margin once more each side (in a gap narrower than that the repulsions from
    both sides swing with the hull's heading and a boat spins on the spot at its mouth)."""
    return 2.0 * (st.hull_radius_m + st.margin_m) + 2.0 * st.margin_m


# ---------------------------------------------------------------- memory

@dataclass(frozen=True)
class SafeMemory:
    """Per-boat progress and escape paths, carried in FleetState.memory."""

    progress: tuple[Progress, ...]
    paths: tuple[np.ndarray | None, ...]       # escape path per boat (None: not escaping)
    escape_steps: tuple[int, ...]              # steps since the escape started / was re-planned
    stall_reason: str | None = None
    arrived_steps: int = 0                     # steps since the leader reached the goal
    turn_sign: np.ndarray | None = None        # (N,) -1, 0, +1: the way each boat turned last step
    trail: np.ndarray | None = None            # (K, 2) the leader's recent track, oldest first
    straight: Progress = Progress()            # the leader's progress in straight-line distance to the goal
    stations: np.ndarray | None = None         # (N, 2) the stations set when the leader arrived (own_stations)

    @classmethod
    def fresh(cls, n: int) -> "SafeMemory":
        return cls(tuple(Progress() for _ in range(n)), (None,) * n, (0,) * n)


# ---------------------------------------------------------------- forces

@functools.lru_cache(maxsize=64)
def _all_pairs(n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Every (row, column) pair of an n x m table, row-major (read-only: shared between calls)."""
    qi, cj = np.repeat(np.arange(n), m), np.tile(np.arange(m), n)
    qi.flags.writeable = cj.flags.writeable = False
    return qi, cj


def _pairs(n: int, m: int, p: np.ndarray, q: np.ndarray, reach: float, grid_min_pairs: int):
    """Candidate (row, column) pairs of p against q within reach: every pair below grid_min_pairs, else the
    neighbour grid's, in the same (row-major) order, so that sums over them add up in the same order."""
    if n * m < grid_min_pairs:
        return _all_pairs(n, m)
    return _row_major(*pairs_within(p, q, reach), m)


def _row_major(qi: np.ndarray, cj: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Pairs sorted by row, then column (as np.nonzero and _all_pairs list them)."""
    order = np.argsort(qi * m + cj, kind="stable")
    return qi[order], cj[order]


def _vortex(diff: np.ndarray, force: np.ndarray, to_target: np.ndarray, heading_u: np.ndarray,
            d: np.ndarray | None = None) -> np.ndarray:
    """DEPARTURE (boundary following): a tangential push round an obstacle that stands between a boat
    and its attractor, on the side the attractor (and, as a tie-break, the boat's heading) lies.
    The paper's field has a local minimum wherever attraction and repulsion cancel; for a single
    circle this removes it, so boats slide round obstacles instead of stopping in front of them.
    ``d``: planar_norm(diff), if the caller has it."""
    d = planar_norm(diff) if d is None else d
    u = np.divide(diff, d[..., None], out=np.zeros_like(diff), where=d[..., None] > 0)
    behind = np.maximum(0.0, -einsum("...i,...i->...", u, to_target))     # attractor beyond the obstacle
    t = planar_stack(-u[..., 1], u[..., 0])                                   # CCW tangent
    side = einsum("...i,...i->...", t, to_target + SIDE_HEADING_WEIGHT * heading_u)
    sign = np.where(side >= 0, 1.0, -1.0)
    mag = planar_norm(force) * behind * VORTEX_GAIN
    return t * (sign * mag)[..., None]


# hull_repulsion's accumulate takes up to this many pairs on plain floats (_pair_pushes_1): a few pairs
# cost less so than its ~25 numpy calls on tiny arrays
FLOAT_PAIRS = 24


# hull_repulsion takes the hull gaps of up to this many boat pairs on plain floats (rect_rect_clearance_few: below
# about six pairs it costs less than the vectorised rect_rect_clearance)
FEW_HULL_PAIRS = 4


def _pair_pushes_1(qi: np.ndarray, diff: np.ndarray, rho: np.ndarray, to_t: np.ndarray, hu: np.ndarray,
                   k_rep: float, influence_m: float, soft_below_m: float, n: int):
    """hull_repulsion's sums over pairs (boat qi[k], diff[k] from the object, rho[k]) of Eq 4's force plus the
    vortex and of the vortex alone, as (n, 2) arrays: what its vectorised accumulate adds, bit for bit (tested
    so), on plain floats, in its operations' order (np.bincount sums each boat's pairs from 0.0 in pair order;
    np.einsum's two-term dot products are 0.0 + x0 y0 + x1 y1). None where the vectorised path takes a branch
    this leaves out (a pair beyond the influence or inside the soft-rho band, soft_below_m): it is taken then.
    ``to_t``, ``hu``: the boats' unit vectors to their targets and along their headings."""
    f_sum = [0.0] * (2 * n)
    t_sum = [0.0] * (2 * n)
    tt, hh = to_t.tolist(), hu.tolist()
    for q, (dx, dy), r in zip(qi.tolist(), diff.tolist(), rho.tolist()):
        if not (soft_below_m <= r <= influence_m):      # (the soft rho, or a pair the force leaves out)
            return None
        d = math.sqrt(dx * dx + dy * dy)
        # Eq 4 (_pair_forces; rho >= soft_below_m >= RHO_MIN_M, so its clamp keeps rho as it is)
        mag = k_rep * (1.0 / r - 1.0 / influence_m) / (r * r)
        scale = mag / d if d > 0 else 0.0
        fx, fy = dx * scale, dy * scale
        # _vortex
        ux, uy = (dx / d, dy / d) if d > 0 else (0.0, 0.0)
        (tx, ty), (hx, hy) = tt[q], hh[q]
        behind = max(0.0, -(0.0 + ux * tx + uy * ty))
        side = 0.0 + -uy * (tx + SIDE_HEADING_WEIGHT * hx) + ux * (ty + SIDE_HEADING_WEIGHT * hy)
        sm = (1.0 if side >= 0 else -1.0) * (math.sqrt(fx * fx + fy * fy) * behind * VORTEX_GAIN)
        vx, vy = -uy * sm, ux * sm
        f_sum[2 * q] += fx + vx
        f_sum[2 * q + 1] += fy + vy
        t_sum[2 * q] += vx
        t_sum[2 * q + 1] += vy
    return np.array(f_sum).reshape(n, 2), np.array(t_sum).reshape(n, 2)


def _with_gap_fillers(caps: Capsules, min_gap_m: float, grid_min_pairs: int) -> Capsules:
    """DEPARTURE (narrow gaps): a gap between two obstacles narrower than ``min_gap_m`` (two hull
    circumradii plus margins) is filled, for the potential field only, with a circle spanning it.
    The field would otherwise draw a boat into a gap where it cannot turn and, without reverse,
    can wedge itself for good. The escape search treats such gaps as closed as well."""
    m = len(caps)
    if m < 2:
        return caps
    c, r = caps.a, caps.r
    reach = 2.0 * float(r.max()) + min_gap_m
    if m * m < grid_min_pairs:
        i, j = np.triu_indices(m, 1)
    else:
        i, j = pairs_within(c, c, reach)
        keep = i < j
        i, j = _row_major(i[keep], j[keep], m)       # in np.triu_indices' order: the fillers come in the same order
    d = planar_norm(c[j] - c[i])
    gap = d - r[i] - r[j]
    narrow = (gap > 0) & (gap < min_gap_m)
    if not narrow.any():
        return caps
    i, j, d, gap = i[narrow], j[narrow], d[narrow], gap[narrow]
    u = (c[j] - c[i]) / d[:, None]
    mid = c[i] + u * (r[i] + 0.5 * gap)[:, None]
    fill_r = 0.5 * gap + 0.05
    return Capsules(np.vstack([caps.a, mid]), np.vstack([caps.b, mid]), np.concatenate([r, fill_r]))


def _with_boats(caps: Capsules, positions: np.ndarray, skip: int | None, radius_m: float) -> Capsules:
    """The capsules and every boat's circle but boat ``skip``'s (None: every boat's)."""
    others = positions if skip is None else np.delete(positions, skip, axis=0)
    return Capsules(np.concatenate([caps.a, others]), np.concatenate([caps.b, others]),
                    np.concatenate([caps.r, np.full(len(others), radius_m)]))


def _soft_rho_floor(st: SafeSettings) -> float:
    """rho_min of _soft_rho: below it rho decays exponentially."""
    return max(0.1 * st.margin_m, 1e-3)


def _soft_rho(rho: np.ndarray, st: SafeSettings) -> np.ndarray:
    """rho for Eq 4 inside the margin band: the paper clamps rho at a tiny value there, so every
    obstacle closer than the margin pushes equally hard and a boat between two of them is held in
    place. Below rho_min = margin / 10 rho decays exponentially instead (value and slope continuous),
    so the deeper intrusion always pushes harder."""
    r0 = _soft_rho_floor(st)
    if (rho >= r0).all():       # nothing inside the band (nearly always): rho as it is
        return rho
    return np.where(rho >= r0, rho, r0 * np.exp(clip((rho - r0) / r0, -30.0, 0.0)))


def hull_repulsion(params: PlannerParams, st: SafeSettings, pos: np.ndarray, heads: np.ndarray,
                   targets: np.ndarray, caps: Capsules, others_pos: np.ndarray, others_head: np.ndarray,
                   self_index: np.ndarray | None, n_real: int | None = None,
                   push_from_start: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Repulsion on boats at pos/heads from obstacles (capsules) and other boats, with vortex.

    DEPARTURE (hull and margin in every distance): rho in Eq 4 is the exact gap between the hull
    rectangle and the obstacle's edge (or the other hull), minus the safety margin; the paper
    measures from the boat's centre point. Moving obstacles repel from the nearest point of
    where they will be within the prediction horizon (capsule), not only from where they are.
    Only the first ``n_real`` capsules (default all) are obstacles for the 'repelled' flag (ERRATA 10).
    Returns (force (n, 2), repelled by an obstacle (n,), tangential part (n, 2)).
    """
    n = len(pos)
    force = np.zeros((n, 2))
    tang = np.zeros((n, 2))
    repelled = np.zeros(n, bool)
    L, W = params.boat_length_m, params.boat_width_m
    reach_extra = st.margin_m + st.influence_m + st.hull_radius_m
    units = []    # the unit vectors to each target and along each heading (for the vortex), once some pair is near

    def accumulate(qi, diff, rho, obstacle: np.ndarray | None, influence: float):
        if not units:
            to_t = targets - pos
            dt_norm = planar_norm(to_t)[:, None]          # (np.linalg.norm's values, without its wrappers)
            units.extend((np.divide(to_t, dt_norm, out=np.zeros_like(to_t), where=dt_norm > 0),
                          planar_stack(np.cos(heads), np.sin(heads))))
        to_t, hu = units
        if len(qi) <= FLOAT_PAIRS:
            sums = _pair_pushes_1(qi, diff, rho, to_t, hu, params.k_rep, influence, _soft_rho_floor(st), n)
            if sums is not None:
                f_sum, t_sum = sums
                force[:] += f_sum
                tang[:] += t_sum
                if obstacle is not None:
                    repelled[qi[obstacle]] = True
                return
        near = rho <= influence
        rho = _soft_rho(rho, st)
        d = planar_norm(diff)
        fx, fy = _pair_forces(diff[:, 0], diff[:, 1], d, rho, params.k_rep, influence)   # Eq 4
        f = planar_stack(fx, fy)
        if not near.all():      # (the callers pass pairs within the influence only: near is all true)
            f = np.where(near[:, None], f, 0.0)
        v = _vortex(diff, f, to_t[qi], hu[qi], d)
        for k in range(2):
            force[:, k] += np.bincount(qi, weights=f[:, k] + v[:, k], minlength=n)
            tang[:, k] += np.bincount(qi, weights=v[:, k], minlength=n)
        if obstacle is not None:
            repelled[:] |= np.bincount(qi, weights=near & obstacle, minlength=n) > 0

    if len(caps) and n:
        mid, half = caps.mid, caps.half
        reach = reach_extra + caps.reach
        qi, cj = _all_pairs(n, len(caps)) if n * len(caps) < params.grid_min_pairs else caps.index.near(pos, reach)
        if len(qi):
            # a lower bound of the gap from the capsule's middle: pairs out of range by it need no exact gap
            d_mid = planar_norm(pos[qi] - mid[cj])
            ok = d_mid - half[cj] - caps.r[cj] - st.hull_radius_m - st.margin_m <= st.influence_m + 1e-9
            qi, cj = qi[ok], cj[ok]
        if len(qi):
            pq = pos[qi]
            # (static capsules: the closest point is the centre, a + 0 (a - b) as closest_on_segments gives it)
            c = caps.a[cj] + 0.0 if caps.static else closest_on_segments(pq, caps.a[cj], caps.b[cj])
            gap = rect_circle_clearance(pq, heads[qi], L, W, c, caps.r[cj])
            diff = pq - c
            if push_from_start is not None:
                # the leader's lane pushes away from the leader, not only out sideways: a follower in it
                # with no room to the side (an obstacle there) gives way by going on ahead
                lane = cj >= push_from_start
                diff[lane] = pos[qi[lane]] - caps.a[cj[lane]]
            keep = gap - st.margin_m <= st.influence_m
            if keep.any():
                real = cj[keep] < (len(caps) if n_real is None else n_real)
                accumulate(qi[keep], diff[keep], gap[keep] - st.margin_m, real, st.influence_m)
    if len(others_pos) and n:
        qi, cj = _pairs(n, len(others_pos), pos, others_pos, reach_extra + st.hull_radius_m, params.grid_min_pairs)
        if self_index is not None and len(qi):
            ok = self_index[qi] != cj
            qi, cj = qi[ok], cj[ok]
        if len(qi):
            # the circles round the hulls give a lower bound of the gap: pairs out of range by it need no exact gap
            d_centres = planar_norm(pos[qi] - others_pos[cj])
            ok = d_centres - 2 * st.hull_radius_m - st.margin_m <= st.boat_influence_m + 1e-9
            qi, cj = qi[ok], cj[ok]
        if len(qi):
            pq, oq = pos[qi], others_pos[cj]
            gap = (rect_rect_clearance_few if len(qi) <= FEW_HULL_PAIRS else rect_rect_clearance)(
                pq, heads[qi], oq, others_head[cj], L, W)
            keep = gap - st.margin_m <= st.boat_influence_m
            if keep.any():
                accumulate(qi[keep], pq[keep] - oq[keep], gap[keep] - st.margin_m, None,
                           st.boat_influence_m)
    return force, repelled, tang


def speed_factor(err: np.ndarray, st: SafeSettings) -> np.ndarray:
    """DEPARTURE (no orbiting): speed falls off with the heading error left after the turn,
    from 1 at full_speed_heading_error_deg to 0 at stop_heading_error_deg (a boat turns on the
    spot). The paper's speed min(v_m, d) ignores the error, so a follower whose slot is beside it
    circles it forever (turning radius ~0.77 m). With this factor each moving step shortens the
    distance to the attractor (the step is shorter than 2 d cos(err)), so it cannot orbit."""
    e = np.abs(err)
    x = clip((e - st.full_speed_err) / (st.stop_err - st.full_speed_err), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(math.pi * x))


@dataclass(frozen=True)
class Room:
    """The circles a boat's own circle (round its hull) keeps room from: obstacles and other boats."""

    now: np.ndarray      # (k, 2) centres now
    end: np.ndarray      # (k, 2) centres at the end of the step (a moving obstacle moves on)
    reach: np.ndarray    # (k,) centre distance at which the circles touch
    share: np.ndarray    # (k,) share of the room above the floor a step may close
    mask: np.ndarray     # (n, k) which circles count for which boat (not its own)
    index: CellIndex | None = None   # a cell index of the first len(index.points) circles (the obstacles), if any

    @classmethod
    def of(cls, n: int, obstacles: Obstacles, dt: float, hull_r: float, others: np.ndarray,
           others_self: np.ndarray | None) -> "Room":
        return cls.of_parts(n, obstacles.centres, obstacles.centres + obstacles.velocities * dt,
                            obstacles.radii + hull_r, hull_r, others, others_self)

    @classmethod
    def of_parts(cls, n: int, centres: np.ndarray, centres_end: np.ndarray, reach_obs: np.ndarray, hull_r: float,
                 others: np.ndarray, others_self: np.ndarray | None, index: CellIndex | None = None) -> "Room":
        """Room.of, given the obstacles' centres now and at the end of the step and their reach (radius + hull_r);
        ``index``: a cell index of the centres, if the caller keeps one."""
        others = np.asarray(others, float).reshape(-1, 2)
        mask, share, reach_boats = _room_consts(n, len(reach_obs), len(others), hull_r,
                                                None if others_self is None else np.asarray(others_self, np.int64).tobytes())
        return cls(np.concatenate([centres, others]), np.concatenate([centres_end, others]),
                   np.concatenate([reach_obs, reach_boats]), share, mask, index)

    def above_floor(self, pos: np.ndarray, floor_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(n, k) clearance of each boat's circle above floor_m now, and the unit vectors from the circles."""
        h, diff, d = self.gaps(pos, floor_m)
        return h, _units(diff, d)

    def gaps(self, pos: np.ndarray, floor_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """above_floor's clearance, with the offsets from the circles and their lengths (the unit vectors
        are made from them only where they are needed)."""
        diff = pos[:, None, :] - self.now[None]
        d = planar_norm(diff)
        return d - self.reach[None] - floor_m, diff, d

    def near_gaps(self, pos: np.ndarray, floor_m: float, travel_m: float) -> "RoomPairs":
        """gaps for the (boat, circle) pairs that can matter to a boat going at most travel_m this step (its
        circle within travel_m / share of the floor, a moving circle's own travel added), from a neighbour
        grid; the others neither cap its speed nor turn it aside (room_to_turn_cap, slide_along)."""
        move = float(np.maximum.reduce(planar_norm(self.end - self.now), initial=0.0))
        reach = (float(self.reach.max()) + floor_m + (travel_m + move) / float(self.share.min())) * (1.0 + 1e-9) + 1e-6
        if self.index is None:
            qi, cj = pairs_within(pos, self.now, reach)
        else:       # the obstacles from their index, the boats from a grid of their own
            k_obs = len(self.index.points)
            qo, co = self.index.near(pos, reach, ordered=False)
            qb, cb = pairs_within(pos, self.now[k_obs:], reach)
            qi, cj = np.concatenate([qo, qb]), np.concatenate([co, cb + k_obs])
        qi, cj = _row_major(qi, cj, len(self.reach))
        keep = self.mask[qi, cj]
        qi, cj = qi[keep], cj[keep]
        diff = pos[qi] - self.now[cj]
        d = planar_norm(diff)
        near = d <= reach
        qi, cj, diff, d = qi[near], cj[near], diff[near], d[near]
        return RoomPairs(qi, cj, d - self.reach[cj] - floor_m, diff, d, travel_m)


@dataclass(frozen=True)
class RoomPairs:
    """Room.gaps on the pairs (qi, cj) of a neighbour grid (row-major), for boats going at most travel_m."""

    qi: np.ndarray
    cj: np.ndarray
    h: np.ndarray
    diff: np.ndarray
    d: np.ndarray
    travel_m: float


def _units(diff: np.ndarray, d: np.ndarray) -> np.ndarray:
    """diff / d, zero where d is zero."""
    return np.divide(diff, d[..., None], out=np.zeros_like(diff), where=d[..., None] > 0)


@functools.lru_cache(maxsize=64)
def _room_consts(n: int, k_obs: int, k_boats: int, hull_r: float, others_self: bytes | None):
    """Room's mask (n, k) and share (k,), and the boats' reach (k_boats,), read-only (shared between steps).
    ``others_self``: the bytes of the int64 index of each boat among the others (None: none of them)."""
    mask = np.ones((n, k_obs + k_boats), bool)
    if others_self is not None:
        mask[np.arange(n), k_obs + np.frombuffer(others_self, dtype=np.int64)] = False
    share = np.concatenate([np.full(k_obs, CAP_SHARE_OBSTACLE), np.full(k_boats, CAP_SHARE_BOAT)])
    reach = np.full(k_boats, 2.0 * hull_r)
    for a in (mask, share, reach):
        a.flags.writeable = False
    return mask, share, reach


def room_to_turn_cap(pos: np.ndarray, heads: np.ndarray, speeds: np.ndarray, dt: float, room: Room,
                     floor_m: float, clear: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """DEPARTURE (room to turn): speeds capped so that the circle round each hull closes on an obstacle
    or another boat's circle by at most a share of what is left above ``floor_m`` per step (a discrete
    barrier: h' >= (1 - share) h; CAP_SHARE_OBSTACLE, CAP_SHARE_BOAT).

    Turning on the spot never changes that circle's clearance, so a boat whose circle keeps floor_m
    (the filter's hard margin plus its sampling slack) can always turn round; the paper's speed rule
    drives a boat pushed by a neighbour straight up to an obstacle, where its hull may end up with
    no room to turn either way and without reverse it is wedged for good (the campaign's follower
    stalls, and leaders pinned by a follower they drove up to). Circles already closer (a moving
    obstacle came nearer by itself) are left to the filter. DEPARTURE (room to pass): a circle at the floor
    or below it (a tight formation's neighbour abeam) is kept no nearer at the step's end, so a boat may pass
    it by: held to the near root alone, a leader abeam of its tight line's neighbours heading a hair towards
    one never moved. ``clear``: room.gaps(pos, floor_m) if the caller has it already. Returns the capped
    speeds (n,).
    """
    if len(pos) == 0 or len(room.reach) == 0:
        return speeds
    u = planar_stack(np.cos(heads), np.sin(heads))
    if isinstance(clear, RoomPairs) or (clear is None and use_grid(len(pos), len(room.reach))):
        if not isinstance(clear, RoomPairs) or clear.travel_m < float(np.maximum.reduce(speeds, initial=0.0)) * dt:
            clear = room.near_gaps(pos, floor_m, float(np.maximum.reduce(speeds, initial=0.0)) * dt)
        return _room_to_turn_cap_pairs(pos, u, speeds, dt, room, floor_m, clear)
    w = pos[:, None, :] - room.end[None]
    b = einsum("nki,ni->nk", w, u)
    # only where the boat heads closer (b < 0), would come within want and is not inside now (c >= 0: at the
    # floor or below it, want is where it is, up to rounding); with none of those the speeds stand (the cap
    # is +inf), and the rest is not worked out
    limit = (b < 0) & room.mask
    if not limit.any():
        return np.minimum(speeds, math.inf)
    h = (room.gaps(pos, floor_m) if clear is None else clear)[0]
    want = floor_m + np.where(h > 0, (1.0 - room.share[None]) * h, h) + room.reach[None]     # least centre distance
    c = einsum("nki,nki->nk", w, w) - want ** 2
    disc = b * b - c
    limit &= (disc > 0) & (c >= -1e-9 * np.maximum(want, 1.0) ** 2)
    if not limit.any():
        return np.minimum(speeds, math.inf)
    root = -b - np.sqrt(np.maximum(disc, 0.0))
    # a circle at or below the floor already (h <= 0: the cap keeps it where it is) is passed by: a step that
    # ends beyond the far root (-b + sqrt(disc)) ends no nearer than it starts
    limit &= ~((h <= 0) & (speeds[:, None] * dt >= -b + np.sqrt(np.maximum(disc, 0.0))))
    s_cap = np.where(limit, np.maximum(root, 0.0), np.inf).min(axis=1)
    return np.minimum(speeds, s_cap / dt)


def slide_along(pos: np.ndarray, force: np.ndarray, room: Room, floor_m: float, step_m: float,
                clear: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """DEPARTURE (sliding): near the room-to-turn floor, the part of the total force that points into an
    obstacle or boat circle is taken out, so the boat turns along it instead of pressing on. Where a
    neighbour's push drives a boat onto an obstacle (or a leader onto a follower in its way) the APF
    heading points into it, the speed cap holds the boat, and both stay pinned for good; with the
    inward part removed the boat slides off sideways. A force with nothing left keeps its direction.
    ``clear``: room.gaps(pos, floor_m) if the caller has it already."""
    if len(pos) == 0 or len(room.reach) == 0:
        return force
    if isinstance(clear, RoomPairs) or (clear is None and use_grid(len(pos), len(room.reach))):
        if not isinstance(clear, RoomPairs) or clear.travel_m < step_m:
            clear = room.near_gaps(pos, floor_m, step_m)
        return _slide_along_pairs(force, room, step_m, clear)
    h, diff, d = room.gaps(pos, floor_m) if clear is None else clear
    active = room.mask & (h < step_m / room.share[None])
    out = force.copy()
    near = np.logical_or.reduce(active, axis=1).nonzero()[0]      # (what active.any(axis=1) and np.nonzero call)
    u = _units(diff, d) if len(near) else None
    for i in near:
        f = force[i].copy()
        for j in np.nonzero(active[i])[0][np.argsort(h[i, active[i]])]:
            inward = float(f @ u[i, j])
            if inward < 0:
                f = f - inward * u[i, j]
        if np.hypot(*f) > 1e-9 * max(np.hypot(*force[i]), 1e-300):
            out[i] = f
    return out


def _room_to_turn_cap_pairs(pos: np.ndarray, u: np.ndarray, speeds: np.ndarray, dt: float, room: Room,
                            floor_m: float, pairs: RoomPairs) -> np.ndarray:
    """room_to_turn_cap on a neighbour grid's pairs: the same operations pair by pair; a boat's cap is the
    least over its pairs (a pair left out could only cap it above its speed, which changes nothing)."""
    qi, cj = pairs.qi, pairs.cj
    w = pos[qi] - room.end[cj]
    b = einsum("ki,ki->k", w, u[qi])
    limit = b < 0
    if not limit.any():
        return np.minimum(speeds, math.inf)
    h = pairs.h
    share = room.share[cj]
    want = floor_m + np.where(h > 0, (1.0 - share) * h, h) + room.reach[cj]
    c = einsum("ki,ki->k", w, w) - want ** 2
    disc = b * b - c
    limit &= (disc > 0) & (c >= -1e-9 * np.maximum(want, 1.0) ** 2)
    limit &= ~((h <= 0) & (speeds[qi] * dt >= -b + np.sqrt(np.maximum(disc, 0.0))))    # (passed by: as above)
    if not limit.any():
        return np.minimum(speeds, math.inf)
    root = -b[limit] - np.sqrt(np.maximum(disc[limit], 0.0))
    s_cap = np.full(len(speeds), np.inf)
    np.minimum.at(s_cap, qi[limit], np.maximum(root, 0.0))
    return np.minimum(speeds, s_cap / dt)


def _slide_along_pairs(force: np.ndarray, room: Room, step_m: float, pairs: RoomPairs) -> np.ndarray:
    """slide_along on a neighbour grid's pairs (row-major, so each boat's circles come in column order)."""
    h = pairs.h
    active = h < step_m / room.share[pairs.cj]
    out = force.copy()
    if not active.any():
        return out
    qi, h = pairs.qi[active], h[active]
    u = _units(pairs.diff[active], pairs.d[active])
    bounds = np.flatnonzero(np.concatenate([[True], qi[1:] != qi[:-1], [True]]))
    for lo, hi in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
        i = int(qi[lo])
        f = force[i].copy()
        for j in lo + np.argsort(h[lo:hi]):
            inward = float(f @ u[j])
            if inward < 0:
                f = f - inward * u[j]
        if np.hypot(*f) > 1e-9 * max(np.hypot(*force[i]), 1e-300):
            out[i] = f
    return out


# ---------------------------------------------------------------- the step

def _propose(params, st, pos, heads, targets, k_att, caps, others_pos, others_head, self_index, speed_cap,
             dist_for_speed, room: Room, room_floor: float, n_real=None, turn_sign=None, lane_index=None,
             max_turn=None):
    """Headings and speeds the APF asks for (before the filter), the forces, and the headings turned to;
    ``max_turn``: a per-step turn limit below the boat's own (params.max_turn_rad)."""
    max_turn = params.max_turn_rad if max_turn is None else max_turn
    rep, repelled, tang = hull_repulsion(params, st, pos, heads, targets, caps, others_pos, others_head, self_index,
                                         n_real, lane_index)
    att = capped_attraction(attraction(pos, targets, k_att), rep - tang, params.cap_weight, "when-repelled")  # Eqs 8, 17
    total = att + rep                                                           # Eqs 9, 18
    clear = None                                                                  # for both below
    if len(pos) and len(room.reach):
        clear = room.near_gaps(pos, room_floor, speed_cap * params.dt_s) if use_grid(len(pos), len(room.reach)) \
            else room.gaps(pos, room_floor)
    steer = slide_along(pos, total, room, room_floor, speed_cap * params.dt_s, clear)
    want = desired_heading(steer, heads, "atan2")                               # Eqs 10-11, 19-20
    v_top = follower_speed(dist_for_speed, speed_cap, params.dt_s, "per-dt")    # Eq 25
    if params.rudder:
        turned, v = rudder_motion(params, st, heads, want, v_top, turn_sign, max_turn)
    else:
        turned = _hysteresis(heads, want, limit_turn(heads, want, max_turn, "wrapped"),  # Eqs 12-13, 21-22
                             turn_sign, max_turn)
        v = v_top * speed_factor(wrap_angle(want - turned), st)                 # Eq 25 + slow-down
    v = room_to_turn_cap(pos, turned, v, params.dt_s, room, room_floor, clear)
    if params.rudder:  # slowed for room: it turns only as far as that speed lets it
        turned = limit_turn(heads, turned, rudder_turn_limit(v, max_turn, params.dt_s, params.turn_radius_m),
                            "wrapped")
    return turned, v, att, rep, repelled, want


def _hysteresis(heads: np.ndarray, want: np.ndarray, turned: np.ndarray, turn_sign, max_turn) -> np.ndarray:
    """DEPARTURE (turn hysteresis): a boat turning towards a heading more than 90 deg away keeps
    turning the way it started. Near obstacles the force's direction depends on the hull's own
    heading; without this it can flip each step and the boat dithers in place (or, with a rudder,
    swings its circle from side to side)."""
    if turn_sign is None or not turn_sign.any():
        return turned
    delta = wrap_angle(want - heads)
    keep = (np.abs(delta) > 0.5 * math.pi) & (turn_sign != 0) & (np.sign(delta) != turn_sign)
    return np.where(keep, wrap_angle(heads + turn_sign * max_turn), turned)


def rudder_motion(params: PlannerParams, st: SafeSettings, heads: np.ndarray, want: np.ndarray,
                  v_top: np.ndarray, turn_sign, max_turn: float) -> tuple[np.ndarray, np.ndarray]:
    """DEPARTURE (rudder boats): the paper's boat, and the speed fall-off above (speed_factor), turn on
    the spot; a boat with a rudder has no yaw rate without way on (ArduPilot's SITL motorboat,
    SIM_Sailboat.cpp get_yaw_rate), so a boat held still to turn never turns and drifts instead (a
    follower was stranded 102 m from its slot on SITL). Here a boat that must turn keeps at least
    its steerage speed (unless its attractor is nearer than that in one step) and turns at most as
    far as its turning circle allows at the speed it goes."""
    # the speed fall-off judged on the turn it could make at full speed; then the turn at the speed taken
    reach = limit_turn(heads, want, rudder_turn_limit(v_top, max_turn, params.dt_s, params.turn_radius_m),
                       "wrapped")
    floor = np.minimum(params.steerage_speed_mps, v_top)
    v = np.maximum(v_top * speed_factor(wrap_angle(want - reach), st), floor)
    limit = rudder_turn_limit(v, max_turn, params.dt_s, params.turn_radius_m)
    turned = _hysteresis(heads, want, limit_turn(heads, want, limit, "wrapped"), turn_sign, limit)
    return turned, v


def step(params: PlannerParams, state: FleetState, goal: np.ndarray, obstacles: Obstacles,
         slot_ids: np.ndarray | None = None, stations: np.ndarray | None = None) -> StepResult:
    """One step of the safe planner (same contract as usvlink.planner.paper.step). ``stations`` (N, 2),
    at the goal: each follower's fixed station, its attractor instead of a slot that moves with the
    leader (row 0, the leader's, is the goal); the formation heading then stays as it is."""
    if stations is not None:
        stations = np.asarray(stations, float).reshape(-1, 2)
    st = settings(params)
    goal = np.asarray(goal, float)
    pos = state.positions
    heads0 = state.headings
    n = len(pos)
    dt = params.dt_s
    ids = np.arange(n - 1) if slot_ids is None else np.asarray(slot_ids, dtype=np.int64)
    offsets = params.slot_offsets[ids]
    mem = state.memory if isinstance(state.memory, SafeMemory) and len(state.memory.progress) == n \
        else SafeMemory.fresh(n)
    scene = _scene(params, st, obstacles)
    caps = scene.caps
    # the escape search and the sub-goal's line of sight keep the hull's circumradius plus the margin
    inflate = st.hull_radius_m + st.margin_m
    # ... but where a boat is squeezed (a pocket, a narrow gap) the search may pass at half the beam
    # plus the filter's margin, the least a hull going straight needs
    tight = 0.5 * params.boat_width_m + st.hard_margin_m
    min_gap = _min_gap(params, st)
    max_speeds = np.full(n, params.follower_max_speed_mps)
    max_speeds[0] = params.leader_speed_mps
    caps_apf = scene.caps_apf
    filter_growth = scene.filter_growth
    # the circle round each hull keeps the filter's hard margin plus its sampling slack (room to turn)
    room_floor = st.hard_margin_m + SAMPLE_TOLERANCE_M

    f_att = np.zeros((n, 2))
    f_rep = np.zeros((n, 2))
    repelled = np.zeros(n, bool)
    reference = np.array(["goal"] + ["slot"] * (n - 1), dtype=object)
    new_head = heads0.copy()
    wanted = heads0.copy()
    speeds = np.zeros(n)

    if mem.stall_reason is not None:
        # stalled: hold still; try again after a window (an obstacle may have moved on)
        steps = mem.escape_steps[0] + 1
        if steps < st.window_steps:
            new_mem = replace(mem, escape_steps=(steps,) + mem.escape_steps[1:])
            return _result(params, state, pos, heads0, speeds, state.formation_heading, goal, offsets,
                           f_att, f_rep, repelled, reference, new_mem, mem.stall_reason)
        mem = SafeMemory.fresh(n)

    paths = list(mem.paths)
    # at the goal the followers' attractors: the caller's stations, else those set when the leader arrived
    goal_stations = stations if stations is not None else mem.stations
    # the final approaches land a boat with Eq 25's one-step speed: for the kinematic model only (a skid boat that
    # stops at once, brake_decel_mps2 unset); a rudder boat or one with way on is held by the service's own
    # station keeping (hold discs, position targets), and its commands stay as they were
    kinematic = not params.rudder and st.brake_decel_mps2 is None
    turn_sign = mem.turn_sign if mem.turn_sign is not None and len(mem.turn_sign) == n else np.zeros(n)
    tol = params.leader_goal_tolerance_m
    d_goal0 = float(np.hypot(*(goal - pos[0])))

    # ---- leader: the paper's Eqs 7-14, towards the goal (or an escape sub-goal)
    theta = state.formation_heading
    lead_target = goal
    lead_k = None
    if d_goal0 > tol:
        target = goal
        if paths[0] is not None:
            # (seen as the field sees the water: a gap it fills is closed, or the boat would give up its
            # escape for a straight line into a filled gap, and then escape again, for ever)
            if line_of_sight(pos[0], goal[None], caps_apf, inflate + st.influence_m)[0]:
                paths[0] = None                  # the goal is in plain view: the escape is over
            else:
                target, lead_k = lookahead_point(pos[0], paths[0], caps_apf, inflate)
                reference[0] = "subgoal"
        lead_target = target
        # DEPARTURE (Eq 7): the leader is not repelled by its followers. They keep out of its way
        # (the leader's lane below) and the filter keeps the hulls apart; a leader pushed about by
        # followers packed round it in a pocket can be held in an equilibrium it never leaves.
        lead_room = Room.of_parts(1, obstacles.centres, scene.room_end, scene.room_reach, st.hull_radius_m,
                                  pos[1:], None, scene.obstacle_index if use_grid(1, len(pos) + len(caps)) else None)

        def lead(h0, max_turn=None):
            return _propose(params, st, pos[:1], np.array([h0]), target[None], params.k_goal, caps_apf,
                            np.zeros((0, 2)), np.zeros(0), None, params.leader_speed_mps, np.array([d_goal0]),
                            lead_room, room_floor, n_real=len(caps), turn_sign=turn_sign[:1], max_turn=max_turn)

        if st.formation_turn_rad is None and stations is None:
            h, v, a, r, rep0, want0 = lead(theta)           # Eq 13: the leader's heading is the formation's
        else:
            # with a formation heading of its own (below) the leader turns from where it points: in open
            # water at the formation's rate, so that its followers keep up (a 90 deg corner of the L route
            # cost 3-4.6 m of slot error with the leader turning at once); repelled, nearer its target than
            # the formation's turning circle (held to that rate it would orbit it), or back to its station
            # at the goal (no formation to keep), as fast as it can
            slow = None
            if st.formation_turn_rad is not None and stations is None:
                circle_m = 2.0 * params.leader_speed_mps / st.formation_turn_rad
                if float(np.hypot(*(target - pos[0]))) > circle_m:
                    slow = st.formation_turn_rad * dt
            h, v, a, r, rep0, want0 = lead(float(heads0[0]), slow)
            if rep0[0] and slow is not None:
                h, v, a, r, rep0, want0 = lead(float(heads0[0]))
        if (kinematic and rep0[0] and d_goal0 <= FINAL_APPROACH_M and line_of_sight(pos[0], goal[None], caps_apf, tight)[0]
                and _way_clear_of_boats(pos[:1], goal[None], pos, np.array([0]),
                                        st.hull_radius_m + 0.5 * params.boat_width_m + st.hard_margin_m)[0]):
            # the leader's own final approach: an obstacle beside the goal holds the field's equilibrium off it
            # (the leader hovered 0.2-0.5 m from a goal 1.6 m from an obstacle's edge for 1000 s: seeds 60, 98)
            h, v, want0 = final_approach(params, st, pos[:1], heads0[:1], goal[None], np.array([d_goal0]),
                                         turn_sign[:1], lead_room, room_floor, params.leader_speed_mps)
            paths[0] = None
            reference[0] = "goal"
        new_head[0], speeds[0], wanted[0] = h[0], v[0], want0[0]
        f_att[0], f_rep[0], repelled[0] = a[0], r[0], rep0[0]
    if st.filter_on:
        # the filter's setup (broad phase, boats standing still) is shared by the leader's and the followers' calls
        motion = motion_filter(pos, heads0, dt_s=dt, length_m=params.boat_length_m, width_m=params.boat_width_m,
                               obstacle_centres=obstacles.centres, obstacle_radii=obstacles.radii,
                               obstacle_growth_m=filter_growth, obstacle_velocities=obstacles.velocities,
                               hard_margin_m=st.hard_margin_m, soft_margin_m=st.margin_m,
                               max_turn_rad=params.max_turn_rad, brake_decel_mps2=st.brake_decel_mps2,
                               turn_radius_m=params.turn_radius_m,
                               current_speeds=state.speeds, max_speeds=max_speeds)
        prop_h = heads0.copy()
        prop_v = np.zeros(n)
        prop_h[0], prop_v[0] = new_head[0], speeds[0]
        fr = motion(prop_h, prop_v, order=np.array([0]))
        if fr.headings[0] != new_head[0]:  # the filter chose another motion: that is where it turns
            wanted[0] = fr.headings[0]
        new_head[0], speeds[0] = fr.headings[0], fr.speeds[0]
    theta0 = theta
    if d_goal0 > tol and stations is None:
        theta = float(new_head[0])
        if st.formation_turn_rad is not None:
            # DEPARTURE (formation turn rate): the slots swing round the leader as fast as the formation
            # heading turns; with the leader's heading (Eq 13) a 90 deg corner moves a slot 6 m away by
            # several metres within a second, more than a real follower can make up (7-10 m slot errors
            # on SITL). The formation's heading follows the leader's at a rate its followers can keep.
            theta = float(limit_turn(theta0, theta, st.formation_turn_rad * dt, "wrapped"))
    lead_new = advance(pos[:1], new_head[:1], speeds[:1], dt)[0]                # Eq 14

    # ---- followers: Eqs 15-26, with the slot as the attractor even when repelled
    slots = np.empty((n, 2))
    slots[0] = lead_new
    if n > 1:
        # Eq 15; at the goal the stations stay where they were set, whatever the leader does
        slots[1:] = world_slots(lead_new, theta, offsets) if goal_stations is None else goal_stations[1:]
        rows = np.arange(1, n)
        pf = pos[rows]
        d_slot = planar_norm(slots[rows] - pf)
        # DEPARTURE (Eq 24): a repelled follower keeps its slot as the attractor instead of the goal.
        # Heading for the goal takes it out of the formation and across its neighbours' paths (the
        # hull-hull contacts of the paper's runs); with the hull repulsion, the vortex and the
        # filter it goes round the obstacle and rejoins. A slot inside an obstacle is pushed out
        # to its grown edge, so the follower waits beside the obstacle rather than pressing into it.
        # DEPARTURE (leader's lane): followers keep clear of the stretch of water the leader is about to
        # take (a capsule from its new position towards its attractor). Without it, followers that sit
        # in their slots can box in a leader that must turn back or escape from a pocket.
        caps_f = caps_apf
        lane_index = None
        if d_goal0 > tol:
            lane_dir = lead_target - lead_new
            ln = float(np.hypot(*lane_dir))
            if ln > 1e-9:
                lane_m = 3.0 * params.boat_length_m + 5.0 * params.leader_speed_mps
                lane = Capsules(lead_new[None], (lead_new + lane_dir / ln * min(lane_m, ln))[None],
                                np.array([st.hull_radius_m]))
                caps_f = Capsules(np.concatenate([caps_apf.a, lane.a]), np.concatenate([caps_apf.b, lane.b]),
                                  np.concatenate([caps_apf.r, lane.r]))
                lane_index = len(caps_apf)
        aims = slots[rows]
        if st.slot_tau_s is not None:
            # DEPARTURE (feed forward): Eq 25 aims to land on the slot within one step, so a follower in its
            # slot is told to stop, falls behind, is told full speed, overshoots: at 10 Hz a real boat, whose
            # speed lags its command by about a second, surges round its slot (1.7 m RMS on SITL). Here a
            # follower aims at where its slot will be one time constant ahead: its velocity is the slot's
            # own (the leader's step and the formation's turn) plus its error over that time.
            # where the slots are at the step's start
            slots_now = world_slots(pos[0], theta0, offsets) if goal_stations is None else goal_stations[1:]
            slot_v = (slots[rows] - slots_now) / dt
            aims = slots_now + slot_v * st.slot_tau_s
        targets = push_out(aims, caps_f, inflate)
        # DEPARTURE (Eq 24, the reference of a repelled follower): a follower whose slot is blocked
        # (inside an obstacle grown by hull and margin, or out of sight behind one) follows the
        # leader's track instead, to the point of it about as far behind the leader as its slot is,
        # and rejoins its slot as soon as it is free and in sight. The paper sends it to the goal,
        # out of the formation and across its neighbours' paths; the track is water the leader has
        # just crossed safely, and a follower on it does not box the leader in.
        trail = mem.trail
        if trail is not None and len(trail):
            blocked = ~line_of_sight(pf, slots[rows], caps_f, inflate)
            if blocked.any():
                pts = np.concatenate([trail, lead_new[None]])[::-1]                  # newest (leader) first
                behind = np.concatenate([[0.0], np.cumsum(planar_norm(pts[1:] - pts[:-1]))])
                ks = np.nonzero(blocked)[0]
                for k, j in zip(ks.tolist(), _trail_points(pf[ks], pts, behind, np.hypot(offsets[ks, 0], offsets[ks, 1]),
                                                           caps_f, inflate)):
                    if j is not None:
                        targets[k] = pts[j]
                        reference[rows[k]] = "trail"
        escaping = [k for k, i in enumerate(rows) if paths[i] is not None]
        if escaping:
            # each escaping follower sees the obstacles and the other boats (where they are now): all of them
            # at once, each sight line leaving out the boat's own circle
            seen_by = _with_boats(caps_apf, pos, None, st.hull_radius_m)
            ks = np.array(escaping)
            own = len(caps_apf) + rows[ks]
            free = line_of_sight_each(pf[ks], slots[rows[ks]], seen_by, inflate + st.influence_m, own)
            for k in ks[free].tolist():
                paths[rows[k]] = None
            ks, own = ks[~free], own[~free]
            for k, (point, _) in zip(ks.tolist(), lookahead_points(pf[ks], [paths[rows[k]] for k in ks.tolist()],
                                                                     seen_by, inflate, own)):
                targets[k] = point
                reference[rows[k]] = "subgoal"
        others = np.concatenate([lead_new[None], pos[1:]])                      # ERRATA 12
        others_h = np.concatenate([new_head[:1], heads0[1:]])
        d_ref = planar_norm(targets - pf)
        if st.slot_tau_s is not None:  # Eq 25 with the time constant for dt: v = min(v_m, |aim - p| / tau)
            d_ref = np.where(reference[rows] == "slot", d_ref * (dt / st.slot_tau_s), d_ref)
        h, v, a, r, rep_f, want_f = _propose(params, st, pf, heads0[rows], targets, params.k_slot, caps_f, others, others_h,
                                     rows, params.follower_max_speed_mps, d_ref,
                                     Room.of_parts(n - 1, obstacles.centres, scene.room_end, scene.room_reach, st.hull_radius_m,
                                                   others, rows,
                                                   scene.obstacle_index if use_grid(n - 1, n + len(caps)) else None),
                                     room_floor,
                                     n_real=len(caps), turn_sign=turn_sign[rows], lane_index=lane_index)
        if goal_stations is not None and kinematic:
            # (an escape sub-goal too: near a station in plain sight of the obstacles the escape is over; the boats
            # round a tight formation's station would hide it from the escape's own sight test for good)
            near = (reference[rows] != "trail") & (d_slot <= FINAL_APPROACH_M) & (d_slot > params.slot_tolerance_m)
            if near.any():
                ks = np.nonzero(near)[0]
                ks = ks[line_of_sight(pf[ks], targets[ks], caps_apf, tight)]
            if near.any() and len(ks):
                # (the leader, at its station, and followers within a step of theirs count as settled)
                at_own = np.concatenate([[True], d_slot <= params.follower_max_speed_mps * dt])
                ks = ks[_way_clear_of_boats(pf[ks], targets[ks], others, rows[ks],
                                            st.hull_radius_m + 0.5 * params.boat_width_m + st.hard_margin_m, at_own)]
            if near.any() and len(ks):
                room_obs = Room.of_parts(len(ks), obstacles.centres, scene.room_end, scene.room_reach,
                                         st.hull_radius_m, np.zeros((0, 2)), None)
                h[ks], v[ks], want_f[ks] = final_approach(params, st, pf[ks], heads0[rows[ks]], targets[ks],
                                                          d_ref[ks], turn_sign[rows[ks]], room_obs, room_floor)
                reference[rows[ks]] = "station"
                for i in rows[ks].tolist():
                    paths[i] = None
        settled = d_slot <= params.slot_tolerance_m                             # Algorithm 1 line 9
        if st.slot_tau_s is not None:  # in a slot that moves, a follower moves with it
            settled &= planar_norm(slot_v) * dt <= params.slot_tolerance_m
        new_head[rows] = np.where(settled, heads0[rows], h)
        wanted[rows] = np.where(settled, heads0[rows], want_f)
        speeds[rows] = np.where(settled, 0.0, v)
        f_att[rows], f_rep[rows], repelled[rows] = a, r, rep_f
        if st.filter_on:
            fr = motion(new_head, speeds, order=rows, committed=np.array([0]))
            wanted[rows] = np.where(fr.headings[rows] != new_head[rows], fr.headings[rows], wanted[rows])
            new_head[rows], speeds[rows] = fr.headings[rows], fr.speeds[rows]

    new_pos = advance(pos, new_head, speeds, dt)                                # Eqs 14, 26

    # ---- progress, stall detection, escapes (stall.py)
    moved = speeds * dt
    dist_end = np.empty(n)
    dist_end[0] = float(np.hypot(*(goal - new_pos[0])))
    if n > 1:
        dist_end[1:] = planar_norm(slots[1:] - new_pos[1:])
    progress = list(mem.progress)
    esc = list(mem.escape_steps)
    reason = None
    leader_at_goal = dist_end[0] <= tol
    arrived = mem.arrived_steps + 1 if leader_at_goal else 0
    straight = Progress() if leader_at_goal else mem.straight
    for i in range(n):
        # the leader until it is at the goal; a follower while clearly out of its slot, or, once the
        # leader has arrived, until it is in its slot
        if i == 0:
            watched = not leader_at_goal
        else:
            watched = dist_end[i] > (params.slot_tolerance_m if leader_at_goal else FOLLOWER_WATCH_M)
        if not watched:
            progress[i] = Progress()
            esc[i] = 0
            continue
        if i > 0 and arrived == 1:
            # the slot stops moving when the leader arrives: progress towards it counts from now (a follower
            # still on its way round an obstacle was closer to where its slot was long ago)
            progress[i] = Progress()
        togo = dist_end[i]
        if i == 0:
            # on an escape path the way to the goal is along it: a leader going back round a pocket makes
            # progress though it gets no closer to the goal for a while; its straight-line progress is
            # watched as well, over twice the give-up time, so that escapes that lead back to the same
            # minimum are reported, not driven round for ever
            if lead_k is not None and paths[0] is not None:
                togo = path_to_go(new_pos[0], paths[0], lead_k, goal)
            straight = update_progress(straight, dist_end[0], moved[0], st.progress_m)
            if straight.steps >= 2 * st.give_up_steps:
                reason = (f"leader: no closer to the goal for {straight.steps * dt:.0f} s "
                          f"({stall_kind(straight, st.progress_m)}), escapes did not help")
                break
        progress[i] = update_progress(progress[i], togo, moved[i], st.progress_m)
        if paths[i] is not None:
            esc[i] += 1
        if progress[i].steps >= st.window_steps:
            who = "leader" if i == 0 else f"follower {i}"
            what = "the goal" if i == 0 else "its slot"
            kind = stall_kind(progress[i], st.progress_m)
            # a follower gives up only on a slot that no longer moves (the leader has arrived)
            stuck_for = progress[i].steps if i == 0 else min(progress[i].steps, arrived)
            if stuck_for >= st.give_up_steps:
                reason = (f"{who}: no progress towards {what} for {progress[i].steps * dt:.0f} s "
                          f"({kind}), escape did not help")
                break
            if not st.escape:
                reason = f"{who}: {kind}, no progress towards {what} for {progress[i].steps * dt:.0f} s"
                break
            if progress[i].steps % st.window_steps == 0:
                end = goal if i == 0 else push_out(slots[i][None], caps, inflate)[0]
                # a follower's slot moves on with the leader: it goes as near as it can and tries again
                # later; only the leader's goal (or a follower's slot once the leader has arrived) can be
                # out of reach for good
                final = i == 0 or leader_at_goal
                # the search sees the gaps the field fills as closed (a path through one would lead the boat
                # into a filler it cannot pass), and is complete: it misses no way a boat could go (a boat that
                # came in through a gap a little wider than two growths must find its way back out)
                path = None
                if i > 0:
                    # DEPARTURE (a follower's escape goes round the other boats): a follower blocked by boats
                    # standing in their slots between it and its own (the APF has a minimum behind them, the
                    # paper's field does not know of it) searches its way round them as well, where they are
                    # now; if they close it in, round the obstacles only, as the leader does
                    path = grid_path(new_pos[i], end, _with_boats(caps_apf, new_pos, i, st.hull_radius_m), inflate,
                                     st.grid_cell_m, tight_inflate_m=tight, complete=True)
                if path is None:
                    path = grid_path(new_pos[i], end, caps_apf, inflate, st.grid_cell_m, tight_inflate_m=tight,
                                     partial=not final, complete=True)
                if path is None and np.any(obstacles.velocities != 0):
                    # the predicted sweep of a moving obstacle may close the way only for a while:
                    # take the way past where the obstacles are now, and look again later
                    now = _with_gap_fillers(Capsules(caps.a, caps.a, caps.r), min_gap, params.grid_min_pairs)
                    path = grid_path(new_pos[i], end, now, inflate, st.grid_cell_m, tight_inflate_m=tight,
                                     partial=True, complete=True)
                if path is None and final:
                    reason = (f"{who}: {kind}, and no free path to {what} on the {st.grid_cell_m:g} m grid "
                              f"(obstacles grown by hull and margin)")
                    break
                paths[i] = path
                esc[i] = 0
                if i == 0 and path is not None:
                    # progress along the new path counts from its start (the give-up time runs on)
                    progress[0] = replace(progress[0], best_m=path_to_go(new_pos[0], path, 0, goal))
    dh = wrap_angle(new_head - heads0)
    # the turn direction is remembered only while turning on the spot (speed well below its cap)
    spot = speeds < 0.5 * max_speeds
    new_sign = np.where(spot & (np.abs(dh) > 1e-9), np.sign(dh), 0.0)
    trail = mem.trail if mem.trail is not None else np.zeros((0, 2))
    if not len(trail) or np.hypot(*(new_pos[0] - trail[-1])) >= TRAIL_STEP_M:
        keep = int((float(planar_norm(offsets).max(initial=0.0)) + TRAIL_EXTRA_M) / TRAIL_STEP_M) + 1
        trail = np.concatenate([trail, new_pos[:1]])[-keep:]
    own = mem.stations if leader_at_goal else None
    if arrived == 1 and stations is None and n > 1:
        own = own_stations(params, st, new_pos, theta, offsets, obstacles)
    new_mem = SafeMemory(tuple(progress), tuple(paths), tuple(esc), reason, arrived, new_sign, trail, straight, own)
    if reason is not None:
        new_mem = replace(new_mem, escape_steps=(0,) * n)
    return _result(params, state, new_pos, new_head, speeds, theta, goal, offsets, f_att, f_rep, repelled,
                   reference, new_mem, reason, slots=slots, wanted=wanted)


def own_stations(params: PlannerParams, st: SafeSettings, positions: np.ndarray, formation_heading: float,
                 offsets: np.ndarray, obstacles: Obstacles) -> np.ndarray:
    """DEPARTURE (stations at the goal): when the leader arrives, each follower's attractor becomes a fixed
    station, its slot there (Eq 15) unless that lies within the hull's circumradius plus the margin of an
    obstacle's edge (or on a station moved before it), then the nearest point that does not and keeps room
    for hulls at any heading from every other station (resolve_stations). A slot beside an obstacle is
    an APF equilibrium off the slot (the repulsion there outweighs the attraction near it) and a slot
    inside one cannot be reached at all: followers oscillated there until they gave up. The formation's
    own spacing is kept (a tight formation is not spread); the leader's station is where it stopped.

    DEPARTURE (followers to free stations): the followers' stations are then assigned to the followers
    where they are, with the least total distance (the Hungarian method), not by slot number. Followers that
    came round obstacles out of order drove through each other's way to their own slots and jammed hull to
    hull; with the least total distance no two straight ways to the stations cross.
    ``positions``: (N, 2), the leader first. Returns (N, 2), row k the station of boat k."""
    leader = positions[0]
    offsets = np.asarray(offsets, float).reshape(-1, 2)
    pts = np.vstack([np.zeros((1, 2)), offsets])
    nearest = float(planar_norm(pts[:, None, :] - pts[None, :, :])[np.triu_indices(len(pts), 1)].min())
    clearance = st.hull_radius_m + st.margin_m
    step_m = 0.25
    reach = 2.0 * float(np.max(obstacles.radii, initial=0.0)) + 2.0 * clearance + 2.0 * st.hull_radius_m
    found = resolve_stations(leader, formation_heading, offsets, spacing_m=nearest,
                             obstacle_centres=obstacles.centres, obstacle_radii=obstacles.radii,
                             clearance_m=clearance, moved_spacing_m=2.0 * st.hull_radius_m + st.margin_m,
                             search_step_m=step_m, search_rings=int(math.ceil(reach / step_m)))
    out = found.points.copy()
    out[0] = leader
    follow = positions[1:]
    cost = planar_norm(follow[:, None, :] - out[None, 1:]).tolist()
    out[1:] = out[1:][np.array(min_cost_assignment(cost), dtype=np.int64)]
    out.flags.writeable = False
    return out


def _way_clear_of_boats(starts: np.ndarray, stations: np.ndarray, boats: np.ndarray, own: np.ndarray,
                        reach_m: float, settled: np.ndarray | None = None) -> np.ndarray:
    """(K,) bool: no other boat's centre within reach_m (a hull's circle, a beam and the margin: a hull passing
    it clears its corners) of the straight way starts[k] -> stations[k], leaving out boat own[k] and the boats
    ``settled`` (N,) at their own stations that near the station itself (a tight formation's neighbours, which
    the way must end beside). A boat in the way is left to the field (its repulsion and sliding): driven
    straight past it, a hull ends pinned beside it, able neither to turn nor to go on."""
    ab = stations - starts                                                    # (K, 2)
    w = boats[None, :, :] - starts[:, None, :]                                # (K, N, 2)
    den = np.maximum(einsum("ki,ki->k", ab, ab), 1e-12)
    t = clip(einsum("kni,ki->kn", w, ab) / den[:, None], 0.0, 1.0)
    off = planar_norm(w - t[..., None] * ab[:, None, :])
    at_station = planar_norm(boats[None, :, :] - stations[:, None, :]) < reach_m
    if settled is not None:
        at_station &= settled[None, :]
    blocking = (off < reach_m) & ~at_station
    blocking[np.arange(len(own)), own] = False
    return ~blocking.any(axis=1)


def final_approach(params: PlannerParams, st: SafeSettings, pos: np.ndarray, heads: np.ndarray, aims: np.ndarray,
                   dist_for_speed: np.ndarray, turn_sign, room_obstacles: Room, room_floor: float,
                   max_speed: float | None = None):
    """DEPARTURE (final approach): at the goal a follower near its station, the station in sight and the way
    clear of other boats (_way_clear_of_boats), drives straight at it (and so does a leader repelled near the
    goal, at ``max_speed``): heading to the station within the turn limit (Eqs 12-13, with the hysteresis),
    Eq 25's speed with the fall-off of speed_factor, capped for room to turn from ``room_obstacles``. The
    potential field there has its equilibrium off the station wherever a neighbour or an obstacle still
    repels (the cap of Eq 17 holds the attraction at the repulsion's size however near the station), and
    the room to turn from a neighbour's circle keeps a tight formation's stations out of reach; by
    speed_factor's argument every moving step shortens the distance to the station, so the approach cannot
    dither. The filter still keeps every hull clear. Returns (headings turned to, speeds, headings wanted)."""
    to = aims - pos
    want = np.arctan2(to[:, 1], to[:, 0])
    v_top = follower_speed(dist_for_speed, params.follower_max_speed_mps if max_speed is None else max_speed,
                           params.dt_s, "per-dt")                                                   # Eq 25
    turned = _hysteresis(heads, want, limit_turn(heads, want, params.max_turn_rad, "wrapped"),      # Eqs 12-13
                         turn_sign, params.max_turn_rad)
    v = v_top * speed_factor(wrap_angle(want - turned), st)
    v = room_to_turn_cap(pos, turned, v, params.dt_s, room_obstacles, room_floor)
    return turned, v, want


def _trail_point(p: np.ndarray, pts: np.ndarray, behind: np.ndarray, want: float, caps: Capsules,
                 inflate: float, batch: int = TRAIL_BATCH) -> int | None:
    """Index of the point of the leader's track (pts, ``behind`` metres behind the leader) in sight of p
    whose distance behind is nearest ``want`` (the first such in track order on a tie); None if none is."""
    return _trail_points(np.asarray(p, float)[None], pts, behind, np.array([want]), caps, inflate, batch)[0]


def _trail_points(ps: np.ndarray, pts: np.ndarray, behind: np.ndarray, wants: np.ndarray, caps: Capsules,
                  inflate: float, batch: int = TRAIL_BATCH) -> list:
    """_trail_point for boats at ps (B, 2), each with its own distance behind wanted (B,). The points are
    looked at nearest first, a batch at a time, every boat's batch in one sight test: the nearest seen is
    nearly always in the first batch, and sight is looked at for far fewer points than the whole track."""
    by_fit = np.argsort(np.abs(behind[None, :] - wants[:, None]), axis=1, kind="stable")  # ties in track order
    found: list = [None] * len(ps)
    left = np.arange(len(ps))
    for lo in range(0, len(pts), batch):
        if not len(left):
            break
        near = by_fit[left, lo:lo + batch]                                 # (b, k)
        k = near.shape[1]
        seen = line_of_sight_each(np.repeat(ps[left], k, axis=0), pts[near.ravel()], caps, inflate).reshape(-1, k)
        hit = seen.any(axis=1)
        for b, first in zip(np.nonzero(hit)[0].tolist(), np.argmax(seen[hit], axis=1).tolist()):
            found[int(left[b])] = int(near[b, first])
        left = left[~hit]
    return found


def _result(params, state, new_pos, new_head, speeds, theta, goal, offsets, f_att, f_rep, repelled, reference,
            mem, reason, slots=None, wanted=None) -> StepResult:
    n = len(new_pos)
    if slots is None:
        slots = np.empty((n, 2))
        slots[0] = new_pos[0]
        if n > 1:
            slots[1:] = world_slots(new_pos[0], theta, offsets)
    leader_at_goal = float(np.hypot(*(goal - new_pos[0]))) <= params.leader_goal_tolerance_m
    in_slot = in_slot_flags(params, slots, new_pos, bool(leader_at_goal))
    return StepResult.of_step(state, FleetState(new_pos, new_head, speeds, theta, mem), params.dt_s, slots=slots,
                              in_slot=in_slot, repelled=repelled, reference=reference,
                              attraction=f_att, repulsion=f_rep, stall_reason=reason,
                              wanted_headings=new_head.copy() if wanted is None else wanted)
