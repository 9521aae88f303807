"""Rudder steering, as ArduPilot's SITL ``motorboat`` computes it: one motor, one rudder.

libraries/SITL/SIM_Sailboat.cpp (get_turn_circle, get_yaw_rate): the rudder at a fraction s of its
35 deg throw gives a turning circle of diameter 1.8 m * sin(35 deg) / sin(s * 35 deg), and the boat
turns at its forward speed round that circle; at zero speed it does not turn at all.
libraries/AR_Motors/AP_MotorsUGV.cpp (output_regular): above MOT_SPD_SCA_BASE the autopilot scales
its steering output down by MOT_SPD_SCA_BASE / speed (so a steering output gives about the same
turn rate at any speed), reverses it when going astern, and below that speed freezes the steering
integrator (its limit flags are set). Servo 1 steers (SERVO1_FUNCTION 26), servo 3 is the throttle (70).
"""
from __future__ import annotations

import math

TURNING_CIRCLE_M = 1.8      # SIM_Sailboat turning_circle: the diameter at full rudder
RUDDER_MAX_DEG = 35.0       # SIM_Sailboat steering_angle_max
FLT_EPSILON = 1.1920929e-07  # ArduPilot's is_zero()


def turn_circle_m(steering: float) -> float:
    """Diameter of the circle at steering -1..1 (0: none, a straight line)."""
    if abs(steering) < FLT_EPSILON:
        return 0.0
    return TURNING_CIRCLE_M * math.sin(math.radians(RUDDER_MAX_DEG)) / math.sin(math.radians(steering * RUDDER_MAX_DEG))


def yaw_rate(steering: float, speed_mps: float) -> float:
    """Turn rate (rad/s, the sign of steering * speed) at this rudder and forward speed: none without way on."""
    if abs(steering) < FLT_EPSILON or abs(speed_mps) < FLT_EPSILON:
        return 0.0
    return 2.0 * speed_mps / turn_circle_m(steering)


class RudderDrive:
    """The motors library and the servos of a rudder boat: (steering, throttle) outputs -> what moves."""

    kind = "rudder"
    pivots = False

    def __init__(self, params):
        self.params = params
        self.steering = 0.0   # rudder, -1..1 of its throw (servo 1), positive to port (counter-clockwise)
        self.throttle = 0.0   # -1..1 (servo 3)

    def output(self, steering_out: float, throttle_out: float, speed_mps: float) -> bool:
        """Set rudder and throttle from the controllers' outputs; returns the steering limit flag."""
        base = self.params["MOT_SPD_SCA_BASE"]
        limited = False
        s = steering_out
        if base > 0 and abs(speed_mps) > base:
            s *= base / abs(speed_mps)
        else:
            limited = True  # regular steering at low speed: no integrator build-up
        if speed_mps < 0:
            s = -s
        limited |= abs(s) >= 1.0
        self.steering = max(-1.0, min(1.0, s))
        self.throttle = throttle_out
        return limited

    def off(self) -> None:
        self.steering = 0.0
        self.throttle = 0.0

    def yaw_rate(self, speed_mps: float) -> float:
        return yaw_rate(self.steering, speed_mps)

    def thrust_fraction(self) -> float:
        """Mean motor output -1..1 (servo PWM 1000..2000 about 1500)."""
        return self.throttle

    def servos_us(self) -> tuple[int, int]:
        """(servo 1, servo 3) PWM: rudder (above 1500 turns to starboard, clockwise) and throttle."""
        return int(round(1500 - 500 * self.steering)), int(round(1500 + 500 * self.throttle))
