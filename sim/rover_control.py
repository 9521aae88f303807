"""ArduRover's low-level controllers: steering (turn rate, heading) and speed (throttle, stop).

Our own implementation of what libraries/APM_Control/AR_AttitudeControl.cpp, libraries/AC_PID and
Rover/mode.cpp (calc_throttle, stop_vehicle, calc_steering_to_heading) compute, at Rover's 50 Hz
loop: a heading error becomes a turn rate (ATC_STR_ANG_P, limited so the rate can be slowed to zero
in time at ATC_STR_ACC_MAX), the turn rate is accel-limited (ATC_STR_ACC_MAX), capped (ATC_STR_RAT_MAX)
and held under the lateral-acceleration limit (ATC_TURN_MAX_G at the forward speed, at least 1 m/s),
then a PID with feed-forward (ATC_STR_RAT_FF/P/I/IMAX, its error filtered at 10 Hz) gives the
steering output. A speed demand is accel-limited (ATC_ACCEL_MAX, ATC_DECEL_MAX), then throttle is
the cruise feed-forward (CRUISE_THROTTLE / CRUISE_SPEED) plus a PID (ATC_SPEED_P/I/IMAX); a zero
demand runs the stop controller (throttle 0 once the forward speed is within ATC_STOP_SPEED).
A controller not run for 200 ms starts again from the boat's measured state, as ArduRover's do.

Angles here are ENU (counter-clockwise positive); ArduRover's are clockwise, which changes no formula.
Outputs: steering and throttle in -1..+1 (ArduRover's steering_out and throttle_out / 100).
"""
from __future__ import annotations

import math

from usvlink.geo import wrap_pi

LOOP_DT_S = 0.02          # Rover's SCHED_LOOP_RATE 50 Hz: G_Dt
TIMEOUT_S = 0.2           # AR_ATTCONTROL_TIMEOUT_MS: a controller idle this long is reset on its next call
STEER_SPEED_MIN_MPS = 1.0  # AR_ATTCONTROL_STEER_SPEED_MIN: the lateral-acceleration limit's least speed
GRAVITY_MSS = 9.80665
STOPPED_HOLD_S = 0.3      # get_throttle_out_stop: stopped in the last 300 ms counts as stopped


class PID:
    """AC_PID as ArduRover's controllers use it: target unfiltered, error low-passed at ``filt_e_hz``,
    integrator frozen while ``limit`` unless it would shrink, clamped to ±imax, feed-forward on the target."""

    def __init__(self, p: float, i: float, imax: float, ff: float = 0.0, filt_e_hz: float = 10.0):
        self.p, self.i, self.imax, self.ff, self.filt_e_hz = p, i, imax, ff, filt_e_hz
        self.integrator = 0.0
        self.error = 0.0
        self.target = 0.0
        self._reset_filter = True

    def reset(self) -> None:
        self._reset_filter = True
        self.integrator = 0.0

    def update(self, target: float, measurement: float, dt: float, limit: bool) -> float:
        """P + I (no D: ArduRover's defaults have none) + FF."""
        if self._reset_filter:
            self._reset_filter = False
            self.error = target - measurement
        else:
            rc = 1.0 / (2 * math.pi * self.filt_e_hz) if self.filt_e_hz > 0 else 0.0
            alpha = dt / (dt + rc) if dt + rc > 0 else 1.0
            self.error += alpha * ((target - measurement) - self.error)
        self.target = target
        if self.i > 0 and dt > 0:
            shrinking = (self.integrator > 0 > self.error) or (self.integrator < 0 < self.error)
            if not limit or shrinking:
                self.integrator = max(-self.imax, min(self.imax, self.integrator + self.error * self.i * dt))
        else:
            self.integrator = 0.0
        return self.error * self.p + self.integrator + target * self.ff


