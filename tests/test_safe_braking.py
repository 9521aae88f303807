"""The safety filter with a braking deceleration: real boats cannot stop at once,
so a motion is admissible only if the boat can also brake to a stop from its new
speed, straight ahead, without contact (SafetyConfig.brake_decel_mps2)."""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings, strategies as st

from usvlink.hull import hull_obstacle_clearance, hull_hull_clearance
from usvlink.planner.safety import filter_motions

L, W, DT, HARD, DECEL = 1.0, 0.8, 0.1, 0.05, 1.0


def _filter(pos, head, new_head, speeds, centres, radii, brake, now=None):
    n = len(pos)
    return filter_motions(np.asarray(pos, float), np.asarray(head, float), np.asarray(new_head, float),
                          np.asarray(speeds, float), dt_s=DT, length_m=L, width_m=W,
                          obstacle_centres=np.asarray(centres, float).reshape(-1, 2),
                          obstacle_radii=np.asarray(radii, float), obstacle_velocities=np.zeros((len(radii), 2)),
                          hard_margin_m=HARD, max_turn_rad=np.radians(7.5), max_speeds=np.full(n, 2.0),
                          brake_decel_mps2=brake, current_speeds=None if now is None else np.asarray(now, float))


def _runout_clearance(p, h, v, centres, radii):
    """Smallest hull-obstacle clearance along the step and the braking run-out after it."""
    d = v * DT + v * v / (2 * DECEL)
    s = np.linspace(0.0, d, 200)
    pts = p[None, :] + s[:, None] * np.array([np.cos(h), np.sin(h)])[None, :]
    return hull_obstacle_clearance(pts, np.full(len(s), h), L, W, centres, radii).min()


def test_a_boat_heading_at_a_rock_slows_so_that_it_can_stop():
    # bow 0.69 m from the rock's edge, 1.5 m/s straight at it: braking takes 1.125 m at 1 m/s^2
    centres, radii = np.array([[4.19, 0.0]]), np.array([3.0])
    kinematic = _filter([[0, 0]], [0], [0], [1.5], centres, radii, brake=None, now=[1.5])
    assert kinematic.speeds[0] == 1.5          # the kinematic model stops at once: no reason to slow
    braking = _filter([[0, 0]], [0], [0], [1.5], centres, radii, brake=DECEL, now=[1.5])
    v = braking.speeds[0]
    assert braking.limited[0] and 0 < v < 1.5
    assert _runout_clearance(np.zeros(2), 0.0, v, centres, radii) >= HARD - 1e-6


def test_two_boats_head_on_keep_their_run_outs_apart():
    pos = [[0, 0], [3.2, 0]]
    out = _filter(pos, [0, np.pi], [0, np.pi], [1.5, 1.5], np.zeros((0, 2)), np.zeros(0), brake=DECEL,
                  now=[1.5, 1.5])
    stop = [v * DT + v * v / (2 * DECEL) for v in out.speeds]
    ends = np.array([[stop[0], 0.0], [3.2 - stop[1], 0.0]])
    gap = hull_hull_clearance(ends, np.array([0.0, np.pi]), L, W)[0, 1]
    assert gap >= HARD - 1e-6 and out.limited.any()


@settings(max_examples=60, deadline=None)
@given(gap=st.floats(0.1, 3.0), speed=st.floats(0.0, 2.0), bearing=st.floats(-0.6, 0.6),
       radius=st.floats(0.5, 4.0))
def test_the_chosen_motion_can_always_brake_clear_of_a_static_obstacle(gap, speed, bearing, radius):
    h = 0.0
    c = np.array([[(0.5 + gap + radius) * np.cos(bearing), (0.5 + gap + radius) * np.sin(bearing)]])
    r = np.array([radius])
    out = _filter([[0, 0]], [h], [h], [speed], c, r, brake=DECEL, now=[speed])
    now = hull_obstacle_clearance(np.zeros((1, 2)), np.zeros(1), L, W, c, r)[0, 0]
    got = _runout_clearance(np.zeros(2), float(out.headings[0]), float(out.speeds[0]), c, r)
    assert got >= min(HARD, now) - 1e-6
