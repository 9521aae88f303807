"""The last-line safety filter of `planner: safe`: no boat's hull enters an
obstacle or another boat's hull; a boat slows or stops rather than collide.

Motion model (the planner's kinematic model, Eqs 22 and 26 with ERRATA 5-6):
in one step of dt a boat turns from h0 to h1 (|wrap(h1 - h0)| <= omega_m dt),
then goes straight at speed v along h1. In continuous time, over the step's
parameter tau in [0, 1] the turn happens at constant rate first, then the
straight leg at constant speed; every boat uses the same tau grid, so the poses
of two boats at the same tau are simultaneous. Obstacles move at their
constant velocity over the step.

Check (sampled, but conservative): the path is sampled at S poses; between two
samples any point of a hull moves at most delta = |dp| + R |dh| (R: the hull's
circumradius), and a circle at most |v| dt dtau. A clearance is 1-Lipschitz in
such displacements, so on a segment whose end clearances are c_k, c_k+1 and
whose combined displacement bound is delta, the clearance never falls below
(c_k + c_k+1 - delta) / 2. A motion is admissible when that bound stays at or
above ``min(hard_margin, clearance now)`` for every obstacle and boat, and, for
obstacles, the same holds for the circle round the hull (so that a boat that
has room to turn on the spot keeps it: without reverse, a bow pressed into a
pocket could never get out).

Order: boats are filtered one at a time (leader first, then followers in row
order). Boat i is checked against the committed (already filtered) motions of
boats before it, and against the boats after it standing still at their
current pose. Each boat can always fall back to standing still: that fallback
was part of every earlier boat's check, and standing still keeps every clearance
to a static obstacle as it is. So, by induction over the order, the filter
always finds an admissible motion for every boat, against static obstacles and
boats, from any state without contact; and an admissible motion has no contact
at any time in the step. Against a moving obstacle standing still may not be
enough (the obstacle may run into the boat): then the filter also tries
evasive turns at full speed, takes the best, and flags the boat ``unsafe``.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from usvlink.hull import hull_circumradius, planar_norm, planar_stack, rect_circle_clearance, rect_rect_clearance
from usvlink.planner.paper import wrap_angle, wrap_angle1
from usvlink.planner.neighbours import pairs_within, use_grid
from usvlink.planner.stall import closest_on_segments, segment_distance_1

# Sampling tolerance: path samples are at most this far apart (m of hull-point travel).
SAMPLE_TOLERANCE_M = 0.05
# Speed fractions tried, in order, after the proposed speed (then a stop after the turn, a turn on the
# spot the other way, then a plain stop).
SLOW_FRACTIONS = (0.5, 0.25)
# Braking run-outs are sampled this far apart (the segment bound covers the gaps).
RUNOUT_SPACING_M = 0.2
# Evasive turns (fractions of the turn limit) tried against moving obstacles when standing still is unsafe.
EVASIVE_TURNS = (-1.0, -0.5, 0.0, 0.5, 1.0)


@dataclass(frozen=True)
class FilterResult:
    headings: np.ndarray   # (N,) headings after the step (h1)
    speeds: np.ndarray     # (N,) speeds over the straight leg
    limited: np.ndarray    # (N,) bool: the filter changed the proposed motion
    unsafe: np.ndarray     # (N,) bool: no admissible motion was found (moving obstacle): best effort taken
    min_bound_m: np.ndarray  # (N,) the guaranteed lower bound on clearance over the step (inf: nothing near)


def sample_counts(max_turn_rad: float, max_step_m: float, length_m: float, width_m: float) -> tuple[int, int]:
    """Number of path segments for the turn and for the straight leg, for every boat (so samples are simultaneous)."""
    r = hull_circumradius(length_m, width_m)
    n_turn = max(1, int(math.ceil(r * abs(max_turn_rad) / SAMPLE_TOLERANCE_M - 1e-9)))
    n_straight = max(1, int(math.ceil(abs(max_step_m) / SAMPLE_TOLERANCE_M - 1e-9)))
    return n_turn, n_straight


@functools.lru_cache(maxsize=16)
def _path_grid(n_turn: int, n_straight: int) -> tuple[np.ndarray, np.ndarray]:
    """Turn and travel fractions (S,) at the path samples (cached: the same for every boat and step)."""
    turn = np.concatenate([np.linspace(0.0, 1.0, n_turn + 1), np.ones(n_straight)])
    go = np.concatenate([np.zeros(n_turn + 1), np.linspace(0.0, 1.0, n_straight + 1)[1:]])
    turn.flags.writeable = go.flags.writeable = False
    return turn, go


@functools.lru_cache(maxsize=16)
def _unit_grid(k_samples: int) -> np.ndarray:
    """np.linspace(0, 1, k_samples), read-only (cached: the step's tau grid and the run-outs' fractions)."""
    s = np.linspace(0.0, 1.0, k_samples)
    s.flags.writeable = False
    return s


def _candidates(h0: float, h1: float, v: float, max_turn_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The filter's candidate motions for a proposal (turn from h0 to h1, then speed v), in order: the proposal,
    slower (SLOW_FRACTIONS), stopped after the turn, turned on the spot the other way, stopped without turning.
    Headings (C,) and speeds (C,): on plain floats, the values that np.sign(wrap_angle(h1 - h0)) or 1.0,
    wrap_angle and np.concatenate of np.full and v * np.array(SLOW_FRACTIONS) give (tested so), in 2 numpy
    calls instead of 12."""
    w = wrap_angle1(h1 - h0)
    way = 1.0 if w > 0 else (-1.0 if w < 0 else (w if w != w else 1.0))      # np.sign(w) or 1.0
    back = wrap_angle1(h0 - way * max_turn_rad)
    return (np.array([h1] * (len(SLOW_FRACTIONS) + 2) + [back, h0]),
            np.array([v] + [v * f for f in SLOW_FRACTIONS] + [0.0, 0.0, 0.0]))


