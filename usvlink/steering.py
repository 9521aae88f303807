"""The heading to ask of a boat's autopilot so that it turns as the planner planned.

ArduRover steers to a target heading with a proportional controller
(AR_AttitudeControl::get_turn_rate_from_heading): it asks for a turn rate of
ATC_STR_ANG_P times the heading error, within ATC_STR_RAT_MAX and a rate it
can still stop from (ATC_STR_ACC_MAX). Told the planned heading, one control
period's turn (7.5 deg at 75 deg/s and 10 Hz) ahead of where the boat points,
it turns at ATC_STR_ANG_P x 7.5 deg/s: 15-19 deg/s, a fifth of what the
planner planned, and followers stand turning on the spot for many seconds.

So the target is led: under a P controller the error decays as exp(-P t), and
a target ``turn / (1 - exp(-P dt))`` ahead of the measured heading is turned
through by ``turn`` in one period dt. The target never passes the heading
the planner is turning towards (the boat is not told to overshoot it: near it
the autopilot converges at its own pace) and stays within MAX_LEAD_RAD of the
measured heading, because the autopilot takes any target the short way round.

The service leads the heading-only targets of boats the planner turns on the
spot, and a rudder boat's velocity targets under way (usvlink.tick.steer), by
the turn rate it really makes per radian of target error and at most 35 deg
ahead: led further, the followers' tracks weaved. A skid boat's velocity
targets under way are not led (16.5 deg of turning per metre against 7.1 in
one demo run each, led), where the autopilot's slower turn smooths them.
Everything here is in the local ENU frame (radians counter-clockwise from east).
"""
from __future__ import annotations

import math
from typing import Optional

from usvlink.geo import wrap_pi

MAX_LEAD_RAD = math.radians(90.0)


def lead_gain(heading_p_per_s: float, dt_s: float) -> float:
    """How much further than one period's planned turn to aim: 1 / (1 - exp(-P dt))."""
    return 1.0 / -math.expm1(-heading_p_per_s * dt_s)


def led_heading(measured_rad: float, planned_rad: float, wanted_rad: float,
                heading_p_per_s: Optional[float], dt_s: float, max_lead_rad: float = MAX_LEAD_RAD) -> float:
    """The target heading for a boat at ``measured_rad`` that the planner turns to ``planned_rad`` this
    period, on its way to ``wanted_rad``; ``heading_p_per_s`` is the boat's ATC_STR_ANG_P (None: no
    lead, the planned heading as it is); the target is at most ``max_lead_rad`` off the measured
    heading."""
    turn = wrap_pi(planned_rad - measured_rad)
    if heading_p_per_s is None or turn == 0.0 or abs(turn) >= MAX_LEAD_RAD:
        return planned_rad
    to_want = wrap_pi(wanted_rad - measured_rad)
    # how far the boat may be told to turn, the way the planner turns it: to the wanted heading (round
    # the long way when the planner keeps a turn that is under way), and never less than planned
    room = abs(to_want) if to_want * turn > 0 else (2.0 * math.pi - abs(to_want) if to_want != 0 else 0.0)
    lead = min(abs(turn) * lead_gain(heading_p_per_s, dt_s), room, max_lead_rad)
    if lead <= abs(turn):
        return planned_rad
    return wrap_pi(measured_rad + math.copysign(lead, turn))
