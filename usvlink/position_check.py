"""Is a vessel where it says it is? A pure check of every position report against the one before.

Each report (vessel clock, local position, velocity) is held against the previous report and the
boat's physical limits (:class:`CheckLimits`: speed, acceleration, turn rate, with a noise
allowance). A report the limits cannot explain is a *jump*: the vessel is *uncertain* from then
on, with two places it may be: where it now says it is (the new track), or where it was going
before the jump (the old track: every later report minus the jump). It stays uncertain until the
reports come back onto the old track (a glitch that ended), or until they have been consistent
with the new track for ``settle_s`` (the vessel really is there). The autopilot's own doubt
(its EKF's flags and test ratios, a GPS fix lost) makes the vessel uncertain too, for as long as
it lasts.

No clock, no socket: the shell (usvlink/fleet_picture.py) feeds each report of a vessel we drive,
and each EKF_STATUS_REPORT / GPS_RAW_INT, and reads :attr:`PositionCheck.uncertain`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Optional

# EKF_STATUS_REPORT.flags (ESTIMATOR_STATUS_FLAGS): ArduPilot's NavEKF3 send_status_report
EKF_POS_HORIZ_ABS = 16
EKF_CONST_POS_MODE = 128
EKF_UNINITIALIZED = 1024
EKF_GPS_GLITCHING = 32768
GPS_FIX_3D = 3
EKF_TEST_RATIO_LIMIT = 1.0  # a normalised innovation test ratio over 1: the EKF rejects the measurement


@dataclass(frozen=True)
class CheckLimits:
    """What a report may differ from the one before (vessel seconds, metres)."""

    max_speed_mps: float
    max_accel_mps2: float
    max_turn_rate_rad_s: float
    noise_m: float       # position noise allowed on every report
    noise_mps: float     # velocity noise allowed on every report
    settle_s: float      # consistent this long after a jump: the vessel is where it now says


class Report(NamedTuple):
    t_s: float   # the vessel's clock (time_boot_ms)
    x_m: float   # local ENU
    y_m: float
    vx_mps: float
    vy_mps: float


def implausible(prev: Report, r: Report, lim: CheckLimits) -> Optional[str]:
    """Why ``r`` cannot follow ``prev`` within the limits; None when it can."""
    dt = r.t_s - prev.t_s
    speed = math.hypot(r.vx_mps, r.vy_mps)
    if speed > lim.max_speed_mps + lim.noise_mps:
        return f"speed {speed:.1f} m/s over {lim.max_speed_mps:g}"
    dv = math.hypot(r.vx_mps - prev.vx_mps, r.vy_mps - prev.vy_mps)
    if dv > lim.max_accel_mps2 * dt + lim.noise_mps:
        return f"velocity changed {dv:.1f} m/s in {dt:.2f} s"
    prev_speed = math.hypot(prev.vx_mps, prev.vy_mps)
    if min(speed, prev_speed) > 2 * lim.noise_mps:  # a course is only defined under way
        turned = abs(math.remainder(math.atan2(r.vy_mps, r.vx_mps) - math.atan2(prev.vy_mps, prev.vx_mps), math.tau))
        allowed = lim.max_turn_rate_rad_s * dt + math.atan2(lim.noise_mps, min(speed, prev_speed))
        if turned > allowed:
            return f"course turned {math.degrees(turned):.0f} deg in {dt:.2f} s"
    err = position_error(prev, r)
    if err > allowed_error_m(dt, lim):
        return f"{err:.1f} m from where its last report put it"
    return None


def predicted_xy(prev: Report, r: Report) -> tuple[float, float]:
    """Where ``prev`` puts the vessel at ``r``'s time: moved on at the mean of the two velocities."""
    dt = r.t_s - prev.t_s
    return (prev.x_m + 0.5 * (prev.vx_mps + r.vx_mps) * dt, prev.y_m + 0.5 * (prev.vy_mps + r.vy_mps) * dt)


def position_error(prev: Report, r: Report) -> float:
    px, py = predicted_xy(prev, r)
    return math.hypot(r.x_m - px, r.y_m - py)


def allowed_error_m(dt: float, lim: CheckLimits) -> float:
    """Noise, plus what an acceleration within the limits adds to the mean-velocity prediction."""
    return lim.noise_m + 0.5 * lim.max_accel_mps2 * dt * dt


