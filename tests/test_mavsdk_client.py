"""A real ground-station client, MAVSDK-Python 4.x (native library, offline), drives a boat
served by a real `usvlink emulate` process.

The done-when story: connect, see mode and position, arm, GUIDED, ONE velocity target (sent
through MAVSDK's raw MAVLink plugin, `mavlink_direct`, because MAVSDK's offboard API streams
setpoints and its stop switches to HOLD), which the boat follows and then drops after
GUID_TIMEOUT, stopping and loitering in GUIDED; a position target (MAVSDK's goto_location)
reached once and held; HOLD; disarm. A second test drives the boat with MAVSDK's offboard API."""
from __future__ import annotations

import contextlib
import json
import math
import threading
import time

import pytest

from conftest import free_port
from emulator_harness import start_emulator, stop_emulator, wait_for_boat

mavsdk = pytest.importorskip("mavsdk")  # a declared test dependency: missing means a broken install
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage  # noqa: E402
from mavsdk.plugins.offboard import Offboard, VelocityNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

from usvlink.geo import LocalFrame  # noqa: E402

HOME = (-35.363261, 149.165230)


def wait_for(pred, timeout: float, what: str):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@contextlib.contextmanager
def mavsdk_on_emulated_boat(tmp_path):
    """A real `usvlink emulate` process (one boat, speed-up 4) and a MAVSDK ground station connected to it;
    yields the MAVSDK System. The boat is started first, as with SITL; its exit must be clean."""
    port = free_port()
    proc = start_emulator("--boats", "1", "--base-port", str(port), f"--home={HOME[0]},{HOME[1]}",
                          "--speedup", "4", "--quiet", out=tmp_path)
    m = None
    try:
        wait_for_boat(port)
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = m.first_autopilot(10.0)
        assert system is not None and system.is_connected()
        assert Telemetry(system).flight_mode() == FlightMode.MANUAL
        yield system
    finally:
        if m is not None:
            m.destroy()
        stop_emulator(proc)


def arm_when_ready(act: Action, tel: Telemetry) -> None:
    """A normal arm, retried until the EKF origin is set (as a client must); never forced."""
    wait_for(lambda: _try(act.arm), 10, "a normal arm (after the EKF origin)")
    wait_for(tel.armed, 3, "armed in the heartbeat")


def hold_and_disarm(act: Action, tel: Telemetry) -> None:
    act.hold()
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 3, "HOLD")
    act.disarm()
    wait_for(lambda: not tel.armed(), 3, "disarmed")


def test_mavsdk_sees_and_drives_an_emulated_boat(tmp_path):
    """MAVSDK's own high-level API: goto_location, then offboard velocity setpoints (streamed by
    MAVSDK), whose stop() switches an ArduPilot vehicle to HOLD; the boat must stop either way."""
    with mavsdk_on_emulated_boat(tmp_path) as system:
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        pos = wait_for(lambda: (p := tel.position()).latitude_deg and math.isfinite(p.latitude_deg) and p, 10,
                       "a position fix (lat = lon = 0 until the EKF origin)")
        assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx(HOME, abs=1e-6)
        arm_when_ready(act, tel)

        frame = LocalFrame.from_degrees(*HOME)
        lat, lon = frame.to_global(0.0, 8.0)  # 8 m north
        act.goto_location(lat * 1e-7, lon * 1e-7, 0.0, 0.0)
        wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3, "GUIDED (MAVSDK shows OFFBOARD)")

        def north_m():
            p = tel.position()
            return frame.to_local(p.latitude_deg * 1e7, p.longitude_deg * 1e7)[1]

        wait_for(lambda: north_m() > 6.0, 15, "arrival at the goto point")

        off.set_velocity_ned(VelocityNedYaw(0.0, 1.5, 0.0, 90.0))
        off.start()
        east0 = frame.to_local(tel.position().latitude_deg * 1e7, tel.position().longitude_deg * 1e7)[0]
        wait_for(lambda: frame.to_local(tel.position().latitude_deg * 1e7,
                                        tel.position().longitude_deg * 1e7)[0] > east0 + 3.0, 10, "moving east")
        off.stop()  # MAVSDK switches an ArduPilot vehicle to HOLD itself; the boat must stop
        wait_for(lambda: math.hypot(tel.velocity_ned().north_m_s, tel.velocity_ned().east_m_s) < 0.1, 6,
                 "stopped")
        hold_and_disarm(act, tel)
    summary = json.loads((tmp_path / "emulator-summary.json").read_text())
    boat = summary["boats"][0]
    assert boat["final"]["mode"] == "HOLD" and not boat["final"]["armed"]
    assert boat["distance_m"] > 10.0 and summary["internal_errors"] == 0
    assert math.hypot(boat["final"]["x_m"], boat["final"]["y_m"] - 8.0) > 2.0  # it did leave the goto point


