"""The safe planner's shortcuts (for a step's small arrays) give exactly what the plain computations give:
bit for bit, on random and degenerate inputs."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usvlink.config import load_fleet
from usvlink.hull import (_box_signed_distance, clip, hull_obstacle_clearance, planar_stack, rect_rect_clearance,
                          rect_rect_clearance_few)
from usvlink.planner import Obstacles, initial_state
from usvlink.planner import safe
from usvlink.planner.paper import wrap_angle, wrap_angle1
from usvlink.planner.params import params_from_fleet
from usvlink.planner.safety import filter_motions, motion_filter
from usvlink.planner.stall import Capsules, line_of_sight, push_out

RNG = np.random.default_rng(20261213)


def _same(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)


def test_wrap_angle1_is_wrap_angle_bit_for_bit():
    k = np.arange(-40, 41) * math.pi
    xs = np.concatenate([RNG.uniform(-30, 30, 20000), RNG.normal(0, 1e-15, 200), k, np.nextafter(k, 1e9),
                         np.nextafter(k, -1e9), [0.0, -0.0, 1e300, -1e300]])
    got = np.array([wrap_angle1(x) for x in xs.tolist()])
    want = wrap_angle(xs)
    assert _same(got, want)
    assert np.array_equal(np.signbit(got), np.signbit(want))
    assert all(-math.pi < w <= math.pi for w in got)


def test_planar_stack_and_clip_are_numpys():
    x, y = RNG.normal(size=(4, 3)), RNG.normal(size=(4, 3))
    assert _same(planar_stack(x, y), np.stack([x, y], axis=-1))
    with pytest.raises(ValueError):              # shapes differ: as np.stack does
        planar_stack(x[0], y)
    t = np.concatenate([RNG.normal(size=50), [-0.0, 0.0, np.nan, np.inf, -np.inf]])
    assert _same(clip(t, 0.0, 1.0), np.clip(t, 0.0, 1.0))
    assert np.array_equal(np.signbit(clip(t, 0.0, 1.0)), np.signbit(np.clip(t, 0.0, 1.0)))


def _rect_rect_by_corner(pa, ha, pb, hb, length_m, width_m):
    """rect_rect_clearance as first written: one corner at a time (the reference)."""
    a, b = 0.5 * length_m, 0.5 * width_m
    uax, uay, ubx, uby = np.cos(ha), np.sin(ha), np.cos(hb), np.sin(hb)
    dx, dy = pb[..., 0] - pa[..., 0], pb[..., 1] - pa[..., 1]
    cab, sab = np.abs(uax * ubx + uay * uby), np.abs(uax * -uby + uay * ubx)
    r_cross, r_side = a * cab + b * sab, a * sab + b * cab
    min_overlap = np.minimum(
        np.minimum(a + r_cross - np.abs(dx * uax + dy * uay), b + r_side - np.abs(dx * -uay + dy * uax)),
        np.minimum(r_cross + a - np.abs(dx * ubx + dy * uby), r_side + b - np.abs(dx * -uby + dy * ubx)))
    gap = np.full(np.broadcast_shapes(dx.shape, uax.shape, ubx.shape), np.inf)
    for sa, sb in ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0)):
        qx, qy = dx + sa * a * ubx - sb * b * uby, dy + sa * a * uby + sb * b * ubx
        gap = np.minimum(gap, _box_signed_distance(qx * uax + qy * uay, qx * -uay + qy * uax, a, b))
        qx, qy = -dx + sa * a * uax - sb * b * uay, -dy + sa * a * uay + sb * b * uax
        gap = np.minimum(gap, _box_signed_distance(qx * ubx + qy * uby, qx * -uby + qy * ubx, a, b))
    return np.where(min_overlap < 0.0, np.maximum(gap, 0.0), -min_overlap)


@pytest.mark.parametrize("shape", [(1,), (7,), (3, 5), (2, 3, 4)])
def test_rect_rect_clearance_all_corners_at_once_is_one_at_a_time(shape):
    for scale in (0.3, 1.0, 4.0, 50.0):
        pa, pb = RNG.normal(size=shape + (2,)) * scale, RNG.normal(size=shape + (2,)) * scale
        ha, hb = RNG.uniform(-7, 7, shape), RNG.uniform(-7, 7, shape)
        hb.flat[0] = ha.flat[0]                        # parallel hulls, touching side by side
        pb.reshape(-1, 2)[0] = pa.reshape(-1, 2)[0] + [0.0, 0.8]
        for args in ((pa, ha, pb, hb), (pa[..., None, :], ha[..., None], pb[..., None, :, :] if len(shape) > 1 else pb,
                                        hb[..., None, :] if len(shape) > 1 else hb)):
            assert _same(rect_rect_clearance(*args, 1.0, 0.8), _rect_rect_by_corner(*args, 1.0, 0.8))


def _random_capsules(m: int, moving: bool) -> Capsules:
    a = RNG.uniform(0, 12, (m, 2))
    b = a + (RNG.normal(size=(m, 2)) * 2.0 if moving else 0.0)
    return Capsules(a, b, RNG.uniform(0.2, 2.0, m))


def test_push_out_shortcut_gives_what_the_exact_test_gives():
    for trial in range(300):
        caps = _random_capsules(int(RNG.integers(1, 6)), trial % 2 == 0)
        pts = RNG.uniform(-2, 14, (int(RNG.integers(1, 7)), 2))
        inflate = float(RNG.uniform(0.0, 1.5))
        assert _same(push_out(pts, caps, inflate), push_out(pts, caps, inflate, quick=False))


def test_trail_point_nearest_first_in_batches_is_the_argmin_over_all_seen():
    found = 0
    for trial in range(200):
        caps = _random_capsules(int(RNG.integers(1, 5)), trial % 3 == 0)
        pts = np.cumsum(RNG.normal(size=(int(RNG.integers(2, 60)), 2)) * 0.4, axis=0) + 6.0
        behind = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
        if trial % 5 == 0:
            behind = np.round(behind)                  # ties: the first in track order wins
        p, want = RNG.uniform(0, 12, 2), float(RNG.uniform(0, behind[-1] + 1.0))
        seen = line_of_sight(p, pts, caps, 0.5)
        expected = int(np.nonzero(seen)[0][np.argmin(np.abs(behind[seen] - want))]) if seen.any() else None
        for batch in (1, 3, 12, 1000):
            assert safe._trail_point(p, pts, behind, want, caps, 0.5, batch) == expected
        found += expected is not None
    assert found > 50


def _fleet():
    cfg = load_fleet("configs/fleet.yaml")
    params = params_from_fleet(cfg, 0.1)
    obs = Obstacles(np.array([[o.x_m, o.y_m] for o in cfg.obstacles]).reshape(-1, 2),
                    np.array([o.radius_m for o in cfg.obstacles]), np.zeros((len(cfg.obstacles), 2)))
    return params, np.array([cfg.mission.goal.x_m, cfg.mission.goal.y_m]), obs


def test_one_filter_setup_for_two_calls_decides_as_two_filters():
    for trial in range(60):
        n, m = int(RNG.integers(2, 7)), int(RNG.integers(0, 4))
        pos = RNG.uniform(0, 8, (n, 2))
        h0 = RNG.uniform(-math.pi, math.pi, n)
        h1 = h0 + RNG.uniform(-0.1, 0.1, n)
        v = RNG.uniform(0, 0.5, n)
        kw = dict(dt_s=0.1, length_m=1.0, width_m=0.8, obstacle_centres=RNG.uniform(0, 8, (m, 2)),
                  obstacle_radii=RNG.uniform(0.3, 1.5, m), obstacle_velocities=RNG.normal(size=(m, 2)) * (trial % 2),
                  hard_margin_m=0.05, soft_margin_m=0.3, max_turn_rad=0.1, max_speeds=np.full(n, 0.5),
                  brake_decel_mps2=0.5 if trial % 3 else None, current_speeds=RNG.uniform(0, 0.5, n))
        shared = motion_filter(pos, h0, **kw)
        lead = shared(h1, v, order=np.array([0]))
        lead_alone = filter_motions(pos, h0, h1, v, order=np.array([0]), **kw)
        h2, v2 = h1.copy(), v.copy()
        h2[0], v2[0] = lead.headings[0], lead.speeds[0]
        rest = shared(h2, v2, order=np.arange(1, n), committed=np.array([0]))
        rest_alone = filter_motions(pos, h0, h2, v2, order=np.arange(1, n), committed=np.array([0]), **kw)
        for r0, r1 in ((lead, lead_alone), (rest, rest_alone)):
            for f in ("headings", "speeds", "limited", "unsafe", "min_bound_m"):
                assert _same(getattr(r0, f), getattr(r1, f))


def test_scene_memo_follows_the_obstacles_values_not_the_object():
    params, goal, obs = _fleet()
    state = initial_state(params, 0.0, 0.0, 0.0)
    for _ in range(30):
        state = safe.step(params, state, goal, obs).state
    mutable = Obstacles(obs.centres.copy(), obs.radii.copy(), obs.velocities.copy())
    r1 = safe.step(params, state, goal, mutable)
    mutable.centres[:] = state.positions[0] + [3.0, 0.0]      # changed in place: a different scene
    r2 = safe.step(params, state, goal, mutable)
    safe._SCENE_CACHE.clear()
    r2_fresh = safe.step(params, state, goal, mutable)
    r1_fresh = safe.step(params, state, goal, Obstacles(obs.centres.copy(), obs.radii.copy(), obs.velocities.copy()))
    assert _same(r2.state.headings, r2_fresh.state.headings) and _same(r2.state.positions, r2_fresh.state.positions)
    assert _same(r1.state.headings, r1_fresh.state.headings) and _same(r1.state.positions, r1_fresh.state.positions)
    assert not _same(r1.forces["repulsion"], r2.forces["repulsion"])


def test_segment_distance_on_floats_is_the_vectorised_one_bit_for_bit():
    from usvlink.planner.stall import segment_distance, segment_distance_1
    k = 4000
    p, q, a, b = (RNG.uniform(-5, 5, (k, 2)) for _ in range(4))
    q[::7] = p[::7]                                    # degenerate sight lines (points)
    b[::5] = a[::5]                                    # static capsules (points)
    a[::11] = p[::11]                                  # touching ends
    q[::13] = p[::13] + 2.0 * (b[::13] - a[::13])       # parallel
    a[::17] = 0.5 * (p[::17] + q[::17])                # collinear, overlapping
    b[::17] = p[::17] + 1.5 * (q[::17] - p[::17])
    p[::19] = np.round(p[::19])                        # exact zeros and crossings at grid points
    q[::19], a[::19], b[::19] = -p[::19], np.round(a[::19]), -np.round(a[::19])
    want = segment_distance(p, q, a, b)
    got = np.array([segment_distance_1(*pair) for pair in zip(p.tolist(), q.tolist(), a.tolist(), b.tolist())])
    assert _same(got, want)
    assert (want == 0).sum() > 100


def test_line_of_sight_on_floats_for_few_pairs_is_the_vectorised_one():
    from usvlink.planner import stall
    for trial in range(300):
        caps = _random_capsules(int(RNG.integers(1, 6)), trial % 2 == 0)
        targets = RNG.uniform(-1, 13, (int(RNG.integers(1, 6)), 2))
        p = RNG.uniform(-1, 13, 2) if trial % 3 else RNG.uniform(-1, 13, targets.shape)
        inflate = float(RNG.uniform(0.0, 1.0))
        quick = stall.line_of_sight(p, targets, caps, inflate)
        old, stall.SCALAR_PAIRS = stall.SCALAR_PAIRS, 0
        try:
            assert _same(quick, stall.line_of_sight(p, targets, caps, inflate))
        finally:
            stall.SCALAR_PAIRS = old


def _line_of_sight_broadcast(p, targets, caps, inflate_m):
    """line_of_sight as it was before the one-start shortcut: the start broadcast to every target up front."""
    from usvlink.hull import planar_norm
    from usvlink.planner.stall import segment_distance
    targets = np.asarray(targets, float).reshape(-1, 2)
    p = np.broadcast_to(np.asarray(p, float), targets.shape)
    need = caps.r + inflate_m
    lower = (planar_norm(0.5 * (p + targets)[:, None, :] - caps.mid[None])
             - 0.5 * planar_norm(targets - p)[:, None] - caps.half[None])
    clear = np.ones(lower.shape, bool)
    ki, mj = np.nonzero(lower <= need[None, :])
    if len(ki):
        clear[ki, mj] = segment_distance(p[ki], targets[ki], caps.a[mj], caps.b[mj]) > need[mj]
    return clear.all(axis=1)


def test_line_of_sight_one_start_and_nothing_near_is_the_broadcast_one():
    from usvlink.planner import stall
    n_clear = n_blocked = 0
    for trial in range(600):
        caps = _random_capsules(int(RNG.integers(1, 6)), trial % 2 == 0)
        k = int(RNG.integers(0, 14))
        spread = 40.0 if trial % 4 == 0 else 13.0          # far targets: often nothing near a sight line
        targets = RNG.uniform(-spread, spread, (k, 2))
        p = (RNG.uniform(-1, 13, 2), RNG.uniform(-1, 13, (k, 2)), RNG.uniform(-1, 13, (1, 2)))[trial % 3]
        inflate = float(RNG.uniform(0.0, 1.0))
        want = _line_of_sight_broadcast(p, targets, caps, inflate)
        for pairs in (stall.SCALAR_PAIRS, 0, 1000):        # the float path, the vectorised path, floats for all
            old, stall.SCALAR_PAIRS = stall.SCALAR_PAIRS, pairs
            try:
                assert _same(stall.line_of_sight(p, targets, caps, inflate), want)
            finally:
                stall.SCALAR_PAIRS = old
        n_clear += int(want.sum()); n_blocked += int((~want).sum())
    assert n_clear > 200 and n_blocked > 200


def test_numpy_calls_without_their_wrappers_are_the_same_values():
    """np.minimum.reduce for ndarray.min (the filter's scores), slices for np.diff (_segment_moves, the
    trail's lengths), planar_norm for np.linalg.norm (the vortex's unit vectors): bit for bit, signed zeros too."""
    from usvlink.hull import planar_norm
    from usvlink.planner.safety import _segment_moves
    x = RNG.normal(size=(7, 9, 4))
    x.flat[::13] = -0.0
    x.flat[::17] = 0.0
    x.flat[::29] = np.inf
    x.flat[5] = np.nan
    for axis in (0, 1, 2, -1):
        got, want = np.minimum.reduce(x, axis=axis), x.min(axis=axis)
        assert _same(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    pos, heads = RNG.normal(size=(3, 5, 6, 2)), RNG.normal(size=(3, 5, 6))
    want = planar_norm(np.diff(pos, axis=-2)) + 0.7 * np.abs(np.diff(heads, axis=-1))
    assert _same(_segment_moves(pos, heads, 0.7), want)
    pts = RNG.normal(size=(12, 2))
    assert _same(pts[1:] - pts[:-1], np.diff(pts, axis=0))
    assert _same(pts[4:] - pts[3:-1], np.diff(pts[3:], axis=0))
    v = np.concatenate([RNG.normal(size=(50, 2)) * 10.0 ** RNG.integers(-8, 8, (50, 1)), [[0.0, 0.0], [-0.0, 3.0]]])
    assert _same(planar_norm(v)[:, None], np.linalg.norm(v, axis=1, keepdims=True))


def test_hull_repulsion_pairs_on_floats_are_the_vectorised_ones():
    """accumulate's plain-float path (_pair_pushes_1, up to FLOAT_PAIRS pairs) gives the vectorised sums bit for
    bit: boats packed among obstacles, gap fillers and each other, some inside the soft-rho band (the float path
    hands those back), targets on the boat (zero unit vectors), boats on an obstacle's centre (zero offsets)."""
    params, _, _ = _fleet()
    st = safe.settings(params)
    cases = {"floats": 0, "band": 0}
    for trial in range(400):
        n, m = int(RNG.integers(1, 7)), int(RNG.integers(0, 5))
        pos = RNG.uniform(0, 6, (n, 2))
        heads = RNG.uniform(-math.pi, math.pi, n)
        targets = pos + RNG.normal(size=(n, 2)) * 3.0
        targets[::3] = pos[::3]                          # at the target: no direction to it
        caps = _random_capsules(m, trial % 2 == 0)
        if m and trial % 5 == 0:
            pos[0] = caps.a[0]                            # on a capsule's end (its closest point)
        lane = m - 1 if m and trial % 4 == 0 else None
        others, others_h = pos.copy(), heads.copy()
        args = (params, st, pos, heads, targets, caps, others, others_h, np.arange(n), m if trial % 3 else None, lane)
        want = None
        for pairs in (0, safe.FLOAT_PAIRS, 10000):
            old, safe.FLOAT_PAIRS = safe.FLOAT_PAIRS, pairs
            try:
                got = safe.hull_repulsion(*args)
            finally:
                safe.FLOAT_PAIRS = old
            if want is None:
                want = got
            for g, w in zip(got, want):
                assert _same(g, w) and np.array_equal(np.signbit(g), np.signbit(w))
        f = want[0]
        cases["floats"] += bool(f.any())
        gaps = hull_obstacle_clearance(pos, heads, params.boat_length_m, params.boat_width_m, caps.a, caps.r) \
            if m else np.zeros((n, 0))
        cases["band"] += bool((gaps - st.margin_m < safe._soft_rho_floor(st)).any())
    assert cases["floats"] > 200 and cases["band"] > 20, cases


