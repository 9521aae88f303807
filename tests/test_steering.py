"""The heading asked of an autopilot is led so that its proportional heading controller turns the boat
as planned, never past the heading the planner turns to, never so far that it would turn the short way
round the other side."""
from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from usvlink_sim.motion import Demand, HullState, step
from usvlink.config import MotionConfig
from usvlink.geo import wrap_pi
from usvlink.steering import MAX_LEAD_RAD, lead_gain, led_heading

P, DT = 2.5, 0.1
STEP = math.radians(7.5)  # one period's turn at 75 deg/s and 10 Hz


def test_a_pure_p_controller_told_the_led_heading_turns_through_the_planned_turn_in_one_period():
    for turn in (STEP, -STEP, math.radians(2.0)):
        target = led_heading(0.3, 0.3 + turn, 0.3 + math.copysign(1.5, turn), P, DT)
        heading, h = 0.3, DT / 1000
        for _ in range(1000):  # d heading / dt = P (target - heading), integrated finely
            heading += P * wrap_pi(target - heading) * h
        assert math.isclose(heading, 0.3 + turn, rel_tol=0, abs_tol=1e-4)
        assert abs(wrap_pi(target - 0.3)) > 4.0 * abs(turn)


def test_the_lead_stops_at_the_wanted_heading_and_at_the_planned_one_without_a_gain():
    assert math.isclose(led_heading(0.0, STEP, 1.5 * STEP, P, DT), 1.5 * STEP)  # near what it turns to
    assert led_heading(0.0, STEP, STEP, P, DT) == STEP                      # it is there after this turn
    assert led_heading(0.0, STEP, 3.0, None, DT) == STEP                    # no lead configured
    assert led_heading(1.0, 1.0, 2.0, P, DT) == 1.0                         # no turn planned: none asked
    # the filter chose a turn away from the field's heading (wanted = planned): no lead past it
    assert led_heading(0.0, -STEP, -STEP, P, DT) == -STEP


def test_a_turn_kept_the_long_way_round_is_led_that_way():
    # wanted 100 deg to the right of the boat, but the planner keeps turning left (hysteresis)
    target = led_heading(0.0, STEP, math.radians(-100.0), P, DT)
    assert math.isclose(target, STEP * lead_gain(P, DT))


def test_across_the_wrap_at_pi():
    m = math.pi - 0.05
    target = led_heading(m, wrap_pi(m + STEP), wrap_pi(m + 1.0), P, DT)
    assert math.isclose(wrap_pi(target - m), STEP * lead_gain(P, DT), abs_tol=1e-12)
    assert -math.pi < target <= math.pi


@settings(max_examples=500, deadline=None)
@given(st.floats(-math.pi, math.pi), st.floats(-0.5, 0.5), st.floats(-math.pi, math.pi),
       st.floats(0.1, 10.0), st.sampled_from([0.02, 0.1, 0.5]))
def test_the_led_target_lies_between_the_planned_turn_and_the_limits(measured, turn, to_want, p, dt):
    planned, wanted = wrap_pi(measured + turn), wrap_pi(measured + to_want)
    target = led_heading(measured, planned, wanted, p, dt)
    lead = wrap_pi(target - measured)
    t = wrap_pi(planned - measured)
    if t == 0.0:
        assert target == planned
        return
    assert lead * t > 0                                    # the way the planner turns
    assert abs(lead) >= abs(t) - 1e-12                     # at least the planned turn
    assert abs(lead) <= max(MAX_LEAD_RAD, abs(t)) + 1e-12   # the autopilot takes it the short way round
    assert abs(lead) <= abs(t) * lead_gain(p, dt) + 1e-12
    w = wrap_pi(wanted - measured)
    if w * t > 0:                                          # never past the heading it turns to
        assert abs(lead) <= max(abs(w), abs(t)) + 1e-12


def test_an_emulated_boat_turning_on_the_spot_turns_much_faster_led():
    """The emulator's hull (yaw lag, turn-rate limit, ArduRover's P heading control): the planner turns it
    towards a heading 120 deg away by one step a period from where it points each period."""
    motion = MotionConfig(heading_gain=P)
    turned = {}
    for gain in (P, None):
        hull = HullState(0.0, 0.0, 0.0)
        for _ in range(20):  # 2 s
            planned = hull.heading_rad + STEP
            step(hull, Demand(0.0, led_heading(hull.heading_rad, planned, math.radians(120.0), gain, DT)),
                 motion, (0.0, 0.0), DT)
        turned[gain] = math.degrees(hull.heading_rad)
    assert turned[None] < 40.0                 # about P x 7.5 deg/s, less the yaw lag
    assert turned[P] > 2.5 * turned[None]      # near the hull's 60 deg/s
    assert turned[P] < 120.0 + 5.0             # and not past where it turns to by more than a little