def _try(fn) -> bool:
    try:
        fn()
        return True
    except Exception:
        return False


GUIDED = 15  # Rover custom_mode
VELOCITY_ONLY = 3559  # type_mask 0x0DC7: vx, vy used; position, accelerations, yaw, yaw rate ignored


class BoatWatch:
    """What the boat tells MAVSDK, read through MAVSDK's raw MAVLink plugin: its clock (time_boot_ms,
    the sim clock), heartbeat modes, STATUSTEXTs and MISSION_ITEM_REACHED, each stamped with the boat
    time last seen. Callbacks run on MAVSDK threads, hence the lock."""

    def __init__(self, direct: MavlinkDirect, frame: LocalFrame):
        self.frame = frame
        self.lock = threading.Lock()
        self.t_ms: int | None = None
        self.fixes: list[tuple[int, float, float, float, float]] = []  # t_ms, x_m east, y_m north, vn, ve m/s
        self.modes: list[tuple[int | None, int]] = []
        self.texts: list[tuple[int | None, str]] = []
        self.reached: list[int | None] = []
        for name, fn in (("GLOBAL_POSITION_INT", self._fix), ("HEARTBEAT", self._heartbeat),
                         ("STATUSTEXT", self._text), ("MISSION_ITEM_REACHED", self._reached)):
            direct.subscribe_message(name, lambda msg, _ud, fn=fn: fn(json.loads(msg.fields_json)))

    def _fix(self, f: dict) -> None:
        with self.lock:
            self.t_ms = f["time_boot_ms"]
            if f["lat"] or f["lon"]:
                x, y = self.frame.to_local(f["lat"], f["lon"])
                self.fixes.append((f["time_boot_ms"], x, y, f["vx"] / 100, f["vy"] / 100))

    def _heartbeat(self, f: dict) -> None:
        with self.lock:
            self.modes.append((self.t_ms, f["custom_mode"]))

    def _text(self, f: dict) -> None:
        with self.lock:
            self.texts.append((self.t_ms, f["text"]))

    def _reached(self, f: dict) -> None:
        with self.lock:
            self.reached.append(self.t_ms)

    def now_ms(self) -> int:
        with self.lock:
            return self.t_ms

    def last_fix(self):
        with self.lock:
            return self.fixes[-1]

    def fixes_between(self, t0: int, t1: float = math.inf):
        with self.lock:
            return [f for f in self.fixes if t0 <= f[0] <= t1]

    def modes_since(self, t0: int) -> list[int]:
        with self.lock:
            return [m for t, m in self.modes if t is not None and t >= t0]

    def text_time(self, text: str) -> int | None:
        with self.lock:
            return next((t for t, s in self.texts if s == text), None)

    def wait_boat_ms(self, dt_ms: int, wall_timeout: float = 10.0) -> int:
        """Let dt_ms of boat time pass (the boat runs sped up; its clock is what its timeouts use)."""
        t0 = self.now_ms()
        return wait_for(lambda: (t := self.now_ms()) >= t0 + dt_ms and t, wall_timeout, f"{dt_ms} ms of boat time")


