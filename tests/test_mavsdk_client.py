"""A real ground-station client, MAVSDK-Python 4.x (native library, offline), drives a boat
served by a real `usvlink emulate` process: connect, see mode and position, arm, go to a
point (GUIDED), drive by velocity, HOLD, disarm."""
from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO, free_port
from emulator_harness import wait_for_boat

mavsdk = pytest.importorskip("mavsdk")  # a declared test dependency: missing means a broken install
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action  # noqa: E402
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


def test_mavsdk_sees_and_drives_an_emulated_boat(tmp_path):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "usvlink.cli", "emulate", "--boats", "1", "--base-port", str(port),
         f"--home={HOME[0]},{HOME[1]}", "--speedup", "2", "--quiet", "--out", str(tmp_path)],
        cwd=REPO, stderr=subprocess.PIPE, text=True)
    wait_for_boat(port)  # start the boat first, as with SITL
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(f"udpout://127.0.0.1:{port}")
        system = m.first_autopilot(10.0)
        assert system is not None and system.is_connected()
        tel, act, off = Telemetry(system), Action(system), Offboard(system)
        assert tel.flight_mode() == FlightMode.MANUAL
        pos = wait_for(lambda: (p := tel.position()).latitude_deg and math.isfinite(p.latitude_deg) and p, 10,
                       "a position fix (lat = lon = 0 until the EKF origin)")
        assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx(HOME, abs=1e-6)
        wait_for(lambda: _try(act.arm), 10, "a normal arm (after the EKF origin)")
        wait_for(tel.armed, 3, "armed in the heartbeat")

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

        act.hold()
        wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 3, "HOLD")
        act.disarm()
        wait_for(lambda: not tel.armed(), 3, "disarmed")
    finally:
        m.destroy()
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode == 0, proc.stderr.read()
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
