"""The safety filter's guarantee: one step never produces a contact, at any time within the step."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from usvlink.hull import hull_hull_clearance, hull_obstacle_clearance, rect_circle_clearance, rect_rect_clearance
from usvlink.planner.paper import wrap_angle
from usvlink.planner.safety import filter_motions, path_samples, sample_counts

L, W = 1.0, 0.8
DT = 1.0
TURN = math.radians(15.0)
HARD = 0.05


def _dense_poses(p0, h0, h1, v, n_turn, n_straight, taus):
    """Poses at the filter's own time parametrisation (turn first, then straight), at many tau."""
    split = n_turn / (n_turn + n_straight)
    turn = np.clip(taus / split, 0, 1)
    go = np.clip((taus - split) / (1 - split), 0, 1)
    dh = wrap_angle(h1 - h0)
    heads = h0[:, None] + dh[:, None] * turn[None, :]
    end = h0 + dh
    step = (v * DT)[:, None] * np.stack([np.cos(end), np.sin(end)], axis=-1)
    pos = p0[:, None, :] + go[None, :, None] * step[:, None, :]
    return pos, heads


def _check_no_contact(p0, h0, res, centres, radii, vel, vmax):
    """Every pair's clearance stays >= min(hard margin, its clearance now), densely over the step.
    Returns the worst (clearance - required) seen."""
    n_turn, n_straight = sample_counts(TURN, float(np.max(vmax)) * DT, L, W)
    taus = np.linspace(0, 1, 301)
    pos, heads = _dense_poses(p0, h0, res.headings, res.speeds, n_turn, n_straight, taus)   # (N, T, 2), (N, T)
    c0_obs = hull_obstacle_clearance(p0, h0, L, W, centres, radii)
    c0_boat = hull_hull_clearance(p0, h0, L, W)
    obs = centres[None, :, :] + taus[:, None, None] * DT * vel[None, :, :]                   # (T, M, 2)
    c = rect_circle_clearance(pos[:, :, None, :], heads[:, :, None], L, W, obs[None], radii[None, None, :])
    worst = float((c - np.minimum(HARD, c0_obs)[:, None, :]).min())
    cb = rect_rect_clearance(pos[:, None, :, :], heads[:, None, :], pos[None, :, :, :], heads[None, :, :], L, W)
    n = len(p0)
    off = ~np.eye(n, dtype=bool)
    worst = min(worst, float((cb - np.minimum(HARD, c0_boat)[:, :, None])[off].min()))
    return worst


def _filter(p0, h0, h1, v, centres, radii, vel, vmax):
    return filter_motions(p0, h0, h1, v, dt_s=DT, length_m=L, width_m=W, obstacle_centres=centres,
                          obstacle_radii=radii, obstacle_velocities=vel, hard_margin_m=HARD,
                          max_turn_rad=TURN, max_speeds=vmax)