def test_mavsdk_done_when_story_one_velocity_target_times_out_in_guided(tmp_path):
    frame = LocalFrame.from_degrees(*HOME)
    with mavsdk_on_emulated_boat(tmp_path) as system:
        tel, act, direct = Telemetry(system), Action(system), MavlinkDirect(system)
        watch = BoatWatch(direct, frame)
        tel.set_rate_position(10.0)  # MAVSDK asks with SET_MESSAGE_INTERVAL: 10 Hz of boat time
        tel.set_rate_velocity_ned(10.0)
        wait_for(lambda: watch.fixes, 10, "a position fix")
        arm_when_ready(act, tel)

        # GUIDED by MAV_CMD_DO_SET_MODE, acknowledged
        ack = direct.send_command(MavlinkMessage(
            message_name="COMMAND_LONG", target_system_id=1, target_component_id=1,
            fields_json=json.dumps({"target_system": 1, "target_component": 1, "command": 176,
                                    "confirmation": 0, "param1": 1, "param2": GUIDED, "param3": 0,
                                    "param4": 0, "param5": 0, "param6": 0, "param7": 0})))
        assert json.loads(ack.fields_json)["result"] == 0  # MAV_RESULT_ACCEPTED
        wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3, "GUIDED (MAVSDK shows OFFBOARD)")
        t_guided = watch.now_ms()

        # ONE velocity target, north-east at 1.41 m/s; the boat starts facing east, so it must turn
        _, x0, y0, _, _ = watch.last_fix()
        t_sent = watch.now_ms()
        direct.send_message(MavlinkMessage(
            message_name="SET_POSITION_TARGET_GLOBAL_INT", target_system_id=1, target_component_id=1,
            fields_json=json.dumps({"time_boot_ms": 0, "target_system": 1, "target_component": 1,
                                    "coordinate_frame": 6, "type_mask": VELOCITY_ONLY, "lat_int": 0,
                                    "lon_int": 0, "alt": 0.0, "vx": 1.0, "vy": 1.0, "vz": 0.0, "afx": 0.0,
                                    "afy": 0.0, "afz": 0.0, "yaw": 0.0, "yaw_rate": 0.0})))

        def course_deg(v) -> float:
            return math.degrees(math.atan2(v.east_m_s, v.north_m_s))

        wait_for(lambda: (v := tel.velocity_ned()) and math.hypot(v.north_m_s, v.east_m_s) > 0.8
                     and abs(course_deg(v) - 45.0) < 20.0 and v, 10,
                     "MAVSDK telemetry: moving north-east at the target speed")
        text = "target not received last 3secs, stopping"
        t_text = wait_for(lambda: watch.text_time(text), 10, f"STATUSTEXT {text!r}")
        # GUID_TIMEOUT (3 s) of boat time after the one target: bounded below by when it was sent and
        # above by when the boat began to move (both read on the boat's clock, so load does not matter)
        t_moved = next(t for t, _, _, vn, ve in watch.fixes_between(t_sent) if vn or ve)
        assert t_text - t_sent >= 2900 and t_text - t_moved <= 3200, (t_sent, t_moved, t_text)
        wait_for(lambda: math.hypot(tel.velocity_ned().north_m_s, tel.velocity_ned().east_m_s) < 0.1, 10,
                 "MAVSDK telemetry: stopped")
        t_stopped, xs, ys, _, _ = next(f for f in watch.fixes_between(t_text) if math.hypot(f[3], f[4]) < 0.1)
        assert t_stopped - t_sent <= 6000  # timed out, then braked
        run = watch.fixes_between(t_sent, t_text)
        assert max(math.hypot(vn, ve) for _, _, _, vn, ve in run) > 1.2  # it drove at the target speed
        assert xs - x0 > 1.5 and ys - y0 > 1.5  # it went north-east
        # it loiters where it stopped, still in GUIDED, for longer than another GUID_TIMEOUT
        watch.wait_boat_ms(4000)
        held = watch.fixes_between(t_stopped)
        assert max(math.hypot(x - xs, y - ys) for _, x, y, _, _ in held) <= 2.0  # LOIT_RADIUS
        assert tel.flight_mode() == FlightMode.OFFBOARD
        assert set(watch.modes_since(t_guided)) == {GUIDED}  # no HOLD from the client, nor from the boat

        # a position target 10 m west of the stop: MAVSDK's goto_location; reached once, then held
        goal_x, goal_y = xs - 10.0, ys
        lat, lon = frame.to_global(goal_x, goal_y)
        t_goto = watch.now_ms()
        act.goto_location(lat * 1e-7, lon * 1e-7, 0.0, 0.0)
        wait_for(lambda: watch.reached, 15, "MISSION_ITEM_REACHED")
        t_reached = watch.reached[0]
        t_end = watch.wait_boat_ms(8000)  # > GUID_TIMEOUT: a position target never expires
        held = watch.fixes_between(t_reached)
        assert max(math.hypot(x - goal_x, y - goal_y) for _, x, y, _, _ in held) <= 2.5  # reached at WP_RADIUS
        settled = watch.fixes_between(t_end - 4000)
        assert all(math.hypot(x - goal_x, y - goal_y) <= 2.0 and math.hypot(vn, ve) < 0.1
                   for _, x, y, vn, ve in settled)  # then held inside LOIT_RADIUS, stopped
        assert len(watch.reached) == 1 and set(watch.modes_since(t_goto)) == {GUIDED}
        assert [s for _, s in watch.texts].count(text) == 1
        hold_and_disarm(act, tel)
    summary = json.loads((tmp_path / "emulator-summary.json").read_text())
    boat = summary["boats"][0]
    assert boat["final"]["mode"] == "HOLD" and not boat["final"]["armed"] and summary["internal_errors"] == 0

