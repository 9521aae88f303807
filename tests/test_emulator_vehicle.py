"""The emulated boat as a pure state machine on explicit sim time (no sockets)."""
from __future__ import annotations

import math

import pytest

from usvlink.config import ConfigError, DriftConfig, EmulatorConfig, MotionConfig
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import mavlink as M

from usvlink_sim.faults import ActiveFaults
from usvlink_sim.motion import Demand, HullState, step
from usvlink_sim.params import ParamTable
from emulator_harness import statustexts
from usvlink_sim.vehicle import GUIDED, HOLD, LOITER, MANUAL, RTL, Boat, BoatSetup

FRAME = LocalFrame.from_degrees(-35.363261, 149.165230)
FAST = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0)


class Gcs:
    """Builds messages as a ground station (sysid 255) would, for Boat.receive."""

    def __init__(self):
        self.mav = M.MAVLink(None, 255, 190)

    def decode(self, msg):
        return self.mav.decode(bytearray(msg.pack(self.mav)))

    def cmd(self, command, *p):
        p = list(p) + [0.0] * (7 - len(p))
        return self.decode(M.MAVLink_command_long_message(1, 1, command, 0, *p))

    def heartbeat(self):
        return self.decode(M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def target(self, mask, lat=0, lon=0, vn=0.0, ve=0.0, yaw=0.0, yaw_rate=0.0, frame=M.MAV_FRAME_GLOBAL_INT):
        return self.decode(M.MAVLink_set_position_target_global_int_message(
            0, 1, 1, frame, mask, lat, lon, 0, vn, ve, 0, 0, 0, 0, yaw, yaw_rate))


def ready_boat(emu=FAST, armed=True, mode=GUIDED, **setup):
    b = Boat(BoatSetup("b", 1, **setup), FRAME, emu)
    b.advance(emu.boot_delay_s + emu.gps_fix_delay_s + emu.ekf_origin_delay_s + 0.1)
    if armed:
        assert b.arm(force=False)
    if mode is not None:
        assert b.set_mode(mode)
    b.outbox.clear()
    return b


def run(b: Boat, seconds: float, every: float | None = None, msg=None):
    """Advance; if msg and every are given, the client re-sends msg every `every` seconds."""
    end = b.t + seconds
    while b.t < end - 1e-9:
        h = min(every or 0.1, end - b.t)
        if msg is not None:
            b.receive(msg, b.t)
        b.advance(b.t + h)


def acks(b: Boat):
    out = [m for m in b.outbox if m.get_type() == "COMMAND_ACK"]
    return out


def texts(b: Boat):
    return statustexts(b.outbox)


# ---------------------------------------------------------------- motion model

def test_surge_accelerates_within_limit_and_caps_speed():
    m = MotionConfig(max_speed_mps=2.0, accel_mps2=0.5)
    s = HullState(0, 0, 0)
    step(s, Demand(5.0, heading_rad=0.0), m, (0, 0), 1.0)
    assert s.speed_mps == pytest.approx(0.5)
    step(s, Demand(5.0, heading_rad=0.0), m, (0, 0), 10.0)
    assert s.speed_mps == pytest.approx(2.0)


def test_turn_rate_is_limited_and_lags():
    m = MotionConfig(max_turn_rate_dps=30.0, yaw_time_constant_s=0.5, heading_gain=10.0)
    s = HullState(0, 0, 0)
    step(s, Demand(0.0, heading_rad=math.pi / 2), m, (0, 0), 0.05)
    assert 0 < s.yaw_rate_rps < math.radians(30) * 0.2  # first-order lag: not at the limit yet
    step(s, Demand(0.0, heading_rad=math.pi), m, (0, 0), 3.0)
    assert s.yaw_rate_rps <= math.radians(30) + 1e-12
    assert s.heading_rad < math.radians(30) * 3.0 + 1e-9  # never faster than the limit


def test_turn_takes_the_short_way_across_pi():
    s = HullState(0, 0, math.radians(170))
    step(s, Demand(0.0, heading_rad=math.radians(-170)), MotionConfig(), (0, 0), 0.5)
    assert s.yaw_rate_rps > 0  # counter-clockwise through 180, not back through 0


def test_current_drifts_a_stopped_hull():
    s = HullState(0, 0, 0)
    step(s, Demand(), MotionConfig(), (0.2, -0.1), 10.0)
    assert (s.x_m, s.y_m) == pytest.approx((2.0, -1.0))


# ---------------------------------------------------------------- start-up, arming, modes

def test_startup_silence_then_no_fix_then_origin():
    b = Boat(BoatSetup("b", 1, 10.0, 0.0), FRAME, FAST)
    # it boots on a tick of its main loop, up to boot_spread_s before boot_delay_s, never after
    assert FAST.boot_delay_s - FAST.boot_spread_s - 0.02 < b.boot_s <= FAST.boot_delay_s
    b.advance(b.boot_s - 0.001)
    assert not b.booted and b.outbox == []
    b.advance(0.6)
    hb = [m for m in b.outbox if m.get_type() == "HEARTBEAT"]
    assert hb and hb[0].custom_mode == MANUAL and hb[0].type == M.MAV_TYPE_SURFACE_BOAT
    gpi = [m for m in b.outbox if m.get_type() == "GLOBAL_POSITION_INT"]
    assert gpi and gpi[0].lat == 0 and gpi[0].lon == 0
    g = Gcs()
    b.receive(g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), b.t)
    assert acks(b)[-1].result == M.MAV_RESULT_FAILED
    assert any(t.startswith("Arm: ") for t in texts(b))
    b.receive(g.cmd(M.MAV_CMD_DO_SET_MODE, 1, GUIDED), b.t)
    assert acks(b)[-1].result == M.MAV_RESULT_FAILED  # GUIDED needs a position
    b.outbox.clear()
    b.advance(3.0)
    gpi = [m for m in b.outbox if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    lat, lon = FRAME.to_global(10.0, 0.0)
    assert (gpi.lat, gpi.lon) == (round(lat), round(lon))
    assert any(m.get_type() == "HOME_POSITION" for m in b.outbox)
    b.receive(g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1), b.t)
    assert acks(b)[-1].result == M.MAV_RESULT_ACCEPTED and b.armed