@st.composite
def crowded_states(draw, moving=False):
    """2-5 boats and 1-4 circles, each placed a few cm to a few dm from one already placed,
    no contact now; proposals within the limits."""
    n = draw(st.integers(2, 5))
    m = draw(st.integers(1, 4))
    gap = st.floats(0.0, 0.4, allow_nan=False)
    bearing = st.floats(-math.pi, math.pi, allow_nan=False)
    p0 = [np.zeros(2)]
    for _ in range(n - 1):
        base = p0[draw(st.integers(0, len(p0) - 1))]
        d = draw(st.floats(W, 2 * math.hypot(L / 2, W / 2))) + draw(gap)
        b = draw(bearing)
        p0.append(base + d * np.array([math.cos(b), math.sin(b)]))
    p0 = np.array(p0)
    h0 = np.array([draw(bearing) for _ in range(n)])
    radii = np.array([draw(st.floats(0.2, 2.0)) for _ in range(m)])
    centres = []
    for j in range(m):
        base = p0[draw(st.integers(0, n - 1))]
        d = radii[j] + draw(st.floats(W / 2, math.hypot(L / 2, W / 2))) + draw(gap)
        b = draw(bearing)
        centres.append(base + d * np.array([math.cos(b), math.sin(b)]))
    centres = np.array(centres)
    if moving:
        sp = st.floats(-0.15, 0.15, allow_nan=False)
        vel = np.array([[draw(sp), draw(sp)] for _ in range(m)])
    else:
        vel = np.zeros((m, 2))
    vmax = np.array([draw(st.sampled_from([0.1, 0.2]))] * n)
    h1 = h0 + np.array([draw(st.floats(-TURN, TURN)) for _ in range(n)])
    v = np.array([draw(st.floats(0.0, 1.0)) for _ in range(n)]) * vmax
    return p0, h0, h1, v, centres, radii, vel, vmax


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(crowded_states())
def test_one_step_never_produces_a_contact(state):
    p0, h0, h1, v, centres, radii, vel, vmax = state
    assume(hull_obstacle_clearance(p0, h0, L, W, centres, radii).min() > 0)
    assume(hull_hull_clearance(p0, h0, L, W).min() > 0)
    res = _filter(p0, h0, h1, v, centres, radii, vel, vmax)
    assert not res.unsafe.any()          # static obstacles: an admissible motion always exists
    # limits are kept: speed within [0, vmax], turn within the limit
    assert np.all(res.speeds >= 0) and np.all(res.speeds <= vmax + 1e-12)
    assert np.all(np.abs(wrap_angle(res.headings - h0)) <= TURN + 1e-9)
    assert _check_no_contact(p0, h0, res, centres, radii, vel, vmax) >= -1e-9


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(crowded_states(moving=True))
def test_moving_obstacles_no_contact_unless_flagged(state):
    p0, h0, h1, v, centres, radii, vel, vmax = state
    assume(hull_obstacle_clearance(p0, h0, L, W, centres, radii).min() > 0)
    assume(hull_hull_clearance(p0, h0, L, W).min() > 0)
    res = _filter(p0, h0, h1, v, centres, radii, vel, vmax)
    if not res.unsafe.any():
        assert _check_no_contact(p0, h0, res, centres, radii, vel, vmax) >= -1e-9


def test_free_boat_is_left_alone():
    p0 = np.array([[0.0, 0.0], [10.0, 0.0]])
    h0 = np.zeros(2)
    res = _filter(p0, h0, h0 + 0.1, np.array([0.2, 0.2]), np.array([[0.0, 20.0]]), np.array([1.0]),
                  np.zeros((1, 2)), np.array([0.2, 0.2]))
    assert not res.limited.any()
    np.testing.assert_allclose(res.speeds, 0.2)
    np.testing.assert_allclose(res.headings, 0.1)


def test_boat_heading_into_a_wall_slows_then_stops():
    # bow 0.34 m from the circle's edge: the circle round the hull (radius 0.64) is 0.2 m from it, so
    # 0.2 m/s would leave it 0.0 m away (< hard margin); half speed leaves 0.1 m: fine
    centre = np.array([[0.5 + 0.34 + 1.0, 0.0]])
    res = _filter(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.array([0.2]), centre, np.array([1.0]),
                  np.zeros((1, 2)), np.array([0.2]))
    assert res.limited[0]
    assert 0 < res.speeds[0] < 0.2
    end = np.array([[res.speeds[0], 0.0]])
    assert hull_obstacle_clearance(end, res.headings, L, W, centre, np.array([1.0]))[0, 0] >= HARD - 1e-9
    # bow 0.2 m from the edge (circle 0.06 m): any forward motion breaks the margin -> stop
    centre = np.array([[0.5 + 0.2 + 1.0, 0.0]])
    res = _filter(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.array([0.2]), centre, np.array([1.0]),
                  np.zeros((1, 2)), np.array([0.2]))
    assert res.speeds[0] == 0.0