def rudder_turn_limit(speeds, max_turn_rad: float, dt_s: float, turn_radius_m: float):
    """A rudder boat's largest heading change in one step at ``speeds``: v dt / r (its turning circle),
    at most ``max_turn_rad``, none without way on."""
    return np.minimum(max_turn_rad, np.abs(speeds) * dt_s / turn_radius_m)


def _rudder_candidates(h0: float, h1: float, v: float, max_turn_rad: float, dt_s: float,
                       turn_radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A rudder boat's candidates: the proposal, slower (SLOW_FRACTIONS), each turning only as far as its
    speed allows (v dt / r), then, under way, the hardest turn at the proposed speed to the side the
    proposal turns and to the other (a rudder boat's way out: keep steerage and turn away), then stopped
    without turning. It cannot turn on the spot, so the candidates of _candidates that do (stop after the
    turn, turn the other way) are not among them."""
    w = wrap_angle1(h1 - h0)
    speeds = [v] + [v * f for f in SLOW_FRACTIONS]
    limits = rudder_turn_limit(np.array(speeds), max_turn_rad, dt_s, turn_radius_m).tolist()
    heads = [h1] + [wrap_angle1(h0 + max(-lim, min(lim, w))) for lim in limits[1:]]
    if v > 0:
        way = 1.0 if w >= 0 else -1.0
        heads += [wrap_angle1(h0 + way * limits[0]), wrap_angle1(h0 - way * limits[0])]
        speeds += [v, v]
    return np.array(heads + [h0]), np.array(speeds + [0.0])


def turning_room(pos: np.ndarray, heading: np.ndarray, turn_radius_m: float, hull_radius_m: float,
                 obstacle_centres: np.ndarray, obstacle_radii: np.ndarray) -> np.ndarray:
    """A rudder boat's room to turn: at each pose (..., 2) / (...), the clearance to the obstacles (M,) of
    its hull going round its tighter turning circle, the better of port and starboard: the distance from
    the circle's centre to each obstacle's edge, less the circle and the hull's circumradius, the least
    over obstacles. Where it is >= 0 the boat can circle there for ever, whatever else it cannot do."""
    nx, ny = -np.sin(heading) * turn_radius_m, np.cos(heading) * turn_radius_m
    best = None
    for side in (1.0, -1.0):
        cx = pos[..., 0] + side * nx
        cy = pos[..., 1] + side * ny
        d = np.hypot(cx[..., None] - obstacle_centres[:, 0], cy[..., None] - obstacle_centres[:, 1]) - obstacle_radii
        c = np.minimum.reduce(d, axis=-1) - turn_radius_m - hull_radius_m
        best = c if best is None else np.maximum(best, c)
    return best


def path_samples(p0: np.ndarray, h0: np.ndarray, h1: np.ndarray, v: np.ndarray, dt_s: float,
                 n_turn: int, n_straight: int) -> tuple[np.ndarray, np.ndarray]:
    """Poses along turn-then-straight motions: positions (..., S, 2), headings (..., S), S = n_turn + n_straight + 1.

    p0 (..., 2), h0, h1, v (...) broadcast together."""
    p0 = np.asarray(p0, float)
    h0 = np.asarray(h0, float)
    dh = wrap_angle(np.asarray(h1, float) - h0)
    v = np.asarray(v, float)
    turn, go = _path_grid(n_turn, n_straight)
    # (the arithmetic broadcasts p0, h0, h1 and v itself: the same values as with them broadcast up front,
    # without np.broadcast_shapes' and np.broadcast_to's Python; only the headings may need it after)
    heads = h0[..., None] + dh[..., None] * turn
    h_end = h0 + dh
    step = (v * dt_s)[..., None] * planar_stack(np.cos(h_end), np.sin(h_end))          # (..., 2)
    pos = p0[..., None, :] + go[:, None] * step[..., None, :]
    if heads.shape[:-1] != pos.shape[:-2]:          # p0 or v broadcast further than h0 and h1
        heads = np.broadcast_to(heads, pos.shape[:-1]).copy()
    return pos, heads


def _segment_moves(pos: np.ndarray, heads: np.ndarray, radius: float) -> np.ndarray:
    """Largest travel of any hull point on each path segment: (..., S-1)."""
    # (np.diff's own subtraction, without its wrappers)
    dp = planar_norm(pos[..., 1:, :] - pos[..., :-1, :])
    return dp + radius * np.abs(heads[..., 1:] - heads[..., :-1])


def _segment_bound(c: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Lower bound of the clearance on each segment, given clearances at the samples (axis -2 = samples)."""
    return 0.5 * (c[..., :-1, :] + c[..., 1:, :] - delta)


def runout_samples(end_pos: np.ndarray, end_head: np.ndarray, v: np.ndarray, decel: float,
                   k_samples: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses along straight braking run-outs v^2/2a from (end_pos, end_head): positions (..., K, 2),
    headings (..., K), and the spacing of the samples (...)."""
    runout = np.asarray(v, float) ** 2 / (2.0 * decel)
    s = _unit_grid(k_samples)
    ahead = planar_stack(np.cos(end_head), np.sin(end_head))
    rp = end_pos[..., None, :] + (s[:, None] * runout[..., None, None]) * ahead[..., None, :]
    rh = np.repeat(np.asarray(end_head, float)[..., None], k_samples, axis=-1)
    return rp, rh, runout / (k_samples - 1)


def filter_motions(positions: np.ndarray, headings: np.ndarray, new_headings: np.ndarray, speeds: np.ndarray,
                   *, order: np.ndarray | None = None, committed: np.ndarray | None = None, quick_accept: bool = True,
                   **setup) -> FilterResult:
    """Make every boat's proposed motion (turn to new_headings[i], then go at speeds[i]) contact-free.

    ``setup``: motion_filter's keyword arguments (the boats' limits, the obstacles, the margins).
    Returns the motions actually to be taken. Proposals must respect the turn limit
    and max_speeds (the planner's own limits); the filter never exceeds them either.
    ``committed`` lists boats whose proposed motion was filtered before (an
    earlier call): it is taken as it is, and the boats in ``order`` are checked
    against it. Boats in neither stand still.
    ``quick_accept`` (a shortcut that decides the same, tested so) takes a proposal
    without the sampled check when whole swept segments are far enough apart.
    """
    return motion_filter(positions, headings, **setup)(new_headings, speeds, order=order, committed=committed,
                                                       quick_accept=quick_accept)


def _near_lists(pos: np.ndarray, reach: np.ndarray, extra: float, centres: np.ndarray, radii: np.ndarray,
                growth: np.ndarray, obs_speed: np.ndarray, rad: float, soft: float, braking: bool,
                turn_reach: float = 0.0):
    """motion_filter's broad phase on neighbour grids: for each boat the obstacles (ascending) and the other
    boats (ascending) that could come within the soft margin this step, by the same tests as on every pair
    (``turn_reach``: how much further a rudder boat's turning circles look for obstacles)."""
    n = len(pos)
    obs_of = [_NONE] * n
    if len(radii):
        far = float(reach.max()) + extra + float((radii + growth + obs_speed).max()) + rad + soft + turn_reach
        qi, cj = pairs_within(pos, centres, far * (1.0 + 1e-9) + 1e-6)
        order = np.argsort(qi * len(radii) + cj, kind="stable")
        qi, cj = qi[order], cj[order]
        gap = planar_norm(pos[qi] - centres[cj]) - radii[cj] - growth[cj] - rad - turn_reach
        if braking:
            near = gap <= reach[qi] + extra + obs_speed[cj] + soft + 1e-9
        else:
            near = gap <= reach[qi] + obs_speed[cj] + soft + 1e-9
        obs_of = _split_by_row(qi[near], cj[near], n)
    far = 2.0 * float(reach.max()) + 2.0 * extra + soft + 2 * rad
    qi, cj = pairs_within(pos, pos, far * (1.0 + 1e-9) + 1e-6)
    order = np.argsort(qi * n + cj, kind="stable")
    qi, cj = qi[order], cj[order]
    gap = planar_norm(pos[qi] - pos[cj]) - 2 * rad
    if braking:
        near = gap <= reach[qi] + reach[cj] + 2 * extra + soft + 1e-9
    else:
        near = gap <= reach[qi] + reach[cj] + soft + 1e-9
    near &= qi != cj
    return obs_of, _split_by_row(qi[near], cj[near], n)


def _split_by_row(qi: np.ndarray, cj: np.ndarray, n: int) -> list:
    """The columns of row-major pairs, one array per row 0..n-1."""
    rows = [_NONE] * n
    if len(qi):
        bounds = np.flatnonzero(np.concatenate([[True], qi[1:] != qi[:-1], [True]])).tolist()
        for lo, hi in zip(bounds[:-1], bounds[1:]):
            rows[int(qi[lo])] = cj[lo:hi]
    return rows


_NONE = np.zeros(0, np.int64)
_NONE.flags.writeable = False


def motion_filter(positions: np.ndarray, headings: np.ndarray,
                  *, dt_s: float, length_m: float, width_m: float,
                  obstacle_centres: np.ndarray, obstacle_radii: np.ndarray, obstacle_velocities: np.ndarray,
                  hard_margin_m: float, max_turn_rad: float, max_speeds: np.ndarray,
                  soft_margin_m: float | None = None,
                  obstacle_growth_m: np.ndarray | None = None,
                  brake_decel_mps2: float | None = None,
                  current_speeds: np.ndarray | None = None,
                  turn_radius_m: float = 0.0):
    """The safety filter for boats at ``positions``/``headings``: a function (new_headings, speeds, *, order,
    committed, quick_accept) -> FilterResult, which filter_motions calls once. What does not depend on the
    proposals (the broad phase, the sweeps of boats standing still) is derived here once, so a planner
    that filters the leader's proposal and then the followers' against it pays for it once a step.

    With ``soft_margin_m`` (> hard margin) a slower motion that keeps that larger
    margin (or does not go deeper into it) is preferred to a faster one that does
    not; stopping is never preferred to a motion that keeps the hard margin.
    With ``obstacle_growth_m`` (M,), obstacles count as that much larger (a moving
    obstacle grown by how far it moves while a boat turns round, so the boat is
    warned in time); when no motion keeps clear of the grown obstacle, the motion
    that keeps the hard margin to the real one and turns the boat most away from
    the threat is taken.
    With ``brake_decel_mps2`` (a real boat, which cannot stop at once), a motion
    is admissible only if the boat can also brake to a stop from its new speed,
    straight ahead at that deceleration, keeping the same margins: the run-out
    v^2 / 2a beyond the step must stay clear of the obstacles and of every other
    boat's own run-out (boats not yet filtered brake from ``current_speeds``
    along their current heading), so that standing still stays a fallback that
    a boat with momentum can really take.
    With ``turn_radius_m`` (rudder boats) every candidate turns at most v dt / r
    at its speed v, and none turns without way on; stopping straight ahead
    stays the fallback.
    """
    pos = np.asarray(positions, float).reshape(-1, 2)
    h0 = np.asarray(headings, float).reshape(-1)
    vmax = np.asarray(max_speeds, float)
    if vmax.shape != h0.shape:
        vmax = np.broadcast_to(vmax, h0.shape)
    n = len(pos)
    centres = np.asarray(obstacle_centres, float).reshape(-1, 2)
    radii = np.asarray(obstacle_radii, float).reshape(-1)
    ovel = np.asarray(obstacle_velocities, float).reshape(-1, 2)
    growth = np.zeros(len(radii)) if obstacle_growth_m is None else np.asarray(obstacle_growth_m, float).reshape(-1)
    rad = hull_circumradius(length_m, width_m)
    soft = hard_margin_m if soft_margin_m is None else max(soft_margin_m, hard_margin_m)
    vmax_top = float(np.maximum.reduce(vmax, initial=0.0))     # vmax.max(initial=0.0), without its Python wrapper
    n_turn, n_straight = sample_counts(max_turn_rad, vmax_top * dt_s, length_m, width_m)
    n_samples = n_turn + n_straight + 1

    # broad phase: what could come within the hard margin of whom during this step (with braking, within
    # the run-outs too: a larger reach, whose test takes in the one without, as rounding is monotonic)
    reach = vmax * dt_s
    obs_speed = planar_norm(ovel) * dt_s
    if brake_decel_mps2:
        v_now = np.zeros(n) if current_speeds is None else np.abs(np.asarray(current_speeds, float).reshape(-1))
        longest = float(max(vmax_top, float(np.maximum.reduce(v_now, initial=0.0)))) ** 2 / (2.0 * brake_decel_mps2)
        k_ro = max(2, int(math.ceil(longest / RUNOUT_SPACING_M)) + 1)
    extra = longest if brake_decel_mps2 else 0.0
    turn_reach = 2.0 * turn_radius_m  # a rudder boat's turning circles (its room to turn) reach that much further
    if use_grid(n, len(radii)) or use_grid(n, n):
        # the same tests on a neighbour grid's pairs (row-major, so each boat's lists come in index order)
        obs_of, boats_of = _near_lists(pos, reach, extra, centres, radii, growth, obs_speed, rad, soft,
                                       bool(brake_decel_mps2), turn_reach)
        near_any = [len(a) > 0 or len(b) > 0 for a, b in zip(obs_of, boats_of)]
    else:
        if len(radii):
            gap_obs = (planar_norm(pos[:, None, :] - centres[None, :, :]) - radii[None, :] - growth[None, :] - rad
                       - turn_reach)
            if brake_decel_mps2:
                near_obs = gap_obs <= reach[:, None] + longest + obs_speed[None, :] + soft + 1e-9
            else:
                near_obs = gap_obs <= reach[:, None] + obs_speed[None, :] + soft + 1e-9
        else:
            near_obs = np.zeros((n, 0), bool)
        gap_boat = planar_norm(pos[:, None, :] - pos[None, :, :]) - 2 * rad
        if brake_decel_mps2:
            near_boat = gap_boat <= reach[:, None] + reach[None, :] + 2 * longest + soft + 1e-9
        else:
            near_boat = gap_boat <= reach[:, None] + reach[None, :] + soft + 1e-9
        near_boat.flat[::n + 1] = False          # the diagonal (np.fill_diagonal, without its Python)
        near_any = (near_obs.any(axis=1) | near_boat.any(axis=1)).tolist()
        obs_of = [row.nonzero()[0] for row in near_obs]
        boats_of = [row.nonzero()[0] for row in near_boat]

    # Quick acceptance. A boat's centre sweeps one straight segment over the step and its run-out (it
    # turns on the spot, then goes straight, then brakes straight on); another boat's sweeps one too
    # (its committed motion, or standing with its run-out), and an obstacle's its motion over the step.
    # When the hulls' circumcircles along those segments keep the soft margin (grown) plus what the
    # sampled segment bounds can lose (half a path segment of each side, half a run-out spacing of
    # each side), every score of the proposal is >= 0: it is taken as the full check would take it.
    def run_out_m(speed: float) -> float:
        return speed * speed / (2.0 * brake_decel_mps2) if brake_decel_mps2 else 0.0

    def sweep(px: float, py: float, heading: float, step_m: float, speed: float):
        d = step_m + run_out_m(speed)
        return (px, py), (px + d * math.cos(heading), py + d * math.sin(heading))

    # (plain floats: the quick acceptance takes a few scalars per pair, where a numpy call costs more)
    pos_l, h0_l, rad2 = pos.tolist(), h0.tolist(), 2 * rad
    v_still = v_now.tolist() if brake_decel_mps2 else [0.0] * n
    still_sweeps = [sweep(*pos_l[j], h0_l[j], 0.0, v_still[j]) for j in range(n)]
    # (each obstacle's swept segment and its radius and growth, as plain floats, where a boat's check asks for it)
    obs_end = centres + ovel * dt_s
    slack = SAMPLE_TOLERANCE_M + RUNOUT_SPACING_M + 0.5 * float(np.maximum.reduce(obs_speed, initial=0.0)) / (n_samples - 1) + 1e-6

    def decide(new_headings: np.ndarray, speeds: np.ndarray, *, order: np.ndarray | None = None,
               committed: np.ndarray | None = None, quick_accept: bool = True) -> FilterResult:
        h1 = np.asarray(new_headings, float).reshape(-1).copy()
        v = np.asarray(speeds, float).reshape(-1).copy()
        order = np.arange(n) if order is None else np.asarray(order)
        limited = np.zeros(n, bool)
        unsafe = np.zeros(n, bool)
        min_bound = np.full(n, np.inf)

        # The sampled paths (and run-outs) are set up only when some boat needs the full check: most steps
        # every boat is quickly accepted (below) or has nothing near, and never looks at them.
        path_pos = path_head = moves = obs_path = obs_moves = ro_pos = ro_head = ro_gap = None

        def sample_setup() -> None:
            nonlocal path_pos, path_head, moves, obs_path, obs_moves, ro_pos, ro_head, ro_gap
            tau = _unit_grid(n_samples)
            # committed paths: boats not yet filtered stand still at their current pose
            path_pos = np.repeat(pos[:, None, :], n_samples, axis=1)
            path_head = np.repeat(h0[:, None], n_samples, axis=1)
            moves = np.zeros((n, n_samples - 1))
            obs_path = centres[None, :, :] + (tau[:, None, None] * dt_s) * ovel[None, :, :]     # (S, M, 2)
            obs_moves = np.broadcast_to(obs_speed[None, :] / (n_samples - 1), (n_samples - 1, len(radii)))
            if brake_decel_mps2:
                ro_pos, ro_head, ro_gap = runout_samples(pos, h0, v_now, brake_decel_mps2, k_ro)
            if committed is not None:
                take_proposals(committed)

        def take_proposals(idx) -> None:
            """Boats idx take their proposed motions: their paths (and run-outs) become the committed ones."""
            if len(idx):
                idx = np.asarray(idx)
                path_pos[idx], path_head[idx] = path_samples(pos[idx], h0[idx], h1[idx], v[idx], dt_s, n_turn, n_straight)
                moves[idx] = _segment_moves(path_pos[idx], path_head[idx], rad)
                if brake_decel_mps2:
                    ro_pos[idx], ro_head[idx], ro_gap[idx] = runout_samples(path_pos[idx, -1], path_head[idx, -1], v[idx],
                                                                            brake_decel_mps2, k_ro)

        # boats with nothing near keep their proposals (below), and nobody's check looks at their paths
        # (near_boat is symmetric)

        sweeps = list(still_sweeps)
        for j in ([] if committed is None else committed):
            sweeps[j] = sweep(*pos_l[j], float(h1[j]), abs(float(v[j])) * dt_s, float(v[j]))
        pending = []     # quickly accepted boats whose sampled paths are not filled in yet

        for i in order:
            if not near_any[i]:
                continue
            jo = obs_of[i]
            jb = boats_of[i]
            vi, h1i = float(v[i]), float(h1[i])
            if quick_accept and 0.0 <= vi <= vmax[i] and abs(wrap_angle1(h1i - h0_l[i])) <= max_turn_rad + 1e-12:
                mine = sweep(*pos_l[i], h1i, abs(vi) * dt_s, vi)
                worst = math.inf
                for a, b, r, g in zip(centres[jo].tolist(), obs_end[jo].tolist(), radii[jo].tolist(), growth[jo].tolist()):
                    worst = min(worst, segment_distance_1(*mine, a, b) - r - max(g, 0.0) - rad)
                for j in jb.tolist():
                    worst = min(worst, segment_distance_1(*mine, *sweeps[j]) - rad2)
                if turn_radius_m > 0 and len(jo) and worst - slack >= soft:
                    # and it ends the step, and its run-out, with room to turn (exact, not sampled)
                    way = np.array([math.cos(h1i), math.sin(h1i)])
                    ends = pos[i] + np.outer([abs(vi) * dt_s, abs(vi) * dt_s + run_out_m(vi)], way)
                    room = turning_room(ends, np.full(2, h1i), turn_radius_m, rad, obs_end[jo], radii[jo])
                    worst = min(worst, float(room.min()) + slack)
                if worst - slack >= soft:
                    sweeps[i] = mine
                    min_bound[i] = worst - slack
                    pending.append(i)
                    continue
            if path_pos is None:
                sample_setup()
            take_proposals(pending)      # the full check below looks at their sampled paths
            pending.clear()

            def evaluate(cand_h: np.ndarray, cand_v: np.ndarray):
                """Scores (C,): the smallest (bound - required) over segments and objects, at the hard
                margin, at the soft margin (both with obstacles grown), and at the hard margin to the
                real obstacles; the nearest grown obstacle at the end; and the paths.

                The exact hull clearances are computed only for objects that the circle round the hull
                cannot already clear by the soft margin on every candidate: the circle's clearance is a
                lower bound of the hull's, so an object it clears adds only scores >= 0, which no choice
                below depends on (they test scores for >= 0, or take the largest of negative ones)."""
                cp, ch = path_samples(pos[i], h0[i], cand_h, cand_v, dt_s, n_turn, n_straight)   # (C, S, 2), (C, S)
                cm = _segment_moves(cp, ch, rad)                                                  # (C, S-1)
                inf = np.full(len(cand_h), np.inf)
                score, score_soft, score_real, bound_min = inf.copy(), inf.copy(), inf.copy(), inf.copy()
                parts = []      # (clearance (C, S, k), bound (C, S-1, k), growth (k,), is_circle)

                def needs_exact(lower: np.ndarray, delta: np.ndarray, g: np.ndarray) -> np.ndarray:
                    """(k,) objects whose lower-bound clearance does not keep the soft margin (grown by g)
                    on every candidate; the bound of the others still counts in bound_min."""
                    nonlocal bound_min
                    worst = np.minimum.reduce(_segment_bound(lower, delta), axis=1)              # (C, k)
                    need = (worst - np.maximum(g, 0.0)[None, :] < soft).any(axis=0)
                    if (~need).any():
                        bound_min = np.minimum(bound_min, np.minimum.reduce(worst[:, ~need], axis=1))
                    return need

                if len(jo):
                    # room to turn: the circle round the hull keeps the margin too (where it does now), so a
                    # boat can always turn on the spot; without reverse, a bow pressed into a pocket is stuck
                    cc = (planar_norm(cp[:, :, None, :] - obs_path[None, :, jo, :])
                          - radii[None, None, jo] - rad)                                          # (C, S, m)
                    dp = planar_norm(cp[:, 1:] - cp[:, :-1])
                    parts.append((cc, _segment_bound(cc, dp[:, :, None] + obs_moves[None, :, jo]), growth[jo], True))
                    delta = cm[:, :, None] + obs_moves[None, :, jo]
                    need = needs_exact(cc, delta, growth[jo])
                    if need.any():
                        jn = jo[need]
                        c = rect_circle_clearance(cp[:, :, None, :], ch[:, :, None], length_m, width_m,
                                                  obs_path[None, :, jn, :], radii[None, None, jn])    # (C, S, m')
                        parts.append((c, _segment_bound(c, delta[:, :, need]), growth[jn], False))
                now = turning_room(pos[i], h0[i], turn_radius_m, rad, centres[jo], radii[jo]) \
                    if turn_radius_m > 0 and len(jo) else -math.inf
                if now >= hard_margin_m:
                    # a rudder boat's room to turn (turning_room) at the step's end, kept where it is now:
                    # circling is then a motion it can always take, and one that keeps it; without it, a boat
                    # stopped with its bow past an obstacle's edge can neither turn (no way on) nor go ahead
                    # (SITL's demo: held there, ArduRover's position hold wandered it in). The price: a rudder
                    # boat does not enter a gap that leaves it no turning circle clear. Where the room is
                    # already lost (the boat did not go quite where it was told) it is not asked for: the
                    # hull's own clearances then decide, and a tight arc out is still allowed.
                    # (at the step's end and, a boat that cannot stop at once, where its run-out ends: on
                    # SITL a rudder follower lost its room in the run-out of steps that each kept it)
                    end = turning_room(cp[:, -1], ch[:, -1], turn_radius_m, rad, obs_path[-1][jo], radii[jo])
                    if brake_decel_mps2:
                        run = (cand_v * cand_v / (2.0 * brake_decel_mps2))[:, None] * np.stack(
                            [np.cos(ch[:, -1]), np.sin(ch[:, -1])], axis=-1)
                        end = np.minimum(end, turning_room(cp[:, -1] + run, ch[:, -1], turn_radius_m, rad,
                                                           obs_path[-1][jo], radii[jo]))
                    room = np.stack([np.full(len(end), now), end], axis=1)[:, :, None]         # (C, 2, 1)
                    parts.append((room, end[:, None, None], np.zeros(1), True))
                if len(jb):
                    other_pos = path_pos[None, jb].transpose(0, 2, 1, 3)                           # (1, S, k, 2)
                    delta = cm[:, :, None] + moves[jb].T[None, :, :]
                    lower = planar_norm(cp[:, :, None, :] - other_pos) - 2 * rad
                    need = needs_exact(lower, delta, np.zeros(len(jb)))
                    if need.any():
                        jn = jb[need]
                        c = rect_rect_clearance(cp[:, :, None, :], ch[:, :, None], other_pos[:, :, need],
                                                path_head[None, jn].transpose(0, 2, 1), length_m, width_m)  # (C, S, k')
                        parts.append((c, _segment_bound(c, delta[:, :, need]), np.zeros(len(jn)), False))
                if brake_decel_mps2:
                    rp, rh, gap = runout_samples(cp[:, -1], ch[:, -1], cand_v, brake_decel_mps2, k_ro)  # (C, K, 2)
                    step_c = gap[:, None, None]
                    if len(jo):
                        end_obs = obs_path[-1][None, None, jo, :]
                        lower = planar_norm(rp[:, :, None, :] - end_obs) - radii[None, None, jo] - rad
                        delta = np.broadcast_to(step_c, lower[:, 1:].shape)
                        need = needs_exact(lower, delta, growth[jo])
                        if need.any():
                            jn = jo[need]
                            c = rect_circle_clearance(rp[:, :, None, :], rh[:, :, None], length_m, width_m,
                                                      obs_path[-1][None, None, jn, :], radii[None, None, jn])  # (C, K, m')
                            parts.append((c, _segment_bound(c, delta[:, :, need]), growth[jn], False))
                    if len(jb):
                        # against the other boats' run-outs, any sample of theirs (not only the simultaneous one);
                        # lower bound: the distance to their run-out segment, less both circumradii
                        a, b = ro_pos[jb, 0], ro_pos[jb, -1]                                       # (k, 2)
                        q = rp[:, :, None, :]
                        lower = (planar_norm(q - closest_on_segments(q, a, b)) - 2 * rad
                                 - 0.5 * ro_gap[jb][None, None, :])                                # (C, K, k)
                        delta = np.broadcast_to(step_c, lower[:, 1:].shape)
                        need = needs_exact(lower, delta, np.zeros(len(jb)))
                        if need.any():
                            jn = jb[need]
                            c = rect_rect_clearance(rp[:, :, None, None, :], rh[:, :, None, None], ro_pos[None, None, jn],
                                                    ro_head[None, None, jn], length_m, width_m)             # (C, K, k', K)
                            c = np.minimum.reduce(c, axis=-1) - 0.5 * ro_gap[jn][None, None, :]
                            parts.append((c, _segment_bound(c, delta[:, :, need]), np.zeros(len(jn)), False))
                # (np.minimum.reduce: what ndarray.min calls, without its Python wrappers)
                for c, b, g, circle in parts:
                    worst = np.minimum.reduce(b, axis=1)                                         # (C, k)
                    real = np.minimum.reduce(worst - np.minimum(hard_margin_m, c[:, 0, :]), axis=1)
                    score_real = np.minimum(score_real, real)
                    cg, wg = c - g, worst - g                                                    # grown
                    hard = np.minimum.reduce(wg - np.minimum(hard_margin_m, cg[:, 0, :]), axis=1)
                    score = np.minimum(score, hard)
                    score_soft = np.minimum(score_soft, hard if circle else
                                            np.minimum.reduce(wg - np.minimum(soft, cg[:, 0, :]), axis=1))
                    if not circle:
                        bound_min = np.minimum(bound_min, np.minimum.reduce(worst, axis=1))
                return score, score_soft, score_real, bound_min, cp, ch, cm

            # 1. the proposal itself; else 2. the proposal, slower, then stop after the turn, then turn on
            #    the spot the other way (a bow pressed against an obstacle may only be able to swing away
            #    from it), then stop without turning: the first that keeps the soft margin while moving,
            #    else the first that keeps the hard one (the soft margin slows a boat down; stopping in a
            #    narrow gap can wedge it). Each candidate's scores depend on its own motion only, so all
            #    are scored at once: one pass over small arrays costs about what one candidate does.
            if turn_radius_m > 0:
                cand_h, cand_v = _rudder_candidates(h0_l[i], h1i, vi, max_turn_rad, dt_s, turn_radius_m)
            else:
                cand_h, cand_v = _candidates(h0_l[i], h1i, vi, max_turn_rad)
            score, soft_score, real_score, bmin, cp, ch, cm = evaluate(cand_h, cand_v)
            k = 0
            evasive = False
            if not soft_score[0] >= -1e-12:
                ok_soft = np.nonzero((soft_score >= -1e-12) & (cand_v > 0))[0]
                ok = np.nonzero(score >= -1e-12)[0]
                if len(ok_soft):
                    k = int(ok_soft[0])
                elif len(ok):
                    k = int(ok[0])
                else:
                    # 3. a moving obstacle too near: turns on the spot and evasive turns at full and half
                    #    speed; of those that keep the hard margin to the real obstacles, the one that turns
                    #    the boat most away from the nearest obstacle; else the best score
                    turns = np.repeat(max_turn_rad * np.array(EVASIVE_TURNS), 3)
                    speeds_e = np.tile([vmax[i], 0.5 * vmax[i], 0.0], len(EVASIVE_TURNS))
                    if turn_radius_m > 0:  # a rudder turns only as far as the speed lets it
                        lim = rudder_turn_limit(speeds_e, max_turn_rad, dt_s, turn_radius_m)
                        turns = np.minimum(np.maximum(turns, -lim), lim)
                    eh = np.concatenate([cand_h, wrap_angle(h0[i] + turns)])
                    ev = np.concatenate([cand_v, speeds_e])
                    score, soft_score, real_score, bmin, cp, ch, cm = evaluate(eh, ev)
                    ok_real = np.nonzero(real_score >= -1e-12)[0]
                    if len(ok_real) and len(jo):
                        g = planar_norm(centres[jo] - pos[i]) - radii[jo] - growth[jo]
                        threat = centres[jo[int(np.argmin(g))]]
                        away = math.atan2(pos[i][1] - threat[1], pos[i][0] - threat[0])
                        align = np.cos(wrap_angle(eh[ok_real] - away)) + 1e-3 * ev[ok_real]
                        k = int(ok_real[int(np.argmax(align))])
                    elif len(ok_real):
                        k = int(ok_real[0])
                    else:
                        k = int(np.argmax(real_score))
                    unsafe[i] = len(ok_real) == 0
                    cand_h, cand_v = eh, ev
                    evasive = True
                straight_on = False
                if not evasive and k == len(cand_h) - 1 and vi > 0 and turn_radius_m <= 0:
                    # DEPARTURE (straight on): every turn, even on the spot, is refused and the boat would stand
                    # still for good: it goes straight on at its heading instead, as fast as keeps the hard
                    # margin (checked like every candidate). A leader whose tight formation's hulls sit within
                    # a hull's swing of its stern could turn neither way and never left the start (3 of 98
                    # extended-generator seeds); going ahead opens the gap, and then it turns.
                    sh = np.full(1 + len(SLOW_FRACTIONS), h0_l[i])
                    sv = vi * np.array((1.0,) + SLOW_FRACTIONS)
                    straight = evaluate(sh, sv)
                    ok_s = np.nonzero(straight[0] >= -1e-12)[0]
                    if len(ok_s):
                        k = int(ok_s[0])
                        cand_h, cand_v, straight_on = sh, sv, True
                        bmin, cp, ch, cm = straight[3:]
                limited[i] = k != 0 or straight_on
                h1[i], v[i] = cand_h[k], cand_v[k]
            path_pos[i], path_head[i], moves[i] = cp[k], ch[k], cm[k]
            sweeps[i] = sweep(*pos_l[i], float(h1[i]), abs(float(v[i])) * dt_s, float(v[i]))
            min_bound[i] = bmin[k]
            if brake_decel_mps2:
                ro_pos[i], ro_head[i], ro_gap[i] = runout_samples(cp[k][-1], ch[k][-1], cand_v[k], brake_decel_mps2, k_ro)
        return FilterResult(headings=h1, speeds=v, limited=limited, unsafe=unsafe, min_bound_m=min_bound)

    return decide