def test_forced_arm_before_origin_is_ekf_failsafe_and_ignores_position_targets():
    b = Boat(BoatSetup("b", 1), FRAME, FAST)
    b.advance(0.6)
    g = Gcs()
    b.receive(g.cmd(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196), b.t)
    assert acks(b)[-1].result == M.MAV_RESULT_ACCEPTED and b.armed
    assert "EKF failsafe" in texts(b)
    b.advance(3.0)
    assert b.set_mode(GUIDED)
    lat, lon = FRAME.to_global(20.0, 0.0)
    run(b, 5.0, 0.5, g.target(3580, round(lat), round(lon)))
    assert b.guided_kind != "wp" and b.hull.x_m < 0.5
    assert b.system_status() == M.MAV_STATE_CRITICAL


def test_base_mode_bits_follow_mode_and_arming():
    b = ready_boat(armed=False, mode=None)
    assert b.base_mode() == 1 | 64  # MANUAL, disarmed
    b.arm(False)
    b.set_mode(GUIDED)
    assert b.base_mode() == 1 | 8 | 128
    b.set_mode(HOLD)
    assert b.base_mode() == 1 | 128 and b.system_status() == M.MAV_STATE_STANDBY


def test_set_mode_ack_uses_command_11_and_refuses_unknown_or_unemulated():
    b = ready_boat(mode=None)
    g = Gcs()
    b.receive(g.decode(M.MAVLink_set_mode_message(1, 1, LOITER)), b.t)
    assert acks(b)[-1].command == 11 and acks(b)[-1].result == M.MAV_RESULT_ACCEPTED and b.mode == LOITER
    for bad in (10, 99):  # AUTO (not emulated), no such mode
        b.receive(g.cmd(M.MAV_CMD_DO_SET_MODE, 1, bad), b.t)
        assert acks(b)[-1].result == M.MAV_RESULT_FAILED and b.mode == LOITER
    b.receive(g.cmd(M.MAV_CMD_DO_SET_MODE, 1, 12), b.t)  # SMART_RTL, behaves as RTL
    assert acks(b)[-1].result == M.MAV_RESULT_ACCEPTED and b.mode == 12