def test_turn_into_a_neighbour_is_refused():
    # two boats side by side 0.1 m apart; turning 15 deg towards the other would swing the bow into it
    p0 = np.array([[0.0, 0.0], [0.0, 0.9]])
    h0 = np.zeros(2)
    h1 = np.array([TURN, 0.0])
    res = _filter(p0, h0, h1, np.zeros(2), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)), np.array([0.2, 0.2]))
    assert res.limited[0]
    c = rect_rect_clearance(p0[0], res.headings[0], p0[1], res.headings[1], L, W)
    assert c >= HARD - 1e-9


def test_later_boat_yields_to_the_committed_motion_of_an_earlier_one():
    # head-on, 0.3 m bow to bow, both at 0.2 m/s: the first in order keeps its motion, the other yields
    p0 = np.array([[0.0, 0.0], [1.3, 0.0]])
    h0 = np.array([0.0, math.pi])
    res = _filter(p0, h0, h0, np.array([0.2, 0.2]), np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)),
                  np.array([0.2, 0.2]))
    end = p0 + res.speeds[:, None] * np.stack([np.cos(res.headings), np.sin(res.headings)], -1)
    assert rect_rect_clearance(end[0], res.headings[0], end[1], res.headings[1], L, W) >= HARD - 1e-9
    assert res.speeds[0] == pytest.approx(0.2)       # first in order keeps its proposal
    assert res.limited[1]


def test_a_motion_committed_by_an_earlier_call_is_kept_and_yielded_to():
    # the planner filters the leader first, then the followers against the leader's committed motion:
    # the second call must neither re-filter the leader nor check the follower against a leader at rest
    p0 = np.array([[0.0, 0.0], [1.3, 0.0]])
    h0 = np.array([0.0, math.pi])
    v = np.array([0.2, 0.2])
    none = (np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2)))
    kw = dict(dt_s=DT, length_m=L, width_m=W, obstacle_centres=none[0], obstacle_radii=none[1],
              obstacle_velocities=none[2], hard_margin_m=HARD, max_turn_rad=TURN, max_speeds=v)
    alone = filter_motions(p0, h0, h0, np.array([0.0, 0.2]), order=np.array([1]), **kw)
    assert not alone.limited[1]                          # against a leader at rest 0.2 m/s is fine
    res = filter_motions(p0, h0, h0, v, order=np.array([1]), committed=np.array([0]), **kw)
    assert res.speeds[0] == 0.2 and not res.limited[0]  # committed: taken as it is
    assert res.limited[1] and res.speeds[1] < 0.2
    end = p0 + res.speeds[:, None] * np.stack([np.cos(res.headings), np.sin(res.headings)], -1)
    assert rect_rect_clearance(end[0], res.headings[0], end[1], res.headings[1], L, W) >= HARD - 1e-9


def test_evasion_from_a_moving_obstacle():
    # a circle coming at a stopped boat from astern at 0.15 m/s; standing still is not enough
    centre = np.array([[-0.5 - 0.1 - 1.0, 0.0]])
    vel = np.array([[0.15, 0.0]])
    res = _filter(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros(1), centre, np.array([1.0]), vel,
                  np.array([0.2]))
    assert res.limited[0] and res.speeds[0] > 0      # it runs rather than waits to be hit
    end = np.array([[res.speeds[0] * math.cos(res.headings[0]), res.speeds[0] * math.sin(res.headings[0])]])
    assert rect_circle_clearance(end[0], res.headings[0], L, W, centre[0] + vel[0], 1.0) > 0


def test_path_samples_turn_then_straight():
    pos, heads = path_samples(np.zeros(2), 0.0, 0.2, 0.1, 1.0, 2, 2)
    assert pos.shape == (5, 2) and heads.shape == (5,)
    np.testing.assert_allclose(heads, [0, 0.1, 0.2, 0.2, 0.2])
    np.testing.assert_allclose(pos[:3], 0)
    np.testing.assert_allclose(pos[-1], [0.1 * math.cos(0.2), 0.1 * math.sin(0.2)])