def test_push_out_on_floats_for_few_points_is_the_vectorised_loop():
    """push_out's plain-float loop (_push_out_1, up to SCALAR_PAIRS point-capsule pairs) moves the points the
    vectorised loop moves, to the same place, bit for bit: points deep inside overlapping capsules (pushed out
    of one into the next, so later iterations count), on a segment (no direction out), at its ends."""
    from usvlink.planner import stall
    moved = several = 0
    for trial in range(600):
        caps = _random_capsules(int(RNG.integers(1, 6)), trial % 2 == 0)
        pts = RNG.uniform(-2, 14, (int(RNG.integers(1, 7)), 2))
        k = int(RNG.integers(0, len(caps)))
        pts[0] = caps.a[k] + (caps.b[k] - caps.a[k]) * float(RNG.choice([0.0, 0.5, 1.0, RNG.uniform()]))
        if trial % 3 == 0:                       # a chain of overlapping circles
            caps = Capsules(np.vstack([caps.a, caps.a[:1] + [0.9, 0.0]]), np.vstack([caps.b, caps.a[:1] + [0.9, 0.0]]),
                            np.concatenate([caps.r, [1.0]]))
        inflate = float(RNG.uniform(0.0, 1.5))
        want = push_out(pts, caps, inflate, quick=False)
        for pairs, iterations in ((stall.SCALAR_PAIRS, 3), (1000, 3), (1000, 1), (0, 3)):
            old, stall.SCALAR_PAIRS = stall.SCALAR_PAIRS, pairs
            try:
                got = push_out(pts, caps, inflate, iterations=iterations)
            finally:
                stall.SCALAR_PAIRS = old
            ref = want if iterations == 3 else push_out(pts, caps, inflate, iterations=iterations, quick=False)
            assert _same(got, ref) and np.array_equal(np.signbit(got), np.signbit(ref))
        moved += int((want != pts).any(axis=1).sum())
        several += int(not _same(push_out(pts, caps, inflate, iterations=1, quick=False), want))
    assert moved > 300 and several > 10, (moved, several)