# ---------------------------------------------------------------- GUIDED

def test_velocity_target_moves_along_it_then_times_out_and_loiters():
    b = ready_boat()
    g = Gcs()
    run(b, 6.0, 0.1, g.target(0x0DC7, vn=1.0, ve=0.0))  # north at 1 m/s
    assert b.hull.y_m > 3.0 and abs(b.hull.x_m) < 0.6
    assert b.hull.speed_mps == pytest.approx(1.0, abs=0.05)
    b.outbox.clear()
    run(b, 2.9)
    assert "target not received last 3secs, stopping" not in texts(b)
    run(b, 0.3)
    assert "target not received last 3secs, stopping" in texts(b)
    run(b, 5.0)
    assert abs(b.hull.speed_mps) < 0.05 and b.guided_kind == "loiter"


def test_after_a_velocity_timeout_it_loiters_against_current_not_just_stops():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         drift=DriftConfig(current_east_mps=0.3))
    b = ready_boat(emu)
    run(b, 4.0, 0.1, Gcs().target(3559, vn=1.0))  # north, then silence
    run(b, 8.0)  # GUID_TIMEOUT, braking
    assert b.guided_kind == "loiter" and b.mode == GUIDED
    x0, y0 = b.hull.x_m, b.hull.y_m
    worst = 0.0
    for _ in range(60):  # a stopped hull would drift 18 m east in this minute
        run(b, 1.0)
        worst = max(worst, math.hypot(b.hull.x_m - x0, b.hull.y_m - y0))
    assert worst <= 2.0 + 0.3  # LOIT_RADIUS, as the position-target hold


def test_velocity_speed_capped_at_wp_speed():
    b = ready_boat()
    run(b, 8.0, 0.1, Gcs().target(3559, vn=0.0, ve=9.0))
    assert b.hull.speed_mps == pytest.approx(2.0, abs=0.01)  # WP_SPEED default


@pytest.mark.parametrize("mask,kind,moving", [
    (2535, "heading", True),      # velocity + yaw
    (1511, "turn_rate", True),    # velocity + yaw rate
    (0x9FF, "heading", False),    # yaw only: turn on the spot (skid steering), speed 0
    (0x5FF, "turn_rate", False),  # yaw rate only
])
def test_yaw_and_yaw_rate_targets(mask, kind, moving):
    b = ready_boat(heading_rad=math.pi / 2)  # starts pointing north
    msg = Gcs().target(mask, vn=1.0, yaw=math.pi / 2, yaw_rate=0.2)  # compass east, 0.2 rad/s clockwise
    run(b, 4.0, 0.1, msg)
    assert b.guided_kind == kind
    if kind == "heading":
        assert b.hull.heading_rad == pytest.approx(0.0, abs=0.05)  # compass east = ENU 0
    else:
        assert b.hull.yaw_rate_rps == pytest.approx(-0.2, abs=0.02)
    assert (b.hull.speed_mps > 0.5) == moving
    b.outbox.clear()
    run(b, 3.5)  # these time out like velocity targets
    assert "target not received last 3secs, stopping" in texts(b) and b.guided_kind == "loiter"


def test_a_zero_velocity_target_turns_the_boat_north():
    """Rover takes a velocity target's course as atan2(vy, vx): for a zero vector that is 0, north. A
    client holding a boat still must send a heading-only target instead (the fleet service does)."""
    b = ready_boat(heading_rad=0.0)  # pointing east
    run(b, 4.0, 0.1, Gcs().target(3559, vn=0.0, ve=0.0))
    assert b.hull.heading_rad == pytest.approx(math.pi / 2, abs=0.05) and abs(b.hull.speed_mps) < 0.05


