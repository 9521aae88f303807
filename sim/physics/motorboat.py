"""ArduPilot's SITL motor boat: SIM_Sailboat's hull under ArduRover's controllers.

The hull (libraries/SITL/SIM_Sailboat.cpp and SIM_MotorBoat.h, our own code from what they compute):
a 2 kg boat whose motors push with 0.1 N per microsecond of servo PWM off 1500 (±50 N) against a
hull drag of 0.5 * speed^2 N along its axis, so full throttle gives 10 m/s and the thrust to hold
a speed v is v^2 % of full; nothing damps its sideways motion, and a boat at zero throttle coasts
on and on (from 0.1 m/s it still moves 5 m in the next 100 s). Its turn rate comes from its
steering kind (rudder.py, skid.py), the velocity turning with the hull. ``weather: stock``
(motorboat.parm: SIM_WIND_SPD 3 from SIM_WIND_DIR 180, SIM_WAVE_ENABLE 1): SITL's motor boat has
no sail (sail_area 0), so the wind does not push it; the waves (SIM_WAVE_AMP 0.5 m, LENGTH 10 m,
SPEED 0.5 m/s, DIR 0) roll and pitch it (update_wave), and that is all they do. A tide
(SIM_TIDE_SPEED) would carry it while armed; motorboat.parm's "SIM_TIDE_0.5" line sets none.

The autopilot (sim/rover_control.py) runs at Rover's 50 Hz: a heading or turn-rate demand through the
steering controllers, a speed demand through the speed controller or, at zero, the stop controller;
the throttle slews at MOT_SLEWRATE % per second; the steering output goes to the drive (rudder.py:
speed-scaled rudder; skid.py: the motor mixer). Navigation follows Rover's modes: LOITER
(mode_loiter.cpp: within LOIT_RADIUS slow to a stop holding the heading; outside, back at
LOIT_SPEED_GAIN per metre, astern if the point is behind, LOIT_TYPE 0) and a position target
(approximating AR_WPNav's position controller: head for the point, speed from the stopping
target shaped within ATC_ACCEL_MAX, at least the least turning speed; a skid boat pivots first if
a target comes more than WP_PIVOT_ANGLE off its bow, and a pivot stays on until within 5 deg).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from usvlink.geo import wrap_pi

from usvlink_sim.motion import STOP, Demand, HullState
from usvlink_sim.physics.rudder import RudderDrive
from usvlink_sim.physics.skid import SkidDrive
from usvlink_sim.rover_control import LOOP_DT_S, RoverControl

MASS_KG = 2.0
THRUST_N_PER_US = 0.1      # SIM_Sailboat: throttle_force = (pwm - 1500) * 0.1
HULL_DRAG_N_S2_M2 = 0.5    # hull_drag = speed^2 * 0.5
WAVE_ANGLE_GAIN = 1.0      # SIM_Sailboat WAVE_ANGLE_GAIN: roll/pitch follow the wave slope at 1/s
PIVOT_ACCURACY_DEG = 5.0   # AR_PIVOT_ANGLE_ACCURACY: a pivot ends within this of the bearing
POS_P = 0.2                # AR_PosControl PSC_POS_P: target speed per metre behind the target
SHAPE_P = 0.3              # the position target's approach, 1/s: fitted to tests/data/sitl/*_position*


@dataclass(frozen=True)
class Weather:
    """SITL's SIM_WAVE_* and SIM_TIDE_*: what of SITL's weather acts on a motor boat (its SIM_WIND_* does not)."""

    waves: bool = False
    wave_amp_m: float = 0.5
    wave_length_m: float = 10.0
    wave_speed_mps: float = 0.5
    wave_dir_deg: float = 0.0
    tide_speed_mps: float = 0.0
    tide_dir_deg: float = 0.0


CALM = Weather()
STOCK = Weather(waves=True)  # motorboat.parm: SIM_WIND_SPD 3 (no force on a motor boat), SIM_WAVE_ENABLE 1
WEATHER = {"calm": CALM, "stock": STOCK}


def sqrt_controller(error: float, p: float, accel: float) -> float:
    """AP_Math's sqrt_controller: P * error near the target, the speed that can still stop at ``accel``
    beyond accel / p^2."""
    linear = accel / (p * p)
    if error > linear:
        return math.sqrt(2.0 * accel * (error - linear / 2.0))
    return p * error


class MotorBoatHull:
    """The SITL motor boat, steered by ``drive`` (rudder or skid) under Rover's controllers."""

    rover_guided_wp = True  # GUIDED position targets as Rover: each one re-navigates; reached, it loiters

    def __init__(self, state: HullState, kind: str, params, weather: Weather = CALM, armed=lambda: True):
        self.state = state
        self.kind = kind
        self.params = params
        self.weather = weather
        self.armed = armed  # SITL's waves and tide act only while the autopilot is armed
        self.drive = RudderDrive(params) if kind == "rudder" else SkidDrive(params)
        self.control = RoverControl(params)
        self.ve = self.vn = 0.0          # velocity through the water, east / north
        self.roll = self.pitch = 0.0
        self.wave_phase = 0.0
        self.t = 0.0
        self._tick_due = 0.0             # the next 50 Hz controller tick
        self._throttle = 0.0             # after the slew limit, -1..1
        self._steer_limited = False
        self._throttle_limited = False
        self._loiter_yaw: float | None = None
        self._loiter_last = -1.0
        self._pivoting = False
        self._nav: dict = {}  # the position controller's shaped target (steer_to_point)

    # ------------------------------------------------------------ the model interface

    def step(self, demand: Demand | None, dt: float) -> None:
        while dt > 1e-9:
            if self.t >= self._tick_due - 1e-9:
                self._autopilot_tick(demand)
                self._tick_due = self.t + LOOP_DT_S
            h = min(dt, max(self._tick_due - self.t, 1e-6))
            self._physics(h)
            self.t += h
            dt -= h

    def forward_speed(self) -> float:
        """The EKF's forward speed: ground velocity along the heading."""
        ge, gn = self.ground_velocity()
        h = self.state.heading_rad
        return ge * math.cos(h) + gn * math.sin(h)

    def ground_velocity(self) -> tuple[float, float]:
        te, tn = self._tide()
        return self.ve + te, self.vn + tn

    def stopping_distance_m(self) -> float:
        """AR_WPNav::get_stopping_location: v^2 / 2 at the deceleration limit, along the track."""
        p = self.params
        decel = p["ATC_DECEL_MAX"] if p["ATC_DECEL_MAX"] > 0 else p["ATC_ACCEL_MAX"]
        v = self.forward_speed()
        return 0.0 if decel <= 0 else v * abs(v) / (2 * decel)

    def throttle_pct(self, demand: Demand | None) -> int:
        return int(round(abs(self.drive.thrust_fraction()) * 100))

    def roll_pitch(self) -> tuple[float, float]:
        return self.roll, self.pitch

    def heading_and_speed(self, heading_rad: float, speed_mps: float) -> Demand:
        """ModeGuided HeadingAndSpeed: the heading and speed as asked (the lateral-acceleration limit,
        not a slow-down, bounds the turn)."""
        return Demand(speed_mps, heading_rad=heading_rad)

    def guided_entered(self) -> None:
        """ModeGuided::_enter -> AR_WPNav::init: the position controller and any pivot start afresh
        (only then: a pivot otherwise stays on from one position target to the next)."""
        self._nav.clear()
        self._pivoting = False

    def position_target(self, x: float, y: float, tx: float, ty: float) -> None:
        """A GUIDED position target arrived (AR_WPNav::set_desired_location_expect_fast_update): a new
        destination restarts the shaped target from the boat; a skid boat checks whether to pivot."""
        nav = self._nav
        idle = "dest" not in nav or self.t - nav["last_t"] > 0.1  # AR_POSCON_TIMEOUT_MS: it re-initialises
        if idle or math.hypot(tx - nav["dest"][0], ty - nav["dest"][1]) > 0.01:
            d = math.hypot(tx - x, ty - y)
            h = self.state.heading_rad
            ux, uy = ((tx - x) / d, (ty - y) / d) if d > 1e-6 else (math.cos(h), math.sin(h))
            sv, sa = (max(0.0, self.forward_speed()), 0.0) if idle else (nav["sv"], nav["sa"])
            nav.update(dest=(tx, ty), u=(ux, uy), r=d, sv=sv, sa=sa, last_t=self.t)
        if self.drive.pivots:
            err = abs(wrap_pi(math.atan2(ty - y, tx - x) - self.state.heading_rad))
            if err > math.radians(self.params["WP_PIVOT_ANGLE"]) and self.params["WP_PIVOT_ANGLE"] > PIVOT_ACCURACY_DEG:
                self._pivoting = True

    def steer_to_point(self, x: float, y: float, tx: float, ty: float, cruise_mps: float) -> Demand:
        """An approximation of AR_WPNav with its position controller (AR_PosControl), as GUIDED position
        targets use it: a target point moves from the boat to the destination at up to ``cruise_mps``,
        its speed a square-root controller of the distance left (SHAPE_P, within ATC_ACCEL_MAX), its
        acceleration slewed at ATC_ACCEL_MAX per second (WP_ACCEL, WP_JERK unset); the boat is asked
        for the target's velocity plus POS_P of its distance behind it; the speed is that velocity's
        forward part, never under the least turning speed (sqrt(TURN_MAX_G g / 2 * TURN_RADIUS) for a
        rudder boat), and the heading controller steers to that velocity's course (AR_PosControl turns
        by the lateral acceleration; steering to the course matched the recorded arrivals better).
        A skid boat pivots first if a target came more than WP_PIVOT_ANGLE off its bow (until within 5 deg)."""
        if math.hypot(tx - x, ty - y) < 0.01:
            return STOP  # on the point: no bearing to steer to (Rover has long called it reached)
        nav = self._nav
        if "dest" not in nav or nav["dest"] != (tx, ty) or self.t - nav["last_t"] > 0.1:
            self.position_target(x, y, tx, ty)
        dt = max(0.0, self.t - nav["last_t"])
        nav["last_t"] = self.t
        p = self.params
        s = self.state
        h = s.heading_rad
        bearing = math.atan2(ty - y, tx - x)
        if self._pivoting:
            err = wrap_pi(bearing - h)
            if abs(err) < math.radians(PIVOT_ACCURACY_DEG):
                self._pivoting = False
            else:
                nav.update(sv=0.0, sa=0.0)
                if abs(self.control.desired_speed) > 0.0:
                    return Demand(0.0, yaw_rate_rps=0.0)
                rate = self.control.turn_rate_from_heading(bearing, h)
                lim = math.radians(p["WP_PIVOT_RATE"])
                return Demand(0.0, yaw_rate_rps=max(-lim, min(lim, rate)))
        accel = p["ATC_ACCEL_MAX"] if p["ATC_ACCEL_MAX"] > 0 else 1.0
        jerk = accel
        r, sv, sa = nav["r"], nav["sv"], nav["sa"]
        v_goal = min(cruise_mps, sqrt_controller(r, SHAPE_P, accel))
        a_want = max(-accel, min(accel, (v_goal - sv) * jerk / accel))
        sa += max(-jerk * dt, min(jerk * dt, a_want - sa))
        sv = max(0.0, sv + sa * dt)
        r = max(0.0, r - sv * dt)
        if r == 0.0:
            sv = sa = 0.0
        nav.update(r=r, sv=sv, sa=sa)
        ux, uy = nav["u"]
        px, py = tx - r * ux, ty - r * uy  # the shaped target point
        vx = sv * ux + POS_P * (px - x)
        vy = sv * uy + POS_P * (py - y)
        vmag = math.hypot(vx, vy)
        if vmag > cruise_mps > 0:
            vx, vy, vmag = vx * cruise_mps / vmag, vy * cruise_mps / vmag, cruise_mps
        fwd = vx * math.cos(h) + vy * math.sin(h)
        turn_radius = 0.0 if self.drive.pivots else p["TURN_RADIUS"]
        turn_speed_min = math.sqrt(max(p["ATC_TURN_MAX_G"], 0.1) * 9.80665 * 0.5 * turn_radius)
        speed = fwd if r == 0.0 and vmag < 1e-3 else max(min(vmag, turn_speed_min), fwd)
        course = math.atan2(vy, vx) if vmag > 1e-3 else bearing
        return Demand(speed, heading_rad=course)

    def loiter(self, x: float, y: float, cx: float, cy: float, radius_m: float, max_speed_mps: float) -> Demand:
        """ModeLoiter::update (a motor boat: no sail)."""
        p = self.params
        if self._loiter_yaw is None or self.t - self._loiter_last > 0.2:
            self._loiter_yaw = self.state.heading_rad  # ModeLoiter::_enter: hold the heading it has
        self._loiter_last = self.t
        dist = math.hypot(cx - x, cy - y)
        if dist <= radius_m:
            return Demand(0.0, heading_rad=self._loiter_yaw)
        speed = min((dist - radius_m) * p["LOIT_SPEED_GAIN"], max_speed_mps)
        yaw = math.atan2(cy - y, cx - x)
        err = wrap_pi(yaw - self.state.heading_rad)
        loit_type = int(p["LOIT_TYPE"])
        if (abs(err) > math.pi / 2 and loit_type == 0) or loit_type == 2:
            yaw = wrap_pi(yaw + math.pi)
            err = wrap_pi(yaw - self.state.heading_rad)
            speed = -speed
        speed *= 1.0 - min(abs(err) / (math.pi / 2), 1.0) * 0.5
        self._loiter_yaw = yaw
        return Demand(speed, heading_rad=yaw)

    # ------------------------------------------------------------ the autopilot, 50 Hz

    def _autopilot_tick(self, demand: Demand | None) -> None:
        dt = LOOP_DT_S
        now = self.t
        c = self.control
        s = self.state
        if demand is None:
            self._throttle = 0.0  # disarmed or HOLD: motors at trim; the slew limiter restarts from 0
            self.drive.off()
            return
        speed = self.forward_speed()
        if demand.heading_rad is None and demand.yaw_rate_rps is None and demand.speed_mps == 0.0:
            # Mode::stop_vehicle: stop without turning
            throttle, stopped = c.throttle_to_stop(speed, self._throttle_limited, now, dt)
            steering = 0.0 if stopped else c.steering_from_rate(0.0, s.yaw_rate_rps, speed, self._steer_limited, now, dt)
        else:
            if demand.yaw_rate_rps is not None:
                rate = demand.yaw_rate_rps
            elif demand.heading_rad is not None:
                rate = c.turn_rate_from_heading(demand.heading_rad, s.heading_rad)
            else:
                rate = 0.0
            steering = c.steering_from_rate(rate, s.yaw_rate_rps, speed, self._steer_limited, now, dt)
            throttle = c.throttle(demand.speed_mps, speed, self._throttle_limited, now, dt)
        # AP_MotorsUGV: clip to MOT_THR_MAX, then slew at MOT_SLEWRATE %/s
        thr_max = self.params["MOT_THR_MAX"] / 100.0
        wanted = max(-thr_max, min(thr_max, throttle))
        slew = self.params["MOT_SLEWRATE"] / 100.0 * dt
        limited = abs(wanted) >= thr_max
        if slew > 0:
            new = max(self._throttle - slew, min(self._throttle + slew, wanted))
            limited |= new != wanted
            self._throttle = new
        else:
            self._throttle = wanted
        self._throttle_limited = limited
        self._steer_limited = self.drive.output(steering, self._throttle, speed)

    # ------------------------------------------------------------ the hull

    def _tide(self) -> tuple[float, float]:
        w = self.weather
        if w.tide_speed_mps == 0.0 or not self.armed():
            return 0.0, 0.0
        # SIM_Sailboat: the tide flows from SIM_TIDE_DIR
        d = math.radians(w.tide_dir_deg)
        return -math.sin(d) * w.tide_speed_mps, -math.cos(d) * w.tide_speed_mps

    def _physics(self, dt: float) -> None:
        s = self.state
        h0 = s.heading_rad
        speed = self.ve * math.cos(h0) + self.vn * math.sin(h0)
        rate = self.drive.yaw_rate(speed)
        s.yaw_rate_rps = rate
        h = wrap_pi(h0 + rate * dt)
        s.heading_rad = h
        drag = HULL_DRAG_N_S2_M2 * speed * speed * (1.0 if speed > 0 else -1.0)
        thrust = self.drive.thrust_fraction() * 500.0 * THRUST_N_PER_US
        ax = (thrust - drag) / MASS_KG
        ay = rate * speed  # the velocity turns with the hull
        self.ve += (ax * math.cos(h) - ay * math.sin(h)) * dt
        self.vn += (ax * math.sin(h) + ay * math.cos(h)) * dt
        ge, gn = self.ground_velocity()
        s.x_m += ge * dt
        s.y_m += gn * dt
        s.speed_mps = self.ve * math.cos(h) + self.vn * math.sin(h)
        self._waves(dt, ge, gn)

    def _waves(self, dt: float, ge: float, gn: float) -> None:
        """SIM_Sailboat::update_wave: roll and pitch relax at WAVE_ANGLE_GAIN towards the wave slope
        (ArduPilot subtracts its radian yaw from the wave heading in degrees; so do we)."""
        w = self.weather
        if not w.waves or w.wave_amp_m == 0.0 or not self.armed():
            self.roll += -self.roll * WAVE_ANGLE_GAIN * dt
            self.pitch += -self.pitch * WAVE_ANGLE_GAIN * dt
            self.wave_phase = 0.0
            return
        wd = math.radians(w.wave_dir_deg)
        boat_speed = gn * math.sin(wd) + ge * math.cos(wd)
        self.wave_phase = (self.wave_phase + (w.wave_speed_mps - boat_speed) * dt / w.wave_length_m * 2 * math.pi) \
            % (2 * math.pi)
        slope = w.wave_amp_m * 0.5 * (2 * math.pi / w.wave_length_m) * math.cos(self.wave_phase)
        angle = math.atan(slope)
        yaw_compass = math.pi / 2 - self.state.heading_rad
        dif = w.wave_dir_deg - yaw_compass
        self.roll += (math.sin(dif) * angle - self.roll) * WAVE_ANGLE_GAIN * dt
        self.pitch += (math.cos(dif) * angle - self.pitch) * WAVE_ANGLE_GAIN * dt
