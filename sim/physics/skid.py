"""Skid steering, as ArduPilot's SITL ``motorboat-skid`` computes it: two thrusters, no rudder.

libraries/SITL/SIM_Sailboat.cpp: the boat's "steering" is the difference of the two motors
(left - right, each -1..1, so up to ±2) and its thrust their mean. At exactly zero forward speed
(|speed| below FLT_EPSILON, as a boat at rest from power-up is) it pivots at steering * 5 pi deg/s;
at any other speed it turns as the rudder boat does with that steering, round the turning circle
at its forward speed (sim/physics/rudder.py): a drifting boat barely turns.
libraries/AR_Motors/AP_MotorsUGV.cpp (output_skid_steering): no speed scaling of the steering;
left = throttle + steering, right = throttle - steering, both within -1..1: when they do not fit,
throttle and steering are scaled back together (MOT_STR_THR_MIX 0.5, thrust symmetric).
Servo 1 is the left motor (SERVO1_FUNCTION 73), servo 3 the right (74).
"""
from __future__ import annotations

import math

from usvlink_sim.physics.rudder import FLT_EPSILON, yaw_rate as rudder_yaw_rate

PIVOT_RATE_DPS_PER_STEERING = 5.0 * math.pi  # SIM_Sailboat: rate = steering * M_PI * 5 (deg/s) at zero speed


def yaw_rate(steering: float, speed_mps: float) -> float:
    """Turn rate (rad/s) for motor difference ``steering`` (-2..2) at this forward speed."""
    if abs(steering) < FLT_EPSILON:
        return 0.0
    if abs(speed_mps) < FLT_EPSILON:
        return math.radians(steering * PIVOT_RATE_DPS_PER_STEERING)
    return rudder_yaw_rate(steering, speed_mps)


def mix(steering_out: float, throttle_out: float) -> tuple[float, float, bool]:
    """(left, right, steering limited) from steering and throttle in -1..1 (MOT_THST_ASYM 1, mix 0.5)."""
    limited = False
    s = steering_out
    if s > 1.0 or s < -1.0:  # steering range 1 with symmetric thrust
        s = max(-1.0, min(1.0, s))
        limited = True
    t = max(-1.0, min(1.0, throttle_out))
    saturation = max(t + abs(s), -(t - abs(s)))
    if saturation > 1.0:
        s /= saturation  # fair scaling of the steering at mix 0.5, then throttle gets what is left
        t = 1.0 - abs(s) if t >= 0 else abs(s) - 1.0
        limited = True
    return t + s, t - s, limited


class SkidDrive:
    """The motors library and servos of a two-thruster boat."""

    kind = "skid"
    pivots = True

    def __init__(self, params):
        self.params = params
        self.left = 0.0
        self.right = 0.0

    def output(self, steering_out: float, throttle_out: float, speed_mps: float) -> bool:
        # counter-clockwise (positive) steering: the right motor pushes harder than the left
        right, left, limited = mix(steering_out, throttle_out)
        self.left, self.right = left, right
        return limited

    def off(self) -> None:
        self.left = self.right = 0.0

    def yaw_rate(self, speed_mps: float) -> float:
        return yaw_rate(self.right - self.left, speed_mps)

    def thrust_fraction(self) -> float:
        return 0.5 * (self.left + self.right)

    def servos_us(self) -> tuple[int, int]:
        """(servo 1, servo 3) PWM: left and right motor."""
        return int(round(1500 + 500 * self.left)), int(round(1500 + 500 * self.right))