def test_position_target_arrives_reports_once_and_loiters_without_timeout():
    b = ready_boat()
    lat, lon = FRAME.to_global(0.0, 15.0)
    msg = Gcs().target(3580, round(lat), round(lon))
    reached = []
    for _ in range(40):  # the client re-sends the same target at 2 Hz for 20 s
        b.receive(msg, b.t)
        b.advance(b.t + 0.5)
        reached += [m for m in b.outbox if m.get_type() == "MISSION_ITEM_REACHED"]
        b.outbox.clear()
    assert len(reached) == 1
    assert math.hypot(b.hull.x_m, b.hull.y_m - 15.0) <= 2.0
    run(b, 30.0)
    assert b.guided_kind == "wp" and math.hypot(b.hull.x_m, b.hull.y_m - 15.0) <= 2.0 + 0.2


def test_position_target_held_against_current_within_loiter_radius():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         drift=DriftConfig(current_east_mps=0.3))
    b = ready_boat(emu)
    lat, lon = FRAME.to_global(5.0, 5.0)
    b.receive(Gcs().target(3580, round(lat), round(lon)), b.t)
    run(b, 120.0)
    assert math.hypot(b.hull.x_m - 5.0, b.hull.y_m - 5.0) <= 2.0 + 0.3


def test_target_without_acc_ignore_is_refused_with_statustext():
    b = ready_boat()
    b.receive(Gcs().target(0b000000111000 | 0b111, vn=1.0), b.t)  # bits 6, 7 clear
    assert "Ignoring SET_POSITION_TARGET_GLOBAL_INT; set ACC_IGNORE in mask" in texts(b)
    run(b, 2.0)
    assert b.hull.speed_mps == 0.0


def test_targets_outside_guided_are_ignored():
    b = ready_boat(mode=HOLD)
    run(b, 3.0, 0.1, Gcs().target(3559, vn=1.0))
    assert b.hull.speed_mps == 0.0 and b.counters["targets_ignored"] > 0


def test_local_ned_position_target_is_relative_to_ekf_origin():
    b = ready_boat(x_m=100.0, y_m=0.0)
    g = Gcs()
    msg = g.decode(M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_LOCAL_NED, 3580,
                                                                   10.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0))
    b.receive(msg, b.t)
    run(b, 20.0)
    assert b.hull.x_m == pytest.approx(100.0, abs=2.5) and b.hull.y_m == pytest.approx(10.0, abs=2.5)


def test_do_reposition_switches_to_guided_and_drives():
    b = ready_boat(mode=HOLD)
    lat, lon = FRAME.to_global(-8.0, 0.0)
    g = Gcs()
    b.receive(g.decode(M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0,
                                                     -1, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, 0,
                                                     round(lat), round(lon), 0)), b.t)
    assert acks(b)[-1].result == M.MAV_RESULT_ACCEPTED and b.mode == GUIDED
    run(b, 20.0)
    assert math.hypot(b.hull.x_m + 8.0, b.hull.y_m) <= 2.0


def test_rtl_returns_to_launch_point():
    b = ready_boat()
    run(b, 5.0, 0.1, Gcs().target(3559, vn=0.0, ve=2.0))
    assert b.hull.x_m > 5
    assert b.set_mode(RTL)
    run(b, 40.0)
    assert math.hypot(b.hull.x_m, b.hull.y_m) <= 2.5


# ---------------------------------------------------------------- failsafe, faults, params

