"""One emulated ArduRover boat: modes, arming, GUIDED targets, failsafes, telemetry.

Pure of I/O: the boat is driven by explicit sim time (``advance(now)``), takes
decoded MAVLink messages (``receive(msg, now)``) and leaves the messages it
sends in ``outbox`` (pymavlink message objects; the endpoint encodes, signs
and sends them). Behaviour follows DESIGN.md ("Commanding an ArduRover boat",
"What a real ArduRover SITL boat was seen to do") and Rover's own sources
(GCS_MAVLink_Rover.cpp, mode_guided.cpp, failsafe.cpp, radio.cpp, AP_BattMonitor.cpp, ekf_check.cpp)
where DESIGN is silent.

Positions are kept in the fleet's local ENU frame; the EKF origin of a boat is
where it was when its origin was set, as on a real boat.
"""
from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass

from usvlink.config import EmulatorConfig
from usvlink.geo import LocalFrame, enu_rad_to_hdg_cdeg, enu_to_compass_rad, wrap_pi
from usvlink.mavlink.wire import mavlink

from usvlink_sim.faults import NO_FAULTS, ActiveFaults
from usvlink_sim.motion import STOP, Demand, HullState
from usvlink_sim.physics import make_hull_model
from usvlink_sim.params import ParamTable
from usvlink_sim.streams import LoopStreams, interval_ms_from_us

# ---------------------------------------------------------------- ArduRover facts

MODES = {"MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7, "DOCK": 8,
         "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15, "INITIALISING": 16}
MODE_NAMES = {v: k for k, v in MODES.items()}
MANUAL, HOLD, LOITER, RTL, SMART_RTL, GUIDED = 0, 4, 5, 11, 12, 15
EMULATED_MODES = {MANUAL, HOLD, LOITER, RTL, SMART_RTL, GUIDED}   # SMART_RTL behaves as RTL
MANUAL_INPUT_MODES = {0, 1, 3}                                     # Mode::has_manual_input()
AUTOPILOT_MODES = {5, 6, 8, 9, 10, 11, 12, 15}                     # Mode::is_autopilot_mode()
POSITION_MODES = {5, 6, 8, 9, 10, 11, 12, 15}                      # Mode::requires_position()

FORCE_ARM_MAGIC = 21196
# Rover's defines.h: SET_POSITION_TARGET masks are 2-D (any bit of the pair set = ignored)
POS_IGNORE = (1 << 0) | (1 << 1)
VEL_IGNORE = (1 << 3) | (1 << 4)
ACC_IGNORE = (1 << 6) | (1 << 7)
YAW_IGNORE = 1 << 10
YAW_RATE_IGNORE = 1 << 11
POSITION_TARGET_TYPEMASK = 0xFDF8  # what Rover reports in POSITION_TARGET_GLOBAL_INT
GLOBAL_FRAMES = {mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                 mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT,
                 mavlink.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT}
LOCAL_FRAMES = {mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_OFFSET_NED, mavlink.MAV_FRAME_BODY_NED,
                mavlink.MAV_FRAME_BODY_OFFSET_NED}
FS_ACTIONS = {0: None, 1: RTL, 2: HOLD, 3: RTL, 4: RTL, 5: HOLD, 6: HOLD}  # SmartRTL -> RTL; terminate -> HOLD
BATT_FS_DISARM = 5  # BATT_FS_LOW_ACT "Terminate": disarm (Rover without the advanced failsafe)
# Rover's failsafe.bits (defines.h): the events failsafe_trigger() tracks together
FAILSAFE_EVENT_THROTTLE, FAILSAFE_EVENT_GCS = 1 << 0, 1 << 1
BATTERY_HEALTHY_V = 12.6
BATTERY_CURRENT_A = 1.2  # what SYS_STATUS reports; "used ... mAh" integrates it
# Rover's ekf_check.cpp: run at 10 Hz; 10 bad checks in a row (1 s) are the EKF failsafe; "EKF variance"
# at most every 30 s of AP_HAL::millis() (its last time starts at 0: never in the first 30 s after boot)
EKF_CHECK_PERIOD_US = 100_000
EKF_CHECK_ITERATIONS_MAX = 10
EKF_CHECK_WARNING_MS = 30_000
FS_EKF_DISABLE, FS_EKF_REPORT_ONLY = 0, 2  # FS_EKF_ACTION (defines.h fs_ekf_action); anything else: HOLD

# message ids the boat can stream, and the REQUEST_DATA_STREAM groups they belong to (ArduPilot's)
M = mavlink
STREAMABLE = {
    M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_SYSTEM_TIME,
    M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, M.MAVLINK_MSG_ID_VFR_HUD,
    M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT, M.MAVLINK_MSG_ID_HOME_POSITION, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
}
REQUESTABLE = STREAMABLE | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}
STREAM_GROUPS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                        M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
                                        M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT),
}
DEFAULT_INTERVAL_MS = {m: 1000 for m in STREAMABLE}  # SITL: every stream group at 1 Hz until asked
DEFAULT_INTERVAL_MS[M.MAVLINK_MSG_ID_HOME_POSITION] = 0  # sent when set and on request

FIRMWARE_VERSION = (4, 6, 0)
AUTOPILOT_CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
                          | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                          | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)


@dataclass(frozen=True)
class StartupTimeline:
    """When a boat gets through its start-up, in seconds: boot after power-up, the rest after boot."""

    boot_s: float
    gps_fix_s: float       # "GPS 1: detected u-blox"; GPS_RAW_INT has a fix
    origin_s: float        # EKF origin and home: lat/lon reported, position modes allowed disarmed
    arm_ready_s: float     # the pre-arm checks pass (before: "Arm: Gyros inconsistent")
    ekf_gps_s: float       # "EKF3 IMU0 is using GPS"
    guided_ready_s: float  # armed, a position mode is refused ("Flight mode change failed") until then


# ArduRover V4.7.0-dev SITL as recorded (tests/data/sitl/*_startup.jsonl.gz, both models alike): first
# heartbeat 0.80 s after start, the GPS at 9.70 s, lat/lon at 9.95 s, the arm accepted at 23.04-23.09 s,
# the EKF using GPS at 42.1 s and GUIDED accepted (armed) at 43.27-43.35 s (its EKF failsafe cleared 43.07 s)
SITL_STARTUP = StartupTimeline(boot_s=0.80, gps_fix_s=8.90, origin_s=9.15, arm_ready_s=22.24, ekf_gps_s=41.30,
                               guided_ready_s=42.27)


def startup_timeline(emu: EmulatorConfig) -> StartupTimeline:
    if emu.startup_timing == "sitl":
        return SITL_STARTUP
    origin = emu.gps_fix_delay_s + emu.ekf_origin_delay_s
    return StartupTimeline(emu.boot_delay_s, emu.gps_fix_delay_s, origin, origin, origin, origin)


