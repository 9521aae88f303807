"""The safety filter's quick acceptance (whole swept segments far apart) decides exactly as the full,
sampled check does, with and without braking run-outs and moving obstacles."""
from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from usvlink.hull import hull_hull_clearance, hull_obstacle_clearance
from usvlink.planner import safety
from usvlink.planner.safety import filter_motions

L, W, DT, HARD, SOFT = 1.0, 0.8, 0.1, 0.05, 0.3
TURN = math.radians(7.5)
VMAX = 2.0


def _run(state, quick: bool):
    p0, h0, h1, v, v_now, centres, radii, vel, brake, order, committed = state
    return filter_motions(p0, h0, h1, v, dt_s=DT, length_m=L, width_m=W, obstacle_centres=centres,
                          obstacle_radii=radii, obstacle_velocities=vel, hard_margin_m=HARD, soft_margin_m=SOFT,
                          max_turn_rad=TURN, max_speeds=np.full(len(p0), VMAX), brake_decel_mps2=brake,
                          current_speeds=v_now, order=order, committed=committed,
                          obstacle_growth_m=np.linalg.norm(vel, axis=1) * 2.0, quick_accept=quick)


@st.composite
def scattered_states(draw):
    """2-6 boats and 0-5 circles scattered over 14 m x 14 m (distances around the quick threshold),
    proposals within the limits, some obstacles moving, with or without braking."""
    n = draw(st.integers(2, 6))
    m = draw(st.integers(0, 5))
    coord = st.floats(0.0, 14.0, allow_nan=False)
    ang = st.floats(-math.pi, math.pi, allow_nan=False)
    p0 = np.array([[draw(coord), draw(coord)] for _ in range(n)])
    h0 = np.array([draw(ang) for _ in range(n)])
    h1 = h0 + np.array([draw(st.floats(-TURN, TURN)) for _ in range(n)])
    v = np.array([draw(st.floats(0.0, VMAX)) for _ in range(n)])
    v_now = np.array([draw(st.floats(0.0, VMAX)) for _ in range(n)])
    centres = np.array([[draw(coord), draw(coord)] for _ in range(m)]).reshape(-1, 2)
    radii = np.array([draw(st.floats(0.3, 3.0)) for _ in range(m)])
    sp = st.floats(-1.0, 1.0, allow_nan=False)
    vel = np.array([[draw(sp), draw(sp)] if draw(st.booleans()) else [0.0, 0.0] for _ in range(m)]).reshape(-1, 2)
    brake = draw(st.sampled_from([None, 1.0, 0.5]))
    split = draw(st.integers(0, 1))                  # 1: row 0 committed by an earlier call, as the planner does
    order = np.arange(split, n)
    committed = np.array([0]) if split else None
    return p0, h0, h1, v, v_now, centres, radii, vel, brake, order, committed


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(scattered_states())
def test_quick_acceptance_decides_as_the_full_check(state):
    p0, h0, _, _, _, centres, radii = state[:7]
    assume(hull_hull_clearance(p0, h0, L, W).min() > 0)
    if len(radii):
        assume(hull_obstacle_clearance(p0, h0, L, W, centres, radii).min() > 0)
    quick, full = _run(state, True), _run(state, False)
    for field in ("headings", "speeds", "limited", "unsafe"):
        assert np.array_equal(getattr(quick, field), getattr(full, field)), field
    assert np.all(quick.min_bound_m <= full.min_bound_m + 1e-9)   # a lower bound either way, never better


def test_a_boat_near_but_clear_is_accepted_without_the_sampled_check(monkeypatch):
    # a boat 2 m beside a rock, heading past it: near for the broad phase (its run-out could reach),
    # clear along its whole sweep
    calls = []
    real = safety._segment_bound
    monkeypatch.setattr(safety, "_segment_bound", lambda *a: calls.append(1) or real(*a))
    state = (np.array([[0.0, 0.0]]), np.array([0.0]), np.array([0.0]), np.array([1.5]), np.array([1.5]),
             np.array([[2.0, 3.0]]), np.array([0.5]), np.zeros((1, 2)), 1.0, np.arange(1), None)
    quick = _run(state, True)
    assert not calls and not quick.limited[0] and quick.speeds[0] == 1.5
    full = _run(state, False)
    assert calls and np.array_equal(quick.speeds, full.speeds)