def test_gcs_failsafe_holds_and_stays_in_hold_when_heartbeats_return():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0, params={"FS_GCS_ENABLE": 1})
    b = ready_boat(emu)
    g = Gcs()
    run(b, 10.0, 1.0, g.heartbeat())  # the last one 1 s before the end
    assert b.mode == GUIDED  # heartbeats at 1 Hz keep it alive
    run(b, 5.3)  # FS_GCS_TIMEOUT 5 s + FS_TIMEOUT 1.5 s after the last heartbeat
    assert b.mode == GUIDED and not b.gcs_failsafe
    run(b, 0.4)
    # Rover's failsafe_trigger names the failsafe after its first caller to see FS_TIMEOUT run out: with
    # FS_THR_ENABLE (the default) that is read_radio, which runs first and five times as often as
    # gcs_failsafe_check; the clearance is named by the event that goes off last, ours
    assert b.mode == HOLD and b.gcs_failsafe and not b.radio_failsafe and texts(b) == ["Radio Failsafe"]
    assert b.system_status() == M.MAV_STATE_CRITICAL
    b.outbox.clear()
    run(b, 3.0, 1.0, g.heartbeat())
    assert not b.gcs_failsafe and b.mode == HOLD and texts(b) == ["GCS Failsafe Cleared"]
    assert b.system_status() == M.MAV_STATE_STANDBY


def test_gcs_failsafe_says_gcs_without_the_radio_failsafe():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         params={"FS_GCS_ENABLE": 1, "FS_THR_ENABLE": 0})
    b = ready_boat(emu)
    b.receive(Gcs().heartbeat(), b.t)
    run(b, 7.0)
    assert b.mode == HOLD and texts(b) == ["GCS Failsafe"]


def test_radio_failsafe_holds_is_critical_and_stays_in_hold_when_cleared():
    """rc-loss: the throttle event; FS_TIMEOUT (1.5 s) later "Radio Failsafe" and FS_ACTION's HOLD,
    CRITICAL while it lasts; "Radio Failsafe Cleared" when RC is back, and it stays in HOLD."""
    b = ready_boat()
    b.faults = ActiveFaults(rc_lost=True)
    run(b, 1.4)
    assert b.mode == GUIDED and not b.radio_failsafe and b.system_status() == M.MAV_STATE_ACTIVE
    run(b, 0.3)
    assert b.mode == HOLD and b.radio_failsafe and not b.gcs_failsafe and texts(b) == ["Radio Failsafe"]
    assert b.system_status() == M.MAV_STATE_CRITICAL and b.status()["radio_failsafe"]
    b.outbox.clear()
    run(b, 5.0)
    assert b.mode == HOLD and b.system_status() == M.MAV_STATE_CRITICAL and texts(b) == []
    b.faults = ActiveFaults()
    run(b, 0.2)
    assert texts(b) == ["Radio Failsafe Cleared"] and not b.radio_failsafe
    run(b, 5.0)
    assert b.mode == HOLD and b.system_status() == M.MAV_STATE_STANDBY  # stays: the pilot must take it back


def test_radio_failsafe_fs_action_rtl_and_disabled():
    b = ready_boat(EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                                  params={"FS_ACTION": 1}))
    b.faults = ActiveFaults(rc_lost=True)
    run(b, 2.0)
    assert b.mode == RTL and b.radio_failsafe
    b = ready_boat(EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                                  params={"FS_THR_ENABLE": 0}))
    b.faults = ActiveFaults(rc_lost=True)
    run(b, 5.0)
    assert b.mode == GUIDED and texts(b) == [] and b.system_status() == M.MAV_STATE_ACTIVE
    b = ready_boat(mode=HOLD)  # already stopped: nothing to do (Rover ignores failsafes in HOLD)
    b.faults = ActiveFaults(rc_lost=True)
    run(b, 5.0)
    assert texts(b) == [] and b.system_status() == M.MAV_STATE_STANDBY


def test_radio_loss_during_a_gcs_failsafe_clears_silently_with_ours():
    """One trigger for both events (failsafe.triggered): RC lost while the GCS failsafe has acted says
    nothing; our heartbeats back, the GCS event goes off with the radio one still on: no clearance
    text, not CRITICAL, still in HOLD; asked for GUIDED it gets it, and the radio failsafe acts at once."""
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0, params={"FS_GCS_ENABLE": 1})
    b = ready_boat(emu)
    g = Gcs()
    b.receive(g.heartbeat(), b.t)
    run(b, 7.0)
    assert b.gcs_failsafe and b.mode == HOLD
    b.faults = ActiveFaults(rc_lost=True)
    run(b, 0.5)
    b.outbox.clear()
    run(b, 2.0, 1.0, g.heartbeat())
    assert texts(b) == [] and b.mode == HOLD and b.system_status() == M.MAV_STATE_STANDBY
    assert b.set_mode(GUIDED)
    run(b, 0.1)
    assert b.mode == HOLD and b.radio_failsafe and texts(b) == ["Radio Failsafe"]


