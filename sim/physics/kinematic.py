"""The kinematic boat: turns on the spot, holds any speed it is asked within accel limits.

The hull follows its speed demand within acceleration and deceleration limits
and its heading or turn-rate demand through a first-order yaw lag (sim/motion.py),
and the water current and a share of the wind push it (emulator.drift). It is
the boat the planner and service were built on, and the emulator's default;
it is not ArduPilot's SITL boat (see sim/physics/motorboat.py for that).
"""
from __future__ import annotations

import math

from usvlink.config import EmulatorConfig
from usvlink.geo import wrap_pi

from usvlink_sim.motion import STOP, Demand, HullState, drift_velocity, ground_velocity, loiter_demand, step, steer_to_point


class KinematicHull:
    """Today's emulated boat. ``demand`` None is motors off (disarmed, HOLD, MANUAL): it slows to a stop."""

    kind = "kinematic"
    rover_guided_wp = False  # a position target held to the point itself (see sim/vehicle.py _set_wp)

    def __init__(self, state: HullState, emu: EmulatorConfig, params):
        self.state = state
        self.motion = emu.motion
        self.drift_en = drift_velocity(emu.drift)

    def step(self, demand: Demand | None, dt: float) -> None:
        d = STOP if demand is None else demand
        if d.speed_mps != 0.0 and d.heading_rad is not None:
            # Rover's speed controller holds speed over ground (EKF velocity): the hull makes up for the drift
            h = self.state.heading_rad
            along = self.drift_en[0] * math.cos(h) + self.drift_en[1] * math.sin(h)
            d = Demand(d.speed_mps - along, heading_rad=d.heading_rad)
        step(self.state, d, self.motion, self.drift_en, dt)

    def ground_velocity(self) -> tuple[float, float]:
        return ground_velocity(self.state, self.drift_en)

    def stopping_distance_m(self) -> float:
        """Signed distance along the heading the boat needs to stop from its surge speed."""
        v = self.state.speed_mps
        return v * abs(v) / (2 * self.motion.decel_mps2)

    def throttle_pct(self, demand: Demand | None) -> int:
        if demand is None:
            return 0
        return int(min(100, abs(demand.speed_mps) / self.motion.max_speed_mps * 100))

    def roll_pitch(self) -> tuple[float, float]:
        return 0.0, 0.0

    def guided_entered(self) -> None:
        """Entering GUIDED: the kinematic boat keeps no navigation state."""

    def position_target(self, x: float, y: float, tx: float, ty: float) -> None:
        """A new GUIDED position target: nothing to set up."""

    def steer_to_point(self, x: float, y: float, tx: float, ty: float, cruise_mps: float) -> Demand:
        return steer_to_point(x, y, self.state.heading_rad, tx, ty, cruise_mps, self.motion)

    def loiter(self, x: float, y: float, cx: float, cy: float, radius_m: float, max_speed_mps: float) -> Demand:
        return loiter_demand(x, y, self.state.heading_rad, cx, cy, radius_m, max_speed_mps, self.motion)

    def heading_and_speed(self, heading_rad: float, speed_mps: float) -> Demand:
        # slow down while the bow swings round, as Rover's lateral-acceleration limit does
        err = wrap_pi(heading_rad - self.state.heading_rad)
        return Demand(speed_mps * max(0.2, math.cos(err)), heading_rad=heading_rad)