def _candidates_vectorised(h0, h1, v, max_turn_rad):
    """The filter's candidates as first written (numpy on one boat's scalars): the reference."""
    from usvlink.planner.safety import SLOW_FRACTIONS
    h0, h1, v = np.float64(h0), np.float64(h1), np.float64(v)
    fr = np.array(SLOW_FRACTIONS)
    way = np.sign(wrap_angle(h1 - h0)) or 1.0
    back = wrap_angle(h0 - way * max_turn_rad)
    return np.concatenate([np.full(len(fr) + 2, h1), [back, h0]]), np.concatenate([[v], v * fr, [0.0, 0.0, 0.0]])


def test_filter_candidates_on_floats_are_the_vectorised_ones():
    from usvlink.planner.safety import _candidates
    h0 = np.concatenate([RNG.uniform(-7, 7, 3000), [0.0, -0.0, math.pi, -math.pi, 1.0, 2.0]])
    h1 = h0 + np.concatenate([RNG.uniform(-0.2, 0.2, 3000), [0.0, 0.0, 0.0, 2 * math.pi, -0.0, 1e-17]])
    h1[::7] = h0[::7]                                   # no turn: turn back the positive way
    v = np.abs(RNG.normal(size=len(h0)))
    v[::5] = 0.0
    for a, b, s, turn in zip(h0.tolist(), h1.tolist(), v.tolist(), RNG.uniform(0.01, 0.5, len(h0)).tolist()):
        for got, want in zip(_candidates(a, b, s, turn), _candidates_vectorised(a, b, s, turn)):
            assert _same(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
    got_h, _ = _candidates(0.3, math.nan, 0.1, 0.1)
    want_h, _ = _candidates_vectorised(0.3, math.nan, 0.1, 0.1)
    assert _same(got_h, want_h)


def test_rect_rect_clearance_few_on_floats_is_the_vectorised_one():
    """Apart, touching (side by side, bow to bow, corner to side) and overlapping hulls, and no pairs at all."""
    n_overlap = n_apart = 0
    for trial in range(800):
        k = int(RNG.integers(0, 8))
        scale = (0.3, 1.0, 4.0, 50.0)[trial % 4]
        pa, pb = RNG.normal(size=(k, 2)) * scale, RNG.normal(size=(k, 2)) * scale
        ha, hb = RNG.uniform(-7, 7, k), RNG.uniform(-7, 7, k)
        if k and trial % 3 == 0:
            hb[0] = ha[0]
            pb[0] = pa[0] + (0.8 * np.array([-math.sin(ha[0]), math.cos(ha[0])]) if trial % 2 else [0.0, 0.8])
        if k > 1 and trial % 5 == 0:
            hb[1], pb[1] = ha[1] + math.pi / 2, pa[1] + [1.0, 0.0]
            pa[1], ha[1] = np.round(pa[1]), 0.0
        want = rect_rect_clearance(pa, ha, pb, hb, 1.0, 0.8)
        got = rect_rect_clearance_few(pa, ha, pb, hb, 1.0, 0.8)
        assert _same(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
        n_overlap += int((want < 0).sum())
        n_apart += int((want > 0).sum())
    assert n_overlap > 100 and n_apart > 500


def test_hull_repulsion_with_hull_gaps_on_floats_is_the_vectorised_one():
    params, _, _ = _fleet()
    st = safe.settings(params)
    pushed = 0
    for trial in range(300):
        n = int(RNG.integers(2, 8))
        pos = RNG.uniform(0, 2.0 + 0.8 * n, (n, 2))
        heads = RNG.uniform(-math.pi, math.pi, n)
        targets = pos + RNG.normal(size=(n, 2)) * 3.0
        args = (params, st, pos, heads, targets, Capsules(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0)),
                pos.copy(), heads.copy(), np.arange(n))
        got = safe.hull_repulsion(*args)
        old, safe.FEW_HULL_PAIRS = safe.FEW_HULL_PAIRS, -1
        try:
            want = safe.hull_repulsion(*args)
        finally:
            safe.FEW_HULL_PAIRS = old
        for g, w in zip(got, want):
            assert _same(g, w)
        pushed += bool(got[0].any())
    assert pushed > 100


def _path_samples_broadcast_first(p0, h0, h1, v, dt_s, n_turn, n_straight):
    """path_samples as first written: its operands broadcast to one shape up front (the reference)."""
    from usvlink.planner.safety import _path_grid
    p0, h0, v = np.asarray(p0, float), np.asarray(h0, float), np.asarray(v, float)
    dh = wrap_angle(np.asarray(h1, float) - h0)
    shape = np.broadcast_shapes(p0.shape[:-1], h0.shape, dh.shape, v.shape)
    p0 = np.broadcast_to(p0, shape + (2,))
    h0, dh, v = (np.broadcast_to(x, shape) for x in (h0, dh, v))
    turn, go = _path_grid(n_turn, n_straight)
    heads = h0[..., None] + dh[..., None] * turn
    h_end = h0 + dh
    step = (v * dt_s)[..., None] * planar_stack(np.cos(h_end), np.sin(h_end))
    return p0[..., None, :] + go[:, None] * step[..., None, :], heads


def test_path_samples_broadcasting_in_the_arithmetic_is_broadcasting_first():
    from usvlink.planner.safety import path_samples
    shapes = [((2,), (), (6,), (6,)), ((5, 2), (5,), (5,), (5,)), ((2,), (), (), ()), ((3, 2), (), (), ()),
              ((2,), (), (), (4,)), ((4, 1, 2), (3,), (3,), ()), ((2,), (4,), (), (2, 1)), ((1, 2), (1,), (7,), (7,))]
    for trial in range(200):
        sp, sh0, sh1, sv = shapes[trial % len(shapes)]
        p0 = RNG.normal(size=sp) * 5.0
        h0 = RNG.uniform(-7, 7, sh0)
        h1 = h0 + RNG.uniform(-0.2, 0.2, sh1) if trial % 2 else RNG.uniform(-7, 7, sh1)
        v = RNG.uniform(0, 1, sv) * (trial % 3 != 0)
        args = (p0, h0, h1, v, 0.1, int(RNG.integers(1, 5)), int(RNG.integers(1, 5)))
        for got, want in zip(path_samples(*args), _path_samples_broadcast_first(*args)):
            assert _same(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
            assert got.flags.writeable


def test_first_in_sight_is_the_first_true_of_line_of_sight():
    from usvlink.planner import stall
    found = missed = 0
    for trial in range(600):
        caps = _random_capsules(int(RNG.integers(0, 6)), trial % 2 == 0)
        k = int(RNG.integers(0, 14))
        spread = 40.0 if trial % 4 == 0 else 13.0
        targets = RNG.uniform(-spread, spread, (k, 2))
        p = RNG.uniform(-1, 13, 2)
        inflate = float(RNG.uniform(0.0, 1.0))
        seen = stall.line_of_sight(p, targets, caps, inflate)
        want = int(np.argmax(seen)) if seen.any() else None
        for pairs in (stall.SCALAR_PAIRS, 0, 1000):
            old, stall.SCALAR_PAIRS = stall.SCALAR_PAIRS, pairs
            try:
                assert stall.first_in_sight(p, targets, caps, inflate) == want
            finally:
                stall.SCALAR_PAIRS = old
        found += want is not None and want > 0
        missed += want is None and k > 0
    assert found > 50 and missed > 50, (found, missed)


def test_einsum_without_its_wrapper_is_np_einsum():
    """hull.einsum (np.einsum's C function) for the subscripts the planner takes: the same values and shapes."""
    from usvlink.hull import einsum
    w, u = RNG.normal(size=(5, 9, 2)), RNG.normal(size=(5, 2))
    w.flat[::7] = -0.0
    for sub, ops in (("nki,ni->nk", (w, u)), ("nki,nki->nk", (w, w)), ("...i,...i->...", (w, w[:1])),
                     ("...i,...i->...", (u[:, None, :], w))):
        got, want = einsum(sub, *ops), np.einsum(sub, *ops)
        assert _same(got, want) and np.array_equal(np.signbit(got), np.signbit(want))