def test_battery_failsafe_after_batt_low_timer_latched_not_critical():
    """battery-low: below BATT_LOW_VOLT for more than BATT_LOW_TIMER, "Battery 1 is low <V>V used <mAh>
    mAh" and BATT_FS_LOW_ACT (here HOLD); never cleared, never CRITICAL; nothing while disarmed."""
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         params={"BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 2})
    b = ready_boat(emu, armed=False, mode=None)
    b.faults = ActiveFaults(battery_v=10.2)
    run(b, 15.0)
    assert texts(b) == [] and b.battery_failsafe is None  # disarmed: the monitor does not act
    assert b.arm(force=False) and b.set_mode(GUIDED)
    b.outbox.clear()
    run(b, 9.9)
    assert b.mode == GUIDED and texts(b) == []
    run(b, 0.3)
    [text] = texts(b)
    assert text.startswith("Battery 1 is low 10.20V used ") and text.endswith(" mAh") and b.mode == HOLD
    assert b.system_status() == M.MAV_STATE_STANDBY and b.status()["battery_failsafe"]
    sys_status = b._msg(M.MAVLINK_MSG_ID_SYS_STATUS)
    assert sys_status.voltage_battery == 10200
    b.faults = ActiveFaults()
    b.set_mode(GUIDED)
    b.outbox.clear()
    run(b, 20.0)
    assert b.mode == GUIDED and texts(b) == [] and b.battery_failsafe is not None  # latched: said once


def test_battery_failsafe_default_is_off_and_disarm_action():
    b = ready_boat()  # BATT_LOW_VOLT 0: Rover's default, no voltage failsafe
    b.faults = ActiveFaults(battery_v=3.0)
    run(b, 20.0)
    assert texts(b) == [] and b.mode == GUIDED
    b = ready_boat(EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                                  params={"BATT_LOW_VOLT": 10.5, "BATT_FS_LOW_ACT": 5, "BATT_LOW_TIMER": 2}))
    b.faults = ActiveFaults(battery_v=10.0)
    run(b, 2.5)
    assert not b.armed and b.mode == GUIDED and "Throttle disarmed" in texts(b)


def test_gcs_failsafe_does_not_act_in_hold_and_fs_action_rtl():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         params={"FS_GCS_ENABLE": 1, "FS_ACTION": 1})
    b = ready_boat(emu, mode=HOLD)
    b.receive(Gcs().heartbeat(), b.t)
    run(b, 10.0)
    assert b.mode == HOLD and not b.gcs_failsafe  # already stopped: nothing to do
    b.set_mode(GUIDED)
    run(b, 2.0)
    assert b.mode == RTL and b.gcs_failsafe


def test_heartbeats_from_another_sysid_do_not_count():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         params={"FS_GCS_ENABLE": 1, "MAV_GCS_SYSID": 200})
    b = ready_boat(emu)
    b.last_gcs_heartbeat = b.t
    run(b, 8.0, 1.0, Gcs().heartbeat())  # sysid 255, not 200
    assert b.mode == HOLD


def test_gps_jump_moves_the_belief_and_the_hull_compensates():
    b = ready_boat()
    lat, lon = FRAME.to_global(0.0, 0.0)
    b.receive(Gcs().target(3580, round(lat), round(lon)), b.t)
    b.faults = ActiveFaults(gps_offset_ne=(10.0, 0.0))
    run(b, 30.0)
    assert b.hull.y_m == pytest.approx(-10.0, abs=2.5)  # it believes it is 10 m north, so it drives south