def autopilot_doubt(ekf_flags: Optional[int], ekf_pos_ratio: Optional[float], gps_fix_type: Optional[int]) -> Optional[str]:
    """The autopilot's own doubt about its horizontal position, as a reason; None when it has none
    (or says nothing: a message never received is no doubt)."""
    if gps_fix_type is not None and gps_fix_type < GPS_FIX_3D:
        return f"GPS fix type {gps_fix_type}"
    if ekf_flags is not None:
        if ekf_flags & EKF_UNINITIALIZED:
            return "EKF uninitialised"
        if ekf_flags & EKF_GPS_GLITCHING:
            return "EKF reports a GPS glitch"
        if not ekf_flags & EKF_POS_HORIZ_ABS or ekf_flags & EKF_CONST_POS_MODE:
            return "EKF has no absolute position"
    if ekf_pos_ratio is not None and ekf_pos_ratio > EKF_TEST_RATIO_LIMIT:
        return f"EKF position test ratio {ekf_pos_ratio:.2f}"
    return None


class PositionCheck:
    """One vessel's reports, in order; see the module docstring."""

    __slots__ = ("lim", "last", "offset", "consistent_since_s", "doubt", "doubt_since_s")

    def __init__(self, lim: CheckLimits):
        self.lim = lim
        self.last: Optional[Report] = None
        self.offset: Optional[tuple[float, float]] = None  # uncertain: the new track minus the old
        self.consistent_since_s = 0.0
        self.doubt: Optional[str] = None
        self.doubt_since_s = 0.0

    @property
    def uncertain(self) -> bool:
        return self.offset is not None or self.doubt is not None

    @property
    def jump_m(self) -> float:
        return 0.0 if self.offset is None else math.hypot(*self.offset)

    def report(self, r: Report) -> Optional[str]:
        """The next position report; an event text when the vessel's certainty changes."""
        prev, self.last = self.last, r
        if prev is None or r.t_s < prev.t_s:  # the first, or the vessel's clock started again (a reboot)
            self.offset = None
            return None
        if r.t_s == prev.t_s:
            return None
        why = implausible(prev, r, self.lim)
        if self.offset is None:
            if why is None:
                return None
            return self._jumped(prev, r, why, "")
        ox, oy = self.offset
        back = prev._replace(x_m=prev.x_m - ox, y_m=prev.y_m - oy)
        if position_error(back, r) <= allowed_error_m(r.t_s - prev.t_s, self.lim):
            size, self.offset = self.jump_m, None
            return f"position back on its track ({size:.1f} m jump over): consistent again" + self._tail()
        if why is not None:
            return self._jumped(prev, r, why, " again")
        if r.t_s - self.consistent_since_s >= self.lim.settle_s:
            size, self.offset = self.jump_m, None
            return (f"position consistent for {self.lim.settle_s:g} s after a {size:.1f} m jump: "
                    f"taken as it is" + self._tail())
        return None

    def _jumped(self, prev: Report, r: Report, why: str, again: str) -> str:
        px, py = predicted_xy(prev, r)
        dx, dy = r.x_m - px, r.y_m - py
        ox, oy = self.offset if self.offset is not None else (0.0, 0.0)
        self.offset = (ox + dx, oy + dy)
        self.consistent_since_s = r.t_s
        return (f"position jumped{again} {math.hypot(dx, dy):.1f} m ({why}): uncertain, held, an obstacle "
                f"at both places until its reports are consistent")

    def autopilot(self, t_s: float, doubt: Optional[str]) -> Optional[str]:
        """The autopilot's doubt as of ``t_s`` (usvlink.position_check.autopilot_doubt); an event text
        when it starts or ends."""
        was, self.doubt = self.doubt, doubt
        if doubt is not None and was is None:
            self.doubt_since_s = t_s
            return f"the autopilot doubts its position ({doubt}): uncertain, held"
        if doubt is None and was is not None:
            return "the autopilot trusts its position again" + self._tail()
        return None

    def _tail(self) -> str:
        return ": rejoins" if not self.uncertain else ""

    def places(self, x_m: float, y_m: float, t_s: float) -> list[tuple[float, float, float]]:
        """Where an uncertain vessel may be, given where it now says it is: (x, y, extra radius) for
        each place; the new track and, after a jump, the old one. The autopilot's doubt grows the
        radius by the velocity noise for as long as it lasts (its dead reckoning drifts)."""
        grow = self.lim.noise_m
        if self.doubt is not None:
            grow += self.lim.noise_mps * max(0.0, t_s - self.doubt_since_s)
        out = [(x_m, y_m, grow)]
        if self.offset is not None:
            out.append((x_m - self.offset[0], y_m - self.offset[1], grow))
        return out
