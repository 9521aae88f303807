"""A surface vessel's motion and ArduRover-like steering: pure functions of state and dt.

The hull moves at its surge speed along its heading, plus the drift of the
water current and a fraction of the wind. Surge speed follows the demand
within acceleration and deceleration limits; the yaw rate follows its demand
through a first-order lag, under a turn-rate limit. Steering to a point and
loitering follow ArduRover's shape (heading to the point, slow down before
it, LOIT_RADIUS dead band with LOIT_SPEED_GAIN 0.5), not its code.
Local ENU metres; angles radians counter-clockwise from +x (east).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from usvlink.config import DriftConfig, MotionConfig
from usvlink.geo import wrap_pi

LOITER_SPEED_GAIN = 0.5  # ArduRover LOIT_SPEED_GAIN default: m/s per metre outside LOIT_RADIUS
MAX_STEP_S = 0.05        # integration step; longer intervals are integrated in substeps


@dataclass
class HullState:
    """The boat's true state in the local frame (mutable: one per boat, stepped in place)."""

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float = 0.0       # surge speed through the water (negative: reversing)
    yaw_rate_rps: float = 0.0    # counter-clockwise


@dataclass(frozen=True)
class Demand:
    """What the autopilot asks of the hull: a surge speed and either a heading or a turn rate."""

    speed_mps: float = 0.0
    heading_rad: float | None = None
    yaw_rate_rps: float | None = None


STOP = Demand()


def drift_velocity(drift: DriftConfig) -> tuple[float, float]:
    """(east, north) m/s the water and wind push every hull."""
    return (drift.current_east_mps + drift.windage * drift.wind_east_mps,
            drift.current_north_mps + drift.windage * drift.wind_north_mps)


def step(s: HullState, d: Demand, m: MotionConfig, drift_en: tuple[float, float], dt: float) -> None:
    """Advance ``s`` by ``dt`` seconds under demand ``d`` (in substeps of at most MAX_STEP_S)."""
    while dt > 1e-9:
        h = min(dt, MAX_STEP_S)
        _step(s, d, m, drift_en, h)
        dt -= h


def _step(s: HullState, d: Demand, m: MotionConfig, drift_en: tuple[float, float], dt: float) -> None:
    max_rate = math.radians(m.max_turn_rate_dps)
    if d.yaw_rate_rps is not None:
        rate_demand = d.yaw_rate_rps
    elif d.heading_rad is not None:
        rate_demand = m.heading_gain * wrap_pi(d.heading_rad - s.heading_rad)
    else:
        rate_demand = 0.0
    rate_demand = max(-max_rate, min(max_rate, rate_demand))
    s.yaw_rate_rps += (rate_demand - s.yaw_rate_rps) * (1.0 - math.exp(-dt / m.yaw_time_constant_s))
    s.yaw_rate_rps = max(-max_rate, min(max_rate, s.yaw_rate_rps))

    target = max(-m.max_speed_mps, min(m.max_speed_mps, d.speed_mps))
    dv = target - s.speed_mps
    speeding_up = abs(target) > abs(s.speed_mps) and target * s.speed_mps >= 0
    lim = (m.accel_mps2 if speeding_up else m.decel_mps2) * dt
    s.speed_mps += max(-lim, min(lim, dv))

    # integrate with the mid-step heading so a steady turn traces a circle
    mid = s.heading_rad + 0.5 * s.yaw_rate_rps * dt
    s.x_m += (s.speed_mps * math.cos(mid) + drift_en[0]) * dt
    s.y_m += (s.speed_mps * math.sin(mid) + drift_en[1]) * dt
    s.heading_rad = wrap_pi(s.heading_rad + s.yaw_rate_rps * dt)


def ground_velocity(s: HullState, drift_en: tuple[float, float]) -> tuple[float, float]:
    """(east, north) m/s over ground."""
    return (s.speed_mps * math.cos(s.heading_rad) + drift_en[0],
            s.speed_mps * math.sin(s.heading_rad) + drift_en[1])


def steer_to_point(x: float, y: float, heading: float, tx: float, ty: float,
                   cruise_mps: float, m: MotionConfig) -> Demand:
    """Head for (tx, ty) at cruise speed, slowing to stop on it and in sharp turns."""
    dx, dy = tx - x, ty - y
    dist = math.hypot(dx, dy)
    if dist < 1e-6:
        return STOP
    bearing = math.atan2(dy, dx)
    speed = min(cruise_mps, math.sqrt(2.0 * m.decel_mps2 * dist))
    speed *= max(0.2, math.cos(wrap_pi(bearing - heading)))
    return Demand(speed_mps=speed, heading_rad=bearing)


def loiter_demand(x: float, y: float, heading: float, cx: float, cy: float,
                  radius_m: float, max_speed_mps: float, m: MotionConfig) -> Demand:
    """ArduRover boat loiter: inside LOIT_RADIUS do nothing; outside, drive back, faster the further out."""
    dist = math.hypot(cx - x, cy - y)
    if dist <= radius_m:
        return STOP
    speed = min((dist - radius_m) * LOITER_SPEED_GAIN + 0.1, max_speed_mps)
    d = steer_to_point(x, y, heading, cx, cy, speed, m)
    return d