def test_param_aliases_share_one_value_and_bad_names_are_config_errors():
    t = ParamTable({"MAV_GCS_SYSID": 77})
    assert t["SYSID_MYGCS"] == 77 and t["MAV_GCS_SYSID"] == 77
    assert t.set("SYSID_MYGCS", 9) == "SYSID_MYGCS" and t["MAV_GCS_SYSID"] == 9
    assert t.set("WP_SPEED", float("nan")) is None
    with pytest.raises(ConfigError) as e:
        ParamTable({"WPSPEED": 1})
    assert e.value.path == "emulator.params.WPSPEED"


def test_wp_speed_param_set_changes_cruise():
    b = ready_boat()
    g = Gcs()
    b.receive(g.decode(M.MAVLink_param_set_message(1, 1, b"WP_SPEED", 1.0, M.MAV_PARAM_TYPE_REAL32)), b.t)
    pv = [m for m in b.outbox if m.get_type() == "PARAM_VALUE"][-1]
    assert pv.param_id == "WP_SPEED" and pv.param_value == 1.0
    lat, lon = FRAME.to_global(40.0, 0.0)
    b.receive(g.target(3580, round(lat), round(lon)), b.t)
    run(b, 10.0)
    assert b.hull.speed_mps == pytest.approx(1.0, abs=0.05)


def test_gps_noise_scatters_reports_around_the_hull():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0, gps_noise_m=1.0)
    b = ready_boat(emu, armed=False, mode=None)
    pts = [b.reported_xy() for _ in range(400)]
    xs = [p[0] for p in pts]
    mean = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - mean) ** 2 for x in xs) / len(xs))
    assert abs(mean) < 0.2 and 0.8 < sd < 1.2
    assert (b.hull.x_m, b.hull.y_m) == (0.0, 0.0)


def test_wind_drifts_by_windage():
    emu = EmulatorConfig(boot_delay_s=0.5, gps_fix_delay_s=1.0, ekf_origin_delay_s=1.0,
                         drift=DriftConfig(wind_north_mps=10.0, windage=0.05))
    b = ready_boat(emu, mode=HOLD)
    y0 = b.hull.y_m
    run(b, 10.0)
    assert b.hull.y_m - y0 == pytest.approx(5.0, rel=0.01)


from hypothesis import given, settings, strategies as st  # noqa: E402

angles = st.floats(-10.0, 10.0)


@settings(max_examples=200, deadline=None)
@given(heading=angles, target=angles, speed=st.floats(-3.0, 3.0), demand=st.floats(-10.0, 10.0),
       rate=st.floats(-2.0, 2.0), dt=st.floats(0.001, 0.5))
def test_motion_limits_hold_for_any_state_and_demand(heading, target, speed, demand, rate, dt):
    m = MotionConfig(max_speed_mps=3.0, accel_mps2=1.0, decel_mps2=1.5, max_turn_rate_dps=60.0)
    s = HullState(0.0, 0.0, heading, speed_mps=speed, yaw_rate_rps=max(-1.0, min(1.0, rate)))
    v0 = s.speed_mps
    step(s, Demand(demand, heading_rad=target), m, (0.0, 0.0), dt)
    assert abs(s.yaw_rate_rps) <= math.radians(60.0) + 1e-12
    assert -math.pi < s.heading_rad <= math.pi
    assert abs(s.speed_mps) <= 3.0 + 1e-12
    assert abs(s.speed_mps - v0) <= 1.5 * dt + 1e-9
    assert math.hypot(s.x_m, s.y_m) <= 3.0 * dt + 1e-9


# ---------------------------------------------------------------- streams on the main loop (sim/streams.py)

from usvlink_sim.streams import N_BUCKETS, LoopStreams, interval_ms_from_us  # noqa: E402

GPI_ID, ATT_ID, HB_ID = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_HEARTBEAT


def _run(s: LoopStreams, until_us: int) -> list[tuple[int, int]]:
    """(tick us, msgid) of everything sent up to until_us."""
    out = []
    while (t := s.next_send_us()) is not None and t <= until_us:
        out += [(t, m) for m in s.send_at(t)]
    return out


