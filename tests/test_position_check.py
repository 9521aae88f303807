"""The plausibility check of position reports (usvlink.position_check): jumps, their end, the
autopilot's own doubt; no process, no socket."""
from __future__ import annotations

import math

from usvlink.position_check import (EKF_GPS_GLITCHING, EKF_POS_HORIZ_ABS, CheckLimits, PositionCheck, Report,
                                    autopilot_doubt, implausible)

LIM = CheckLimits(max_speed_mps=5.0, max_accel_mps2=3.0, max_turn_rate_rad_s=math.radians(120), noise_m=1.5,
                  noise_mps=0.5, settle_s=10.0)


def straight(check, t0, t1, x0=0.0, y0=0.0, vx=2.0, vy=0.0, dt=0.1, offset=(0.0, 0.0)):
    """Reports of a boat on a straight run from (x0, y0) at time t0, ``offset`` added; the events."""
    events = []
    n = round((t1 - t0) / dt)
    for k in range(n + 1):
        t = t0 + k * dt
        text = check.report(Report(t, x0 + vx * (t - t0) + offset[0], y0 + vy * (t - t0) + offset[1], vx, vy))
        if text:
            events.append((round(t, 3), text))
    return events


def test_a_boat_within_its_limits_raises_nothing_at_the_control_rate_or_after_a_lost_stretch():
    c = PositionCheck(LIM)
    assert straight(c, 0.0, 20.0) == [] and not c.uncertain
    # five seconds of lost reports, braking from 2 m/s meanwhile (the acceleration allowance covers it)
    assert c.report(Report(25.0, 40.0 + 6.0, 0.0, 0.0, 0.0)) is None and not c.uncertain
    # a turn at 60 deg/s at 2 m/s, reported at 10 Hz
    c = PositionCheck(LIM)
    x = y = 0.0
    for k in range(60):
        a = math.radians(6 * k)
        x, y = x + 0.2 * math.cos(a), y + 0.2 * math.sin(a)
        assert c.report(Report(k * 0.1, x, y, 2 * math.cos(a), 2 * math.sin(a))) is None, k


def test_a_15_m_jump_is_named_with_its_size_the_vessel_uncertain_until_it_jumps_back():
    c = PositionCheck(LIM)
    straight(c, 0.0, 5.0)
    ev = straight(c, 5.1, 10.0, x0=10.2, offset=(0.0, 15.0))
    assert len(ev) == 1 and ev[0][0] == 5.1 and "jumped 15.0 m" in ev[0][1], ev
    assert c.uncertain and abs(c.jump_m - 15.0) < 1e-6
    places = c.places(20.0, 15.0, 10.0)
    assert [(round(x, 6), round(y, 6)) for x, y, _ in places] == [(20.0, 15.0), (20.0, 0.0)]  # both tracks
    ev = straight(c, 10.1, 12.0, x0=20.2)  # the glitch ends: back on the old track
    assert len(ev) == 1 and "back on its track" in ev[0][1] and "rejoins" in ev[0][1] and not c.uncertain


def test_a_jump_that_stays_is_taken_as_it_is_after_settle_s_and_a_second_jump_restarts_the_wait():
    c = PositionCheck(LIM)
    straight(c, 0.0, 2.0)
    ev = straight(c, 2.1, 6.0, x0=4.2, offset=(-20.0, 0.0))
    assert len(ev) == 1 and c.uncertain
    ev = straight(c, 6.1, 9.0, x0=12.2, offset=(-20.0, 30.0))  # jumps again (now 36 m from the old track)
    assert len(ev) == 1 and "jumped again 30.0 m" in ev[0][1] and round(c.jump_m, 1) == 36.1
    ev = straight(c, 9.1, 20.0, x0=18.2, offset=(-20.0, 30.0))
    assert len(ev) == 1 and ev[0][0] == 16.1 and "taken as it is" in ev[0][1] and not c.uncertain


def test_speed_acceleration_and_turn_rate_limits():
    a = Report(0.0, 0.0, 0.0, 2.0, 0.0)
    assert "speed" in implausible(a, Report(0.1, 0.2, 0.0, 9.0, 0.0), LIM)
    assert "velocity changed" in implausible(a, Report(0.1, 0.2, 0.0, 0.0, 1.5), LIM)
    # 90 degrees of course in 0.5 s (180 deg/s) at 2 m/s, the velocity change within the limits
    b = Report(0.5, 0.5, 0.5, 0.0, 2.0)
    assert implausible(a, b, CheckLimits(5.0, 10.0, math.radians(120), 1.5, 0.5, 10.0)).startswith("course turned")
    assert implausible(a, Report(0.1, 0.2, 0.0, 2.0, 0.0), LIM) is None
    assert implausible(a, Report(0.1, 0.2, 1.4, 2.0, 0.0), LIM) is None  # within the noise
    assert "from where its last report" in implausible(a, Report(0.1, 0.2, 1.7, 2.0, 0.0), LIM)


def test_a_clock_that_starts_again_is_no_jump():
    c = PositionCheck(LIM)
    straight(c, 100.0, 101.0)
    assert c.report(Report(2.0, 500.0, 500.0, 0.0, 0.0)) is None and not c.uncertain


def test_the_autopilots_doubt_makes_the_vessel_uncertain_and_grows_its_places():
    ok = EKF_POS_HORIZ_ABS
    assert autopilot_doubt(ok, 0.2, 3) is None
    assert autopilot_doubt(None, None, None) is None
    assert "GPS fix type 1" == autopilot_doubt(ok, 0.2, 1)
    assert "glitch" in autopilot_doubt(ok | EKF_GPS_GLITCHING, 0.2, 3)
    assert "no absolute position" in autopilot_doubt(0, 0.2, 3)
    assert "test ratio 1.50" in autopilot_doubt(ok, 1.5, 3)
    c = PositionCheck(LIM)
    straight(c, 0.0, 1.0)
    assert "doubts its position" in c.autopilot(1.0, "GPS fix type 1") and c.uncertain
    assert c.autopilot(2.0, "GPS fix type 1") is None
    (_, _, grow), = c.places(2.0, 0.0, 5.0)
    assert grow == LIM.noise_m + LIM.noise_mps * 4.0
    assert "trusts its position again: rejoins" in c.autopilot(6.0, None) and not c.uncertain