def mode_number(name_or_number) -> int | None:
    if isinstance(name_or_number, int):
        return name_or_number if name_or_number in MODE_NAMES else None
    return MODES.get(str(name_or_number).upper())


@dataclass(frozen=True)
class BoatSetup:
    """Who a boat is and where it starts (local ENU frame of the fleet)."""

    vessel_id: str
    sysid: int
    x_m: float = 0.0
    y_m: float = 0.0
    heading_rad: float = 0.0


class Boat:
    def __init__(self, setup: BoatSetup, frame: LocalFrame, emu: EmulatorConfig, seed: int = 0):
        self.setup = setup
        self.vessel_id = setup.vessel_id
        self.sysid = setup.sysid
        self.frame = frame
        self.emu = emu
        self.params = ParamTable(emu.params, model=emu.model)
        self.params.set("SYSID_THISMAV", setup.sysid)
        self.rng = random.Random(seed)
        # the boat's own main loop (sim/streams.py): its phase and boot from a stream of its own, so
        # the noise drawn from self.rng stays what it was
        loop_rng = random.Random(f"main-loop-{seed}")
        self.streams = LoopStreams(self.params["SCHED_LOOP_RATE"], loop_rng.randrange(1 << 30))
        self.timeline = startup_timeline(emu)
        boot_delay = self.timeline.boot_s
        spread = min(emu.boot_spread_s, boot_delay) * loop_rng.random()
        boot_us = self.streams.tick_at_or_before(int(round((boot_delay - spread) * 1e6)))
        self.boot_s = max(0, boot_us) / 1e6  # on a tick, never later than boot_delay_s
        self.hull = HullState(setup.x_m, setup.y_m, setup.heading_rad)
        # the physics (sim/physics/); this class is the autopilot's MAVLink behaviour and modes
        self.model = make_hull_model(self.hull, emu, self.params, armed=lambda: self.armed)
        self.t = 0.0
        self.outbox: list = []
        self.faults: ActiveFaults = NO_FAULTS

        self.booted = False
        self.gps_fix = False
        self.ekf_using_gps = False
        self.ekf_origin_xy: tuple[float, float] | None = None
        self.home_xy: tuple[float, float] | None = None
        self.mode = MANUAL
        self.armed = False
        # Rover's failsafe.ekf, set and cleared by the EKF check (_ekf_check) only
        self.ekf_failsafe = False
        self.ekf_fail_count = 0
        self.ekf_bad_variance = False
        self.ekf_has_passed = False  # the check acts only once it has passed at least once
        self.ekf_last_warn_ms = 0
        self.ekf_check_us = 0  # the next 10 Hz check, on the boat's own clock (from its boot)
        # observed on SITL (DESIGN.md): forced to arm before its EKF origin, the boat says "EKF failsafe"
        # and never trusts its position (position targets ignored) until disarmed; not Rover's ekf_check
        self.ekf_unusable = False
        # Rover::failsafe: the events on now (bits), those that acted (triggered), since when any is on
        self.fs_bits = 0
        self.fs_triggered = 0
        self.fs_start = 0.0
        self.last_gcs_heartbeat: float | None = None
        self.battery_low_since: float | None = None
        self.battery_failsafe: str | None = None  # the STATUSTEXT it said; latched, as AP_BattMonitor does

        # GUIDED state (mode_guided.cpp): "wp", "heading", "turn_rate" or "loiter"
        self.guided_kind = "loiter"
        self.wp_xy: tuple[float, float] | None = None
        self.wp_reached = False
        self.wp_reported = True
        self.guided_speed: float | None = None       # DO_CHANGE_SPEED / DO_REPOSITION override of WP_SPEED
        self.att_heading: float = 0.0                # ENU rad
        self.att_turn_rate: float = 0.0              # ENU rad/s (CCW)
        self.att_speed: float = 0.0
        self.att_time: float = 0.0
        self.loiter_xy: tuple[float, float] | None = None
        self.rtl_arrived = False
        self.demand: Demand = STOP

        self._text_id = 0
        self.distance_m = 0.0
        self.counters = {"position_targets": 0, "targets_ignored": 0, "commands": 0, "unsupported": 0,
                         "telemetry_skipped": 0, "malformed": 0, "not_from_gcs": 0}

    # ------------------------------------------------------------ time

    def advance(self, now: float) -> None:
        """Run the boat up to sim time ``now``: start-up events, control, motion, timers, and the
        telemetry of every loop tick on the way, each with the boat as it was on that tick."""
        now_us = int(round(now * 1e6))
        while True:
            if not self.booted and self.boot_s <= now:
                self._run_to(self.boot_s)  # boots
            tick_us = self.streams.next_send_us() if self.booted and not self.faults.dead else None
            if tick_us is None or tick_us > now_us:
                break
            if tick_us < self._now_us():  # ticks it did not run (it was dead): one, late, not the backlog
                tick_us = max(tick_us, self.streams.tick_at_or_before(self._now_us()))
            self._run_to(tick_us / 1e6)
            self._stream(tick_us)
        self._run_to(now)

    def _run_to(self, now: float) -> None:
        while self.t < now - 1e-9:
            h = min(0.05, now - self.t)
            self._events(self.t)
            demand = self._control() if not self.faults.dead else None
            self.demand = STOP if demand is None else demand
            x0, y0 = self.hull.x_m, self.hull.y_m
            self.model.step(demand, h)
            self.distance_m += math.hypot(self.hull.x_m - x0, self.hull.y_m - y0)
            self.t += h
        self.t = max(self.t, now)
        self._events(self.t)

    def next_wakeup(self) -> float:
        """The next sim time at which this boat has something to send: its boot, or the next loop
        tick on which a stream is due."""
        if not self.booted:
            return self.boot_s
        tick_us = self.streams.next_send_us()
        if tick_us is None or self.faults.dead:
            return self.t + 0.1
        return tick_us / 1e6

    def _now_us(self) -> int:
        return int(round(self.t * 1e6))

    def _events(self, t: float) -> None:
        if not self.booted and t >= self.boot_s:
            self.booted = True
            self.ekf_check_us = self._now_us()
            for m, iv in DEFAULT_INTERVAL_MS.items():  # the first of each goes out on the boot tick
                if iv > 0:
                    self.streams.set_interval(m, iv, self._now_us(), send_first=True)
        tl = self.timeline
        if not self.gps_fix and t >= self.boot_s + tl.gps_fix_s:
            self.gps_fix = True
            self.text(M.MAV_SEVERITY_INFO, "GPS 1: detected u-blox")
        if self.gps_fix and self.ekf_origin_xy is None and t >= self.boot_s + tl.origin_s:
            self.ekf_origin_xy = self.nav_xy()
            self.home_xy = self.ekf_origin_xy
            self.text(M.MAV_SEVERITY_INFO, "EKF3 IMU0 origin set")
            if self.booted:
                self.outbox.append(self._msg(M.MAVLINK_MSG_ID_HOME_POSITION))
        if self.ekf_origin_xy is not None and not self.ekf_using_gps and t >= self.boot_s + tl.ekf_gps_s:
            self.ekf_using_gps = True
            self.text(M.MAV_SEVERITY_INFO, "EKF3 IMU0 is using GPS")
        if not self.booted:
            return
        # GUIDED heading / turn-rate targets time out after GUID_TIMEOUT (mode_guided.cpp)
        if self.mode == GUIDED and self.guided_kind in ("heading", "turn_rate"):
            timeout = self.params["GUID_TIMEOUT"]
            if t - self.att_time > timeout:
                self.text(M.MAV_SEVERITY_WARNING, f"target not received last {timeout:g}secs, stopping")
                self._start_loiter()
        self._radio_failsafe_check(t)
        self._gcs_failsafe_check(t)
        self._battery_failsafe_check(t)
        if self._now_us() >= self.ekf_check_us:
            self._ekf_check()
            self.ekf_check_us += EKF_CHECK_PERIOD_US
            if self.ekf_check_us <= self._now_us():  # checks it did not run: the next one on the period from now
                self.ekf_check_us = self._now_us() + EKF_CHECK_PERIOD_US

    @property
    def gcs_failsafe(self) -> bool:
        return bool(self.fs_triggered & FAILSAFE_EVENT_GCS)

    @property
    def radio_failsafe(self) -> bool:
        return bool(self.fs_triggered & FAILSAFE_EVENT_THROTTLE)

    def _radio_failsafe_check(self, t: float) -> None:
        """Rover::radio_failsafe_check: with FS_THR_ENABLE, no valid RC frames (the rc-loss fault) is
        the throttle event, called "Radio"."""
        if self.params["FS_THR_ENABLE"]:
            self._failsafe_trigger(FAILSAFE_EVENT_THROTTLE, "Radio", self.faults.rc_lost, t)

    def _gcs_failsafe_check(self, t: float) -> None:
        """Rover::gcs_failsafe_check: only heartbeats from SYSID_MYGCS count, nothing happens before the
        first one; lost for FS_GCS_TIMEOUT is the GCS event."""
        if not self.params["FS_GCS_ENABLE"] or self.last_gcs_heartbeat is None:
            return
        lost = t - self.last_gcs_heartbeat >= self.params["FS_GCS_TIMEOUT"]
        self._failsafe_trigger(FAILSAFE_EVENT_GCS, "GCS", lost, t)

    def _failsafe_trigger(self, event: int, type_str: str, on: bool, t: float) -> None:
        """Rover::failsafe_trigger (failsafe.cpp). The events share one timer and one trigger: the
        first event on starts the timer; FS_TIMEOUT later, if nothing has acted yet and the boat is
        not in RTL or HOLD, it says "<type> Failsafe" and goes to FS_ACTION's mode; when the last event
        goes off, "<type> Failsafe Cleared" (named by the event that went off last), and the mode stays."""
        old = self.fs_bits
        self.fs_bits = old | event if on else old & ~event
        if old == 0 and self.fs_bits:
            self.fs_start = t
        if self.fs_triggered and not self.fs_bits:
            self.text(M.MAV_SEVERITY_INFO, f"{type_str} Failsafe Cleared")
        self.fs_triggered &= self.fs_bits
        if not self.fs_triggered and self.fs_bits and t - self.fs_start > self.params["FS_TIMEOUT"] \
                and self.mode not in (HOLD, RTL):
            self.fs_triggered = self.fs_bits
            self.text(M.MAV_SEVERITY_WARNING, f"{type_str} Failsafe")
            self._failsafe_action(int(self.params["FS_ACTION"]))

    def _failsafe_action(self, action_param: int) -> None:
        action = FS_ACTIONS.get(action_param)
        if action is not None and not self.set_mode(action) and action != HOLD:
            self.set_mode(HOLD)

    def battery_v(self) -> float:
        return BATTERY_HEALTHY_V if self.faults.battery_v is None else self.faults.battery_v

    def consumed_mah(self) -> float:
        return BATTERY_CURRENT_A * 1000.0 * self.t / 3600.0

    def _battery_failsafe_check(self, t: float) -> None:
        """AP_BattMonitor::check_failsafes (armed only) and Rover::handle_battery_failsafe: below
        BATT_LOW_VOLT (0: off) for more than BATT_LOW_TIMER (0: never), "Battery 1 is low ..." and
        BATT_FS_LOW_ACT, whatever the mode. It never clears (until reboot); it is not CRITICAL in the
        heartbeat (Rover's vehicle_system_status looks at failsafe.triggered and the EKF only)."""
        if not self.armed or self.battery_failsafe is not None:
            return
        volts = self.battery_v()
        low_v = self.params["BATT_LOW_VOLT"]
        if not (low_v > 0 and volts < low_v):
            self.battery_low_since = None
            return
        if self.battery_low_since is None:
            self.battery_low_since = t
            return
        timer = self.params["BATT_LOW_TIMER"]
        if timer <= 0 or t - self.battery_low_since <= timer:
            return
        self.battery_failsafe = f"Battery 1 is low {volts:.2f}V used {self.consumed_mah():.0f} mAh"
        self.text(M.MAV_SEVERITY_WARNING, self.battery_failsafe)
        action = int(self.params["BATT_FS_LOW_ACT"])
        if action == BATT_FS_DISARM:
            self.disarm()
        else:
            self._failsafe_action(action)

    def _ekf_check(self) -> None:
        """Rover::ekf_check (10 Hz): only with an EKF origin; disarmed or FS_EKF_THRESH <= 0, the count
        and the failsafe are cleared; else each bad check (the ekf-fail fault's variance at or over
        FS_EKF_THRESH) counts up and each good one down; at 10, "EKF variance" and the failsafe event;
        back at 0, the failsafe clears (the mode stays)."""
        if self.ekf_origin_xy is None:
            return
        thresh = self.params["FS_EKF_THRESH"]
        if not self.armed or thresh <= 0:
            self.ekf_fail_count = 0
            self.ekf_bad_variance = False
            self._ekf_failsafe_off()
            return
        over = self.faults.ekf_variance >= thresh  # compass, velocity and position variances alike
        self.ekf_has_passed |= not over
        if not self.ekf_has_passed:
            return
        if over:
            if not self.ekf_bad_variance:
                self.ekf_fail_count += 1
                if self.ekf_fail_count >= EKF_CHECK_ITERATIONS_MAX:
                    self.ekf_fail_count = EKF_CHECK_ITERATIONS_MAX
                    self.ekf_bad_variance = True
                    ms = self.time_boot_ms()
                    if ms - self.ekf_last_warn_ms > EKF_CHECK_WARNING_MS:
                        self.text(M.MAV_SEVERITY_CRITICAL, "EKF variance")
                        self.ekf_last_warn_ms = ms
                    self._ekf_failsafe_on()
        elif self.ekf_fail_count > 0:
            self.ekf_fail_count -= 1
            if self.ekf_bad_variance and self.ekf_fail_count == 0:
                self.ekf_bad_variance = False
                self._ekf_failsafe_off()

    def _ekf_failsafe_on(self) -> None:
        """Rover::failsafe_ekf_event: in a mode needing a position, FS_EKF_ACTION: 0 nothing, 2 report
        only, else HOLD; then "EKF failsafe" (not said with action 0 or in a mode needing none)."""
        if self.ekf_failsafe:
            return
        self.ekf_failsafe = True
        if self.mode not in POSITION_MODES:
            return
        action = int(self.params["FS_EKF_ACTION"])
        if action == FS_EKF_DISABLE:
            return
        if action != FS_EKF_REPORT_ONLY:
            self.set_mode(HOLD)
        self.text(M.MAV_SEVERITY_CRITICAL, "EKF failsafe")

    def _ekf_failsafe_off(self) -> None:
        if not self.ekf_failsafe:
            return
        self.ekf_failsafe = False
        self.text(M.MAV_SEVERITY_CRITICAL, "EKF failsafe cleared")

    # ------------------------------------------------------------ navigation

    def nav_xy(self) -> tuple[float, float]:
        """Where the autopilot believes it is (a GPS jump moves the belief, not the hull)."""
        n, e = self.faults.gps_offset_ne
        return self.hull.x_m + e, self.hull.y_m + n

    def stopping_point(self) -> tuple[float, float]:
        x, y = self.nav_xy()
        d = self.model.stopping_distance_m()
        return x + d * math.cos(self.hull.heading_rad), y + d * math.sin(self.hull.heading_rad)

    def _start_loiter(self) -> None:
        self.guided_kind = "loiter"
        self.loiter_xy = self.stopping_point()

    def cruise_speed(self) -> float:
        return self.guided_speed if self.guided_speed is not None else self.params["WP_SPEED"]

    def _control(self) -> Demand | None:
        """What the mode asks of the hull now; None: motors off (disarmed, MANUAL without RC, HOLD)."""
        if not self.armed or not self.booted or self.mode in (MANUAL, HOLD) or self.mode not in EMULATED_MODES:
            return None
        x, y = self.nav_xy()
        p = self.params
        model = self.model
        if self.mode == LOITER or (self.mode == GUIDED and self.guided_kind == "loiter") or \
                (self.mode in (RTL, SMART_RTL) and self.rtl_arrived):
            if self.loiter_xy is None:
                self.loiter_xy = self.stopping_point()
            return model.loiter(x, y, *self.loiter_xy, p["LOIT_RADIUS"], p["WP_SPEED"])
        if self.mode in (RTL, SMART_RTL):
            hx, hy = self.home_xy or (x, y)
            if math.hypot(hx - x, hy - y) <= max(p["WP_RADIUS"], 0.1):
                self.rtl_arrived = True
                self.loiter_xy = (hx, hy)
                self.text(M.MAV_SEVERITY_INFO, "Reached destination")
                return model.loiter(x, y, hx, hy, p["LOIT_RADIUS"], p["WP_SPEED"])
            return model.steer_to_point(x, y, hx, hy, p["WP_SPEED"])
        # GUIDED
        if self.guided_kind == "wp" and self.wp_xy is not None:
            tx, ty = self.wp_xy
            if not self.wp_reached and math.hypot(tx - x, ty - y) <= max(p["WP_RADIUS"], 0.1):
                self.wp_reached = True
                if not self.wp_reported:
                    self.wp_reported = True
                    self.outbox.append(M.MAVLink_mission_item_reached_message(0))
            if self.wp_reached and model.rover_guided_wp:
                self._start_loiter()  # ModeGuided: reached, it loiters where it can stop
                return model.loiter(x, y, *self.loiter_xy, p["LOIT_RADIUS"], p["WP_SPEED"])
            if self.wp_reached:
                return model.loiter(x, y, tx, ty, p["LOIT_RADIUS"], self.cruise_speed())
            return model.steer_to_point(x, y, tx, ty, self.cruise_speed())
        if self.guided_kind == "heading":
            return model.heading_and_speed(self.att_heading, self.att_speed)
        if self.guided_kind == "turn_rate":
            return Demand(self.att_speed, yaw_rate_rps=self.att_turn_rate)
        return STOP

    def desired_location_xy(self) -> tuple[float, float] | None:
        """Mode::get_desired_location: a point only in modes driving to or holding one."""
        if self.mode == GUIDED:
            if self.guided_kind == "wp":
                return self.wp_xy
            if self.guided_kind == "loiter":
                return self.loiter_xy
            return None
        if self.mode == LOITER:
            return self.loiter_xy
        if self.mode in (RTL, SMART_RTL):
            return self.home_xy
        return None

    # ------------------------------------------------------------ modes and arming

    def set_mode(self, mode: int) -> bool:
        """Rover::set_mode. Returns False (and says why) for a mode it refuses."""
        name = MODE_NAMES.get(mode)
        if name is None:
            return False
        if mode not in EMULATED_MODES:
            self.text(M.MAV_SEVERITY_WARNING, f"Mode change to {name} failed: not emulated")
            return False
        if mode in POSITION_MODES and self.ekf_origin_xy is None:
            self.text(M.MAV_SEVERITY_WARNING, f"Mode change to {name} failed: requires position")
            return False
        if mode == self.mode:
            return True
        ekf_not_ready = self.t < self.boot_s + self.timeline.guided_ready_s  # SITL's start-up: EKF not on GPS yet
        if mode in POSITION_MODES and self.armed and (self.ekf_failsafe or ekf_not_ready):
            # Mode::enter refuses a mode needing a position while failsafe.ekf; Rover::set_mode says so
            self.text(M.MAV_SEVERITY_WARNING, "Flight mode change failed")
            return False
        self.mode = mode
        self.guided_speed = None
        if mode == GUIDED:
            self._start_loiter()  # ModeGuided::_enter: hold the stopping point
            self.wp_xy = None
            self.model.guided_entered()
        elif mode == LOITER:
            self.loiter_xy = self.stopping_point()
        elif mode in (RTL, SMART_RTL):
            self.rtl_arrived = False
            self.loiter_xy = None
        for m in (M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT, M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT):
            if self.streams.interval_ms(m) > 0:  # what the new mode steers to, on the next tick
                self.streams.push(m, self._now_us())
        return True

    def arm(self, force: bool) -> bool:
        if self.armed:
            return True
        if not force and self.params["ARMING_CHECK"] != 0:
            if not self.gps_fix:
                self.text(M.MAV_SEVERITY_CRITICAL, "Arm: GPS 1: Bad fix")
                return False
            if self.ekf_origin_xy is None:
                self.text(M.MAV_SEVERITY_CRITICAL, "Arm: AHRS: waiting for home")
                return False
            if self.ekf_failsafe:  # AP_Arming_Rover::gps_checks (until the next EKF check clears it)
                self.text(M.MAV_SEVERITY_CRITICAL, "Arm: EKF failsafe")
                return False
            if self.t < self.boot_s + self.timeline.arm_ready_s:  # what SITL says until its pre-arm checks pass
                self.text(M.MAV_SEVERITY_CRITICAL, "Arm: Gyros inconsistent")
                return False
        self.armed = True
        self.text(M.MAV_SEVERITY_INFO, "Throttle armed")
        if self.ekf_origin_xy is None:
            # observed on SITL: armed before the EKF origin, the boat never trusts its position
            self.ekf_unusable = True
            self.text(M.MAV_SEVERITY_CRITICAL, "EKF failsafe")
        return True

    def disarm(self) -> bool:
        if self.armed:
            self.armed = False
            self.text(M.MAV_SEVERITY_INFO, "Throttle disarmed")
        self.ekf_unusable = False  # failsafe.ekf: the next EKF check clears it (disarmed)
        return True

    def takeover(self, mode_name: str) -> None:
        """The operator's RC switch: a mode change nobody asked for over MAVLink."""
        self.set_mode(MODES[mode_name])

    # ------------------------------------------------------------ receiving

    def accepts(self, msg) -> bool:
        """GCS_MAVLINK::accept_packet and MAVLink_routing::check_and_forward, as ArduRover decides what
        to act on: from any sysid unless SYSID_ENFORCE (then only its own and SYSID_MYGCS, and radio
        packets), and only what is addressed to it or to everyone (target_system 0: a broadcast
        COMMAND_LONG disarm from anyone is obeyed, so a service's defence is signing)."""
        src = msg.get_srcSystem()
        if (int(self.params["SYSID_ENFORCE"]) and src not in (self.sysid, int(self.params["SYSID_MYGCS"]))
                and msg.get_type() not in ("RADIO", "RADIO_STATUS")):
            self.counters["not_from_gcs"] += 1
            return False
        target = getattr(msg, "target_system", None)
        if target is not None and target not in (0, self.sysid):
            return False
        return getattr(msg, "target_component", 0) in (0, 1)  # every component (0), or the autopilot

    def receive(self, msg, now: float) -> None:
        if not self.booted or self.faults.dead or not self.accepts(msg):
            return
        t = msg.get_type()
        if t == "HEARTBEAT":
            if msg.get_srcSystem() == int(self.params["SYSID_MYGCS"]):
                self.last_gcs_heartbeat = now
                if self.fs_bits & FAILSAFE_EVENT_GCS:
                    self._gcs_failsafe_check(now)
            return
        handler = _HANDLERS.get(t)
        if handler is None:
            return
        try:
            handler(self, msg, now)
        except (ValueError, OverflowError):  # NaN or infinity where a number must be one: dropped, counted
            self.counters["malformed"] += 1

    def _on_set_mode(self, msg, now):
        ok = bool(msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and self.set_mode(int(msg.custom_mode))
        self._ack(M.MAVLINK_MSG_ID_SET_MODE, M.MAV_RESULT_ACCEPTED if ok else M.MAV_RESULT_FAILED, msg)

    def _on_command_long(self, msg, now):
        self._command(msg, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4),
                      None, msg.param5, msg.param6, msg.param7)

    def _on_command_int(self, msg, now):
        self._command(msg, msg.command, (msg.param1, msg.param2, msg.param3, msg.param4),
                      msg.frame, msg.x, msg.y, msg.z)

    def _command(self, msg, command, p, frame, x, y, z):
        self.counters["commands"] += 1
        fn = _COMMANDS.get(command)
        if fn is None:
            self.counters["unsupported"] += 1
            result = M.MAV_RESULT_UNSUPPORTED
        else:
            try:
                result = fn(self, p, frame, x, y, z)
            except (ValueError, OverflowError):  # int(NaN) and the like: a malformed command
                self.counters["malformed"] += 1
                result = M.MAV_RESULT_DENIED
        self._ack(command, result, msg)

    def _ack(self, command: int, result: int, msg) -> None:
        self.outbox.append(M.MAVLink_command_ack_message(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent()))

    # commands: (self, params, frame, x, y, z) -> MAV_RESULT
    def _cmd_do_set_mode(self, p, frame, x, y, z):
        if not int(p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED if self.set_mode(int(p[1])) else M.MAV_RESULT_FAILED

    def _cmd_arm_disarm(self, p, frame, x, y, z):
        if p[0] == 1:
            return M.MAV_RESULT_ACCEPTED if self.arm(force=int(p[1]) == FORCE_ARM_MAGIC) else M.MAV_RESULT_FAILED
        if p[0] == 0:
            self.disarm()
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _cmd_set_message_interval(self, p, frame, x, y, z):
        msgid, us = int(p[0]), p[1]
        if not math.isfinite(us):
            return M.MAV_RESULT_DENIED
        if msgid not in STREAMABLE:
            return M.MAV_RESULT_FAILED
        if us < 0:
            interval_ms = 0
        elif us == 0:
            interval_ms = DEFAULT_INTERVAL_MS[msgid]
        else:
            interval_ms = interval_ms_from_us(us)
        self.streams.set_interval(msgid, interval_ms, self._now_us())
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_message_interval(self, p, frame, x, y, z):
        msgid = int(p[0])
        if msgid not in STREAMABLE:
            return M.MAV_RESULT_FAILED
        iv = self.streams.interval_ms(msgid)
        self.outbox.append(M.MAVLink_message_interval_message(msgid, iv * 1000 if iv > 0 else -1))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, p, frame, x, y, z):
        msgid = int(p[0])
        if msgid not in REQUESTABLE:
            return M.MAV_RESULT_FAILED
        m = self._msg(msgid)
        if m is None:
            return M.MAV_RESULT_FAILED
        self.outbox.append(m)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_autopilot_capabilities(self, p, frame, x, y, z):
        self.outbox.append(self._msg(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_get_home(self, p, frame, x, y, z):
        m = self._msg(M.MAVLINK_MSG_ID_HOME_POSITION)
        if m is None:
            return M.MAV_RESULT_FAILED
        self.outbox.append(m)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_rtl(self, p, frame, x, y, z):
        return M.MAV_RESULT_ACCEPTED if self.set_mode(RTL) else M.MAV_RESULT_FAILED

    def _cmd_change_speed(self, p, frame, x, y, z):
        if int(p[0]) in (2, 3):  # climb / descent speed
            return M.MAV_RESULT_DENIED
        if not math.isfinite(p[1]) or p[1] < 0 or self.mode not in AUTOPILOT_MODES:
            return M.MAV_RESULT_FAILED
        self.guided_speed = float(p[1])
        return M.MAV_RESULT_ACCEPTED

    def _cmd_do_reposition(self, p, frame, x, y, z):
        """GCS_MAVLINK_Rover::handle_command_int_do_reposition (COMMAND_LONG carries degrees in param5/6)."""
        if frame is None:
            lat_e7, lon_e7 = x * 1e7, y * 1e7
        else:
            lat_e7, lon_e7 = float(x), float(y)
        change_mode = int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        if self.mode != GUIDED and not change_mode:
            return M.MAV_RESULT_DENIED
        if not (abs(lat_e7) <= 90e7 and abs(lon_e7) <= 180e7) or (lat_e7 == 0 and lon_e7 == 0):
            return M.MAV_RESULT_DENIED
        if self.mode != GUIDED and not self.set_mode(GUIDED):
            return M.MAV_RESULT_FAILED
        if math.isfinite(p[0]) and p[0] > 0:
            self.guided_speed = float(p[0])
        if not self._set_wp(self.frame.to_local(lat_e7, lon_e7)):
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED

    # ------------------------------------------------------------ GUIDED targets

    def _set_wp(self, xy: tuple[float, float]) -> bool:
        """ModeGuided::set_desired_location."""
        if self.ekf_unusable or self.ekf_origin_xy is None:
            self.counters["targets_ignored"] += 1
            return False
        self.counters["position_targets"] += 1
        # Rover forgets it reached a target whenever one comes (the same again too); the kinematic boat
        # only when it is a new one
        if self.guided_kind != "wp" or self.wp_xy != xy or self.model.rover_guided_wp:
            self.wp_reached = False
            self.wp_reported = False
        self.model.position_target(*self.nav_xy(), *xy)
        self.guided_kind = "wp"
        self.wp_xy = xy
        return True

    def _on_position_target_global(self, msg, now):
        if self.mode != GUIDED:
            self.counters["targets_ignored"] += 1
            return
        if msg.coordinate_frame not in GLOBAL_FRAMES:
            self.counters["targets_ignored"] += 1
            return
        pos_xy = None
        if not msg.type_mask & POS_IGNORE:
            if not (abs(msg.lat_int) <= 90e7 and abs(msg.lon_int) <= 180e7):
                return
            pos_xy = self.frame.to_local(msg.lat_int, msg.lon_int)
        self._target(msg, "SET_POSITION_TARGET_GLOBAL_INT", pos_xy, msg.vx, msg.vy, body=False)

    def _on_position_target_local(self, msg, now):
        if self.mode != GUIDED or self.ekf_origin_xy is None or msg.coordinate_frame not in LOCAL_FRAMES:
            self.counters["targets_ignored"] += 1
            return
        f = msg.coordinate_frame
        body = f in (M.MAV_FRAME_BODY_NED, M.MAV_FRAME_BODY_OFFSET_NED)
        pos_xy = None
        if not msg.type_mask & POS_IGNORE:
            north, east = msg.x, msg.y
            if body:
                yaw = enu_to_compass_rad(self.hull.heading_rad)
                north, east = (msg.x * math.cos(yaw) - msg.y * math.sin(yaw),
                               msg.x * math.sin(yaw) + msg.y * math.cos(yaw))
            if f == M.MAV_FRAME_LOCAL_NED:
                ox, oy = self.ekf_origin_xy
            else:
                ox, oy = self.nav_xy()
            pos_xy = (ox + east, oy + north)
        self._target(msg, "SET_POSITION_TARGET_LOCAL_NED", pos_xy, msg.vx, msg.vy, body=body)

    def _target(self, msg, name: str, pos_xy, vx: float, vy: float, body: bool) -> None:
        """The common tail of Rover's two SET_POSITION_TARGET handlers. NED in, ENU kept."""
        mask = msg.type_mask
        vel_ignore = bool(mask & VEL_IGNORE)
        yaw_ignore = bool(mask & YAW_IGNORE)
        rate_ignore = bool(mask & YAW_RATE_IGNORE)
        yaw_offset = enu_to_compass_rad(self.hull.heading_rad) if body else 0.0
        speed = 0.0
        yaw_compass = 0.0
        if not vel_ignore:
            wp_speed = self.params["WP_SPEED"]
            speed = min(math.hypot(vx, vy), wp_speed)
            yaw_compass = math.atan2(vy, vx) + yaw_offset  # vx north, vy east: compass bearing
        if not yaw_ignore:
            yaw_compass = msg.yaw + yaw_offset
        turn_rate_cw = 0.0 if rate_ignore else msg.yaw_rate
        if not vel_ignore and (not yaw_ignore or not rate_ignore) and vx < 0:
            speed = -speed
        used = ([vx, vy] if not vel_ignore else []) + ([msg.yaw] if not yaw_ignore else []) + \
            ([msg.yaw_rate] if not rate_ignore else []) + (list(pos_xy) if pos_xy is not None else [])
        if not all(math.isfinite(v) for v in used):
            self.counters["malformed"] += 1  # a NaN target must never move a boat
            return
        if not mask & ACC_IGNORE:
            self.counters["targets_ignored"] += 1
            self.text(M.MAV_SEVERITY_INFO, f"Ignoring {name}; set ACC_IGNORE in mask")
            return
        if pos_xy is not None:
            self._set_wp(pos_xy)
            return
        heading_enu = wrap_pi(math.pi / 2 - yaw_compass)
        if not vel_ignore and rate_ignore:
            self._set_heading(heading_enu, speed)
        elif not vel_ignore and yaw_ignore and not rate_ignore:
            self._set_turn_rate(-turn_rate_cw, speed)
        elif vel_ignore and not yaw_ignore and rate_ignore:
            self._set_heading(heading_enu, 0.0)
        elif vel_ignore and yaw_ignore and not rate_ignore:
            self._set_turn_rate(-turn_rate_cw, 0.0)
        else:
            self.counters["targets_ignored"] += 1

    def _set_heading(self, heading_enu: float, speed: float) -> None:
        self.guided_kind = "heading"
        self.att_heading = heading_enu
        self.att_speed = speed
        self.att_time = self.t

    def _set_turn_rate(self, rate_enu: float, speed: float) -> None:
        self.guided_kind = "turn_rate"
        self.att_turn_rate = rate_enu
        self.att_speed = speed
        self.att_time = self.t

    # ------------------------------------------------------------ parameters

    def _param_value(self, name: str):
        return M.MAVLink_param_value_message(name.encode(), self.params[name], self.params.param_type(name),
                                             len(self.params.names), self.params.index(name))

    def _on_param_request_list(self, msg, now):
        for name in self.params.names:
            self.outbox.append(self._param_value(name))

    def _on_param_request_read(self, msg, now):
        if msg.param_index >= 0:
            if msg.param_index >= len(self.params.names):
                return
            name = self.params.names[msg.param_index]
        else:
            name = _param_name(msg.param_id)
            if name not in self.params:
                return
        self.outbox.append(self._param_value(name))

    def _on_param_set(self, msg, now):
        name = _param_name(msg.param_id)
        if name not in self.params:
            return
        if self.params.set(name, float(msg.param_value)) is None:
            self.text(M.MAV_SEVERITY_WARNING, f"Param write failed: {name}")
        self.outbox.append(self._param_value(name))

    # ------------------------------------------------------------ other messages

    def _on_request_data_stream(self, msg, now):
        groups = list(STREAM_GROUPS) if msg.req_stream_id == M.MAV_DATA_STREAM_ALL else [msg.req_stream_id]
        for g in groups:
            for m in STREAM_GROUPS.get(g, ()):
                on = msg.start_stop and msg.req_message_rate > 0
                self.streams.set_interval(m, int(1000 // msg.req_message_rate) if on else 0, self._now_us())

    def _on_mission_request_list(self, msg, now):
        self.outbox.append(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                                           getattr(msg, "mission_type", 0)))

    # ------------------------------------------------------------ sending

    def text(self, severity: int, text: str) -> None:
        """STATUSTEXT; longer than 50 bytes goes in chunks sharing a non-zero id, as ArduPilot sends it."""
        if not self.booted:
            return
        raw = text.encode()[:50 * 255]
        if len(raw) <= 50:
            self.outbox.append(M.MAVLink_statustext_message(severity, raw))
            return
        self._text_id = self._text_id % 65535 + 1
        for seq, i in enumerate(range(0, len(raw), 50)):
            self.outbox.append(M.MAVLink_statustext_message(severity, raw[i:i + 50], self._text_id, seq))

    def _stream(self, tick_us: int) -> None:
        """The streamed messages of the loop tick at tick_us (the boat is at that time)."""
        for msgid in self.streams.send_at(tick_us):
            m = self._msg(msgid)
            if m is not None:
                self.outbox.append(m)
        self.counters["telemetry_skipped"] = self.streams.skipped

    def reported_xy(self) -> tuple[float, float]:
        x, y = self.nav_xy()
        sigma = self.emu.gps_noise_m
        if sigma > 0:
            x += self.rng.gauss(0.0, sigma)
            y += self.rng.gauss(0.0, sigma)
        return x, y

    def time_boot_ms(self) -> int:
        return (self._now_us() // 1000) & 0xFFFFFFFF

    def base_mode(self) -> int:
        b = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        if self.mode in MANUAL_INPUT_MODES:
            b |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if self.mode in AUTOPILOT_MODES:
            b |= M.MAV_MODE_FLAG_GUIDED_ENABLED
        if self.armed:
            b |= M.MAV_MODE_FLAG_SAFETY_ARMED
        return b

    def system_status(self) -> int:
        if self.fs_triggered or self.ekf_failsafe or self.ekf_unusable:  # GCS_MAVLINK_Rover::vehicle_system_status
            return M.MAV_STATE_CRITICAL
        if self.mode == HOLD:
            return M.MAV_STATE_STANDBY
        return M.MAV_STATE_ACTIVE

    def _msg(self, msgid: int):
        """Build one message of this id from the current state, or None if it has nothing to say."""
        fn = _BUILDERS.get(msgid)
        return fn(self) if fn else None

    def _b_heartbeat(self):
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_SURFACE_BOAT, M.MAV_AUTOPILOT_ARDUPILOTMEGA, self.base_mode(),
                                           self.mode, self.system_status(), 3)

    def _b_global_position(self):
        hdg = enu_rad_to_hdg_cdeg(self.hull.heading_rad)
        if self.ekf_origin_xy is None:
            return M.MAVLink_global_position_int_message(self.time_boot_ms(), 0, 0, 0, 0, 0, 0, 0, hdg)
        x, y = self.reported_xy()
        lat, lon = self.frame.to_global(x, y)
        ve, vn = self.model.ground_velocity()
        return M.MAVLink_global_position_int_message(self.time_boot_ms(), int(round(lat)), int(round(lon)), 0, 0,
                                                     _i16(vn * 100), _i16(ve * 100), 0, hdg)

    def _b_local_position(self):
        if self.ekf_origin_xy is None:
            return None
        x, y = self.reported_xy()
        ox, oy = self.ekf_origin_xy
        ve, vn = self.model.ground_velocity()
        return M.MAVLink_local_position_ned_message(self.time_boot_ms(), y - oy, x - ox, 0.0, vn, ve, 0.0)

    def _b_attitude(self):
        yaw = enu_to_compass_rad(self.hull.heading_rad)
        roll, pitch = self.model.roll_pitch()
        return M.MAVLink_attitude_message(self.time_boot_ms(), roll, pitch, yaw, 0.0, 0.0, -self.hull.yaw_rate_rps)

    def _b_gps_raw(self):
        ve, vn = self.model.ground_velocity()
        if not self.gps_fix:
            return M.MAVLink_gps_raw_int_message(int(self.t * 1e6), M.GPS_FIX_TYPE_NO_FIX, 0, 0, 0, 65535, 65535,
                                                 0, 65535, 0)
        x, y = self.reported_xy()
        lat, lon = self.frame.to_global(x, y)
        cog = int(round(math.degrees(math.atan2(ve, vn)) * 100)) % 36000
        return M.MAVLink_gps_raw_int_message(int(self.t * 1e6), M.GPS_FIX_TYPE_3D_FIX, int(round(lat)), int(round(lon)),
                                             0, 121, 200, int(math.hypot(ve, vn) * 100), cog, 10)

    def _b_ekf_status(self):
        """NavEKF3_core::send_status_report: the filter's flags and its normalised innovation test ratios
        (what Rover's EKF check compares with FS_EKF_THRESH: the ekf-fail fault's variance). Before the
        EKF origin it has attitude and velocity but no absolute position (constant-position mode); the
        gps-jump fault is not a glitch to it (its position follows the offset fix)."""
        flags = (M.EKF_ATTITUDE | M.EKF_VELOCITY_HORIZ | M.EKF_VELOCITY_VERT | M.EKF_POS_HORIZ_REL
                 | M.EKF_PRED_POS_HORIZ_REL)
        if self.ekf_origin_xy is not None:
            flags |= M.EKF_POS_HORIZ_ABS | M.EKF_POS_VERT_ABS | M.EKF_PRED_POS_HORIZ_ABS
        else:
            flags |= M.EKF_CONST_POS_MODE
        v = self.faults.ekf_variance
        return M.MAVLink_ekf_status_report_message(flags, v, v, 0.0, v, 0.0, 0.0)

    def _b_sys_status(self):
        sensors = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
                   | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                   | M.MAV_SYS_STATUS_PREARM_CHECK)
        # GPS, AHRS and the pre-arm checks are healthy once the EKF has its origin (what a normal arm waits for)
        health = sensors if self.ekf_origin_xy is not None else \
            sensors & ~(M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_PREARM_CHECK)
        health |= M.MAV_SYS_STATUS_GEOFENCE  # no fence, no breach: ArduPilot reports it healthy
        return M.MAVLink_sys_status_message(sensors, sensors, health, 150, int(round(self.battery_v() * 1000)),
                                            int(BATTERY_CURRENT_A * 100), 90, 0, 0, 0, 0, 0, 0)

    def _b_system_time(self):
        return M.MAVLink_system_time_message(int(time.time() * 1e6), self.time_boot_ms())

    def _b_vfr_hud(self):
        ve, vn = self.model.ground_velocity()
        gs = math.hypot(ve, vn)
        hdg = enu_rad_to_hdg_cdeg(self.hull.heading_rad) // 100
        thr = self.model.throttle_pct(self.demand if self.armed else None)
        return M.MAVLink_vfr_hud_message(abs(self.hull.speed_mps), gs, hdg, thr, 0.0, 0.0)

    def _b_nav_controller(self):
        if self.mode not in AUTOPILOT_MODES:
            return None
        x, y = self.nav_xy()
        if self.guided_kind in ("heading", "turn_rate") and self.mode == GUIDED:
            nav = self.att_heading if self.guided_kind == "heading" else self.hull.heading_rad
            bearing = math.degrees(enu_to_compass_rad(nav))
            return M.MAVLink_nav_controller_output_message(0, 0, _i16(bearing), _i16(bearing), 0, 0,
                                                           self.att_speed - self.hull.speed_mps, 0)
        target = self.desired_location_xy()
        if target is None:
            return M.MAVLink_nav_controller_output_message(0, 0, 0, 0, 0, 0, 0, 0)
        dx, dy = target[0] - x, target[1] - y
        bearing = math.degrees(enu_to_compass_rad(math.atan2(dy, dx))) if (dx or dy) else 0.0
        dist = min(int(math.hypot(dx, dy)), 65535)
        nav = math.degrees(enu_to_compass_rad(self.demand.heading_rad)) if self.demand.heading_rad is not None else bearing
        return M.MAVLink_nav_controller_output_message(0, 0, _i16(nav), _i16(bearing), dist, 0,
                                                       self.demand.speed_mps - self.hull.speed_mps, 0)

    def _b_position_target(self):
        target = self.desired_location_xy()
        if target is None or self.mode not in AUTOPILOT_MODES:
            return None
        lat, lon = self.frame.to_global(*target)
        return M.MAVLink_position_target_global_int_message(self.time_boot_ms(), M.MAV_FRAME_GLOBAL,
                                                            POSITION_TARGET_TYPEMASK, int(round(lat)), int(round(lon)),
                                                            0.0, 0, 0, 0, 0, 0, 0, 0, 0)

    def _b_home(self):
        if self.home_xy is None:
            return None
        lat, lon = self.frame.to_global(*self.home_xy)
        return M.MAVLink_home_position_message(int(round(lat)), int(round(lon)), 0, 0.0, 0.0, 0.0,
                                               [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.t * 1e6))

    def _b_autopilot_version(self):
        major, minor, patch = FIRMWARE_VERSION
        sw = (major << 24) | (minor << 16) | (patch << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL
        uid = 0x5553_564C_0000 + self.sysid  # "USVL" + sysid: stable, distinct per boat
        return M.MAVLink_autopilot_version_message(AUTOPILOT_CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                                   0x1209, 0x5741, uid, [0] * 18)

    # ------------------------------------------------------------ status for the runner

    def status(self) -> dict:
        lat, lon = self.frame.to_global(self.hull.x_m, self.hull.y_m)
        return {
            "id": self.vessel_id, "sysid": self.sysid, "mode": MODE_NAMES.get(self.mode, str(self.mode)),
            "armed": self.armed, "x_m": round(self.hull.x_m, 3), "y_m": round(self.hull.y_m, 3),
            "heading_deg": round(math.degrees(self.hull.heading_rad), 2), "speed_mps": round(self.hull.speed_mps, 3),
            "lat_deg": lat * 1e-7, "lon_deg": lon * 1e-7, "gps_fix": self.gps_fix,
            "ekf_origin": self.ekf_origin_xy is not None, "gcs_failsafe": self.gcs_failsafe,
            "radio_failsafe": self.radio_failsafe, "battery_failsafe": self.battery_failsafe is not None,
            "ekf_failsafe": self.ekf_failsafe or self.ekf_unusable, "guided": self.guided_kind if self.mode == GUIDED else None,
            "distance_m": round(self.distance_m, 3), **self.counters,
        }


def _param_name(param_id) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode(errors="replace")
    return param_id.split("\x00", 1)[0]


def _i16(v: float) -> int:
    return max(-32768, min(32767, int(round(v))))


_HANDLERS = {
    "SET_MODE": Boat._on_set_mode,
    "COMMAND_LONG": Boat._on_command_long,
    "COMMAND_INT": Boat._on_command_int,
    "SET_POSITION_TARGET_GLOBAL_INT": Boat._on_position_target_global,
    "SET_POSITION_TARGET_LOCAL_NED": Boat._on_position_target_local,
    "PARAM_REQUEST_LIST": Boat._on_param_request_list,
    "PARAM_REQUEST_READ": Boat._on_param_request_read,
    "PARAM_SET": Boat._on_param_set,
    "REQUEST_DATA_STREAM": Boat._on_request_data_stream,
    "MISSION_REQUEST_LIST": Boat._on_mission_request_list,
}

_COMMANDS = {
    M.MAV_CMD_DO_SET_MODE: Boat._cmd_do_set_mode,
    M.MAV_CMD_COMPONENT_ARM_DISARM: Boat._cmd_arm_disarm,
    M.MAV_CMD_SET_MESSAGE_INTERVAL: Boat._cmd_set_message_interval,
    M.MAV_CMD_GET_MESSAGE_INTERVAL: Boat._cmd_get_message_interval,
    M.MAV_CMD_REQUEST_MESSAGE: Boat._cmd_request_message,
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: Boat._cmd_autopilot_capabilities,
    M.MAV_CMD_GET_HOME_POSITION: Boat._cmd_get_home,
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: Boat._cmd_rtl,
    M.MAV_CMD_DO_CHANGE_SPEED: Boat._cmd_change_speed,
    M.MAV_CMD_DO_REPOSITION: Boat._cmd_do_reposition,
}

_BUILDERS = {
    M.MAVLINK_MSG_ID_HEARTBEAT: Boat._b_heartbeat,
    M.MAVLINK_MSG_ID_SYS_STATUS: Boat._b_sys_status,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: Boat._b_ekf_status,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: Boat._b_system_time,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: Boat._b_gps_raw,
    M.MAVLINK_MSG_ID_ATTITUDE: Boat._b_attitude,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: Boat._b_local_position,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: Boat._b_global_position,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: Boat._b_nav_controller,
    M.MAVLINK_MSG_ID_VFR_HUD: Boat._b_vfr_hud,
    M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: Boat._b_position_target,
    M.MAVLINK_MSG_ID_HOME_POSITION: Boat._b_home,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: Boat._b_autopilot_version,
}