def test_streams_share_a_bucket_per_interval_and_start_their_clock_at_the_request():
    s = LoopStreams(50, 7_300)  # ticks at 7.3 ms + k x 20 ms
    s.set_interval(GPI_ID, 100, 1_000_000)
    s.set_interval(ATT_ID, 100, 1_004_000)  # joins GPI's bucket: its clock, not its own
    sent = _run(s, 2_000_000)
    assert {t for t, _ in sent if _ == GPI_ID} == {t for t, _ in sent if _ == ATT_ID}
    first = min(t for t, _ in sent)
    assert first == 1_107_300  # the first tick at least 100 ms after the bucket started
    assert all((t - 7_300) % 20_000 == 0 for t, _ in sent)
    s.set_interval(ATT_ID, 200, 2_000_000)  # moved to a bucket of its own
    sent = _run(s, 3_000_000)
    assert len([1 for _, m in sent if m == GPI_ID]) == 10
    assert [t for t, m in sent if m == ATT_ID] == [2_207_300, 2_407_300, 2_607_300, 2_807_300]
    s.set_interval(ATT_ID, 0, 3_000_000)
    assert s.interval_ms(ATT_ID) == 0 and len(s.buckets) == 1


def test_streams_intervals_as_ardupilot_keeps_them():
    assert [interval_ms_from_us(us) for us in (100_000, 33_333, 999, 7e7)] == [100, 33, 1, 60_000]
    s = LoopStreams(50, 0)
    assert s.set_interval(GPI_ID, 10, 0) == 25  # no faster than 0.8 x the loop rate
    assert LoopStreams(400, 0).set_interval(GPI_ID, 1, 0) == 3
    for i in range(N_BUCKETS):  # all buckets taken: an eleventh interval joins the closest
        s.set_interval(1000 + i, 100 + 10 * i, 0)
    s.set_interval(2000, 104, 0)
    assert s.interval_ms(2000) == 100 and len(s.buckets) == N_BUCKETS
    s.set_interval(HB_ID, 1000, 0)  # HEARTBEAT keeps its own clock, outside the buckets
    assert s.interval_ms(HB_ID) == 1000 and len(s.buckets) == N_BUCKETS


def test_streams_hold_the_long_run_rate_and_do_not_catch_up_a_backlog():
    s = LoopStreams(50, 3_000)
    s.set_interval(ATT_ID, 33, 0)
    sent = [t for t, _ in _run(s, 10_003_000)]
    assert len(sent) == 10_000 // 33  # 30.3 Hz, ArduPilot's rate for a 30 Hz request, no drift
    assert {b - a for a, b in zip(sent, sent[1:])} == {20_000, 40_000}
    late = s.next_send_us() + 1_000_000  # the loop did not run for a second
    assert s.send_at(late) == [ATT_ID]  # one, not thirty
    assert s.skipped >= 29
    assert s.next_send_us() == late + 40_000  # and the clock restarts from that tick
    s.push(GPI_ID, late + 1)
    assert s.next_send_us() == late + 20_000 and s.send_at(late + 20_000) == [GPI_ID]


def test_boats_of_different_seeds_have_their_own_loop_phase_and_boot():
    boats = [Boat(BoatSetup(f"b{i}", i + 1), FRAME, FAST, seed=1000 + i) for i in range(4)]
    assert len({b.streams.phase_us for b in boats}) == 4
    assert len({b.boot_s for b in boats}) > 1
    again = Boat(BoatSetup("b0", 1), FRAME, FAST, seed=1000)
    assert (again.streams.phase_us, again.boot_s) == (boats[0].streams.phase_us, boats[0].boot_s)
    b = boats[0]
    assert (round(b.boot_s * 1e6) - b.streams.phase_us) % b.streams.period_us == 0  # boots on a tick
    b.advance(b.boot_s)
    assert [m.get_type() for m in b.outbox][:1] == ["HEARTBEAT"]  # heard at once