class RoverControl:
    """The steering and speed controllers of one boat, reading its parameter table on every call
    (so PARAM_SET takes effect at once, as on Rover)."""

    def __init__(self, params):
        self.params = params
        p = params
        self.steer_pid = PID(p["ATC_STR_RAT_P"], p["ATC_STR_RAT_I"], p["ATC_STR_RAT_IMAX"], p["ATC_STR_RAT_FF"])
        self.speed_pid = PID(p["ATC_SPEED_P"], p["ATC_SPEED_I"], p["ATC_SPEED_IMAX"])
        self.desired_turn_rate = 0.0
        self.desired_speed = 0.0
        self._steer_last: float | None = None
        self._speed_last: float | None = None
        self._stop_last: float | None = None

    def _refresh_gains(self) -> None:
        p = self.params
        s, v = self.steer_pid, self.speed_pid
        s.p, s.i, s.imax, s.ff = p["ATC_STR_RAT_P"], p["ATC_STR_RAT_I"], p["ATC_STR_RAT_IMAX"], p["ATC_STR_RAT_FF"]
        v.p, v.i, v.imax = p["ATC_SPEED_P"], p["ATC_SPEED_I"], p["ATC_SPEED_IMAX"]

    # ------------------------------------------------------------ steering

    def turn_rate_from_heading(self, heading_rad: float, yaw_rad: float) -> float:
        """get_turn_rate_from_heading: P on the heading error, slowed so it can stop at the heading."""
        p = self.params
        err = wrap_pi(heading_rad - yaw_rad)
        rate = p["ATC_STR_ANG_P"] * err
        acc = math.radians(p["ATC_STR_DEC_MAX"] if p["ATC_STR_DEC_MAX"] > 0 else p["ATC_STR_ACC_MAX"])
        if acc > 0:
            lim = math.sqrt(2.0 * abs(err) * acc)
            rate = max(-lim, min(lim, rate))
        return rate

    def turn_rate_max(self, speed_mps: float) -> float:
        """The lateral-acceleration limit as a turn rate at this forward speed (never below 1 deg/s)."""
        lat = max(self.params["ATC_TURN_MAX_G"], 0.1) * GRAVITY_MSS
        return max(lat / max(abs(speed_mps), STEER_SPEED_MIN_MPS), math.radians(1.0))

    def steering_from_rate(self, desired_rate: float, yaw_rate: float, speed_mps: float, limited: bool,
                           now: float, dt: float) -> float:
        """get_steering_out_rate: steering output (-1..1 nominal) for a turn rate (rad/s)."""
        self._refresh_gains()
        p = self.params
        if self._steer_last is None or now - self._steer_last > TIMEOUT_S:
            self.steer_pid.reset()
            self.desired_turn_rate = yaw_rate
        self._steer_last = now
        acc = math.radians(p["ATC_STR_ACC_MAX"])
        if acc > 0:
            step = acc * dt
            desired_rate = max(self.desired_turn_rate - step, min(self.desired_turn_rate + step, desired_rate))
        rate = desired_rate
        rate_max = math.radians(p["ATC_STR_RAT_MAX"])
        if rate_max > 0:
            rate = max(-rate_max, min(rate_max, rate))
        g_max = self.turn_rate_max(speed_mps)
        rate = max(-g_max, min(g_max, rate))
        self.desired_turn_rate = rate
        return self.steer_pid.update(rate, yaw_rate, dt, limited)

    # ------------------------------------------------------------ speed

    def _speed_active(self, now: float) -> bool:
        return self._speed_last is not None and now - self._speed_last <= TIMEOUT_S

    def speed_accel_limited(self, desired: float, now: float, dt: float) -> float:
        """get_desired_speed_accel_limited (relative to the last desired speed, while active)."""
        p = self.params
        if not self._speed_active(now) or p["ATC_ACCEL_MAX"] <= 0:
            return desired
        if abs(desired) < abs(self.desired_speed) and p["ATC_DECEL_MAX"] > 0:
            step = p["ATC_DECEL_MAX"] * dt
        else:
            step = p["ATC_ACCEL_MAX"] * dt
        return max(self.desired_speed - step, min(self.desired_speed + step, desired))

    def throttle_for_speed(self, desired: float, speed_mps: float, limited: bool, now: float, dt: float) -> float:
        """get_throttle_out_speed: throttle (-1..1) for a forward speed (ATC_BRAKE on: reverse allowed)."""
        self._refresh_gains()
        p = self.params
        if not self._speed_active(now):
            self.speed_pid.reset()
            self.desired_speed = speed_mps
        self._speed_last = now
        self.desired_speed = self.speed_accel_limited(desired, now, dt)
        base = 0.0
        if p["CRUISE_SPEED"] > 0 and p["CRUISE_THROTTLE"] > 0:
            base = self.desired_speed * (p["CRUISE_THROTTLE"] * 0.01 / p["CRUISE_SPEED"])
        out = self.speed_pid.update(self.desired_speed, speed_mps, dt, limited) + base
        if not p["ATC_BRAKE"]:
            if self.desired_speed >= 0 and out <= 0 or self.desired_speed <= 0 and out >= 0:
                out = 0.0
        return out

    def throttle_to_stop(self, speed_mps: float, limited: bool, now: float, dt: float) -> tuple[float, bool]:
        """get_throttle_out_stop: (throttle, stopped)."""
        stopped = self._stop_last is not None and now - self._stop_last < STOPPED_HOLD_S
        limited_speed = self.speed_accel_limited(0.0, now, dt)
        if limited_speed == 0.0 and abs(speed_mps) <= abs(self.params["ATC_STOP_SPEED"]):
            stopped = True
        if stopped:
            self._stop_last = now
            self._speed_last = now
            self.speed_pid.reset()
            self.desired_speed = 0.0
            return 0.0, True
        self._stop_last = None
        return self.throttle_for_speed(limited_speed, speed_mps, limited, now, dt), False

    def throttle(self, target: float, speed_mps: float, limited: bool, now: float, dt: float) -> float:
        """Mode::calc_throttle: accel-limit the target; zero runs the stop controller."""
        target = self.speed_accel_limited(target, now, dt)
        if target == 0.0:
            return self.throttle_to_stop(speed_mps, limited, now, dt)[0]
        return self.throttle_for_speed(target, speed_mps, limited, now, dt)
