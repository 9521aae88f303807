"""The autopilot's own word on the boat (usvlink.autopilot): the steering kind from its servo
functions, where its parameters and the config disagree; the link asks for them once the boat's
heartbeat is heard (a tiny pymavlink boat over loopback), and the emulator answers as ArduRover's
boats are set up (rudder: 26/70, skid: 73/74)."""
from __future__ import annotations

import dataclasses
import select
import time
from pathlib import Path

from conftest import free_port
from mavboat import TinyBoat
from test_link_mavlink import make_link
from usvlink import autopilot
from usvlink.config import load_fleet
from usvlink.mavlink.wire import mavlink

REPLAY = Path(__file__).resolve().parent / "data" / "replay" / "fleet.yaml"
RUDDER = {"SERVO1_FUNCTION": 26.0, "SERVO3_FUNCTION": 70.0, "TURN_RADIUS": 0.9, "WP_SPEED": 2.0,
          "LOIT_RADIUS": 2.0, "ATC_STR_ANG_P": 2.0}


def test_the_steering_kind_comes_from_the_servo_functions():
    assert autopilot.steering_kind(RUDDER) == "rudder"
    assert autopilot.steering_kind({"SERVO1_FUNCTION": 73.0, "SERVO3_FUNCTION": 74.0}) == "skid"
    assert autopilot.steering_kind({"SERVO1_FUNCTION": 73.0}) is None  # one thruster said: not yet known
    assert autopilot.steering_kind({}) is None


def test_a_config_that_agrees_with_the_autopilot_gets_no_word():
    cfg = load_fleet(REPLAY)
    cfg = dataclasses.replace(cfg, boat=dataclasses.replace(cfg.boat, steering="rudder"))
    assert autopilot.disagreements(cfg, RUDDER) == []
    assert autopilot.summary(RUDDER) == ("rudder steering, TURN_RADIUS 0.9 m, WP_SPEED 2 m/s, LOIT_RADIUS 2 m, "
                                         "ATC_STR_ANG_P 2")


def test_each_disagreement_is_said():
    cfg = load_fleet(REPLAY)  # skid, turn radius 0.9 m, 2.0 m/s followers, ATC_STR_ANG_P 2.0
    said = autopilot.disagreements(cfg, {**RUDDER, "WP_SPEED": 1.5, "ATC_STR_ANG_P": 2.5})
    assert said[0] == ("the autopilot drives a rudder boat (SERVO1_FUNCTION 26, SERVO3_FUNCTION 70); the config "
                       "plans boat.steering skid")
    assert "WP_SPEED 1.5 m/s caps every velocity target below the 2 m/s the config plans" in said
    assert "ATC_STR_ANG_P 2.5 on the autopilot; headings are led for steering.atc_str_ang_p 2" in said
    rudder = dataclasses.replace(cfg, boat=dataclasses.replace(cfg.boat, steering="rudder"))
    assert autopilot.disagreements(rudder, {**RUDDER, "TURN_RADIUS": 2.0}) == [
        "TURN_RADIUS 2 m on the autopilot; the config plans boat.turn_radius_m 0.9"]


def test_the_link_asks_once_the_heartbeat_is_heard_and_keeps_what_it_is_told():
    port = free_port()
    boat = TinyBoat(port)
    link = make_link(port)
    try:
        link.send_heartbeat()
        boat.recv_all()
        link.poll()
        assert not [m for m in boat.recv_all(0.2) if m.get_type() == "PARAM_REQUEST_READ"]  # no heartbeat yet
        boat.heartbeat()
        end = time.monotonic() + 2.0
        while link.heartbeat_rx is None and time.monotonic() < end:
            if select.select([link.fileno()], [], [], 0.05)[0]:
                link.on_readable()
        link.poll()
        asked = [m for m in boat.recv_all(0.3) if m.get_type() == "PARAM_REQUEST_READ"]
        names = {m.param_id.rstrip("\x00") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\x00")
                 for m in asked}
        assert names == set(autopilot.PARAMS_ASKED) and all(m.target_system == 1 for m in asked)
        # and its firmware (MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION), said as ArduPilot says it
        req = [m for m in boat.received if m.get_type() == "COMMAND_LONG" and m.command == 512]
        assert req and int(req[-1].param1) == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        boat.send(boat.mav.autopilot_version_encode(0, (4 << 24) | (7 << 16) | (0 << 8) | 0, 0, 0, 0,
                                                    [0] * 8, [0] * 8, [0] * 8, 0, 0, 0, [0] * 18))
        for name in ("SERVO1_FUNCTION", "SERVO3_FUNCTION", "TURN_RADIUS"):
            boat.send(boat.mav.param_value_encode(name.encode(), RUDDER[name], mavlink.MAV_PARAM_TYPE_REAL32, 3, 0))
        boat.send(boat.mav.param_value_encode(b"FS_ACTION", 2.0, mavlink.MAV_PARAM_TYPE_INT8, 3, 0))  # not asked
        end = time.monotonic() + 2.0
        while len(link.autopilot_params) < 3 and time.monotonic() < end:
            if select.select([link.fileno()], [], [], 0.05)[0]:
                link.on_readable()
        assert link.autopilot_params == {k: RUDDER[k] for k in ("SERVO1_FUNCTION", "SERVO3_FUNCTION", "TURN_RADIUS")}
        assert link.firmware == "4.7.0-dev"
        # the rest is asked again a command timeout later, at most three rounds in all
        rounds = 1
        for _ in range(5):
            link._param_next_ask = 0.0
            link.poll()
            again = [m for m in boat.recv_all(0.2) if m.get_type() == "PARAM_REQUEST_READ"]
            if again:
                rounds += 1
                assert {m.param_id.rstrip("\x00") for m in again} == set(autopilot.PARAMS_ASKED) - set(link.autopilot_params)
        assert rounds == 3
    finally:
        link.close()
        boat.close()


def test_the_emulators_boats_answer_with_their_hulls_servo_functions():
    from usvlink_sim.params import ParamTable
    assert autopilot.steering_kind({n: ParamTable(model="rudder")[n] for n in ("SERVO1_FUNCTION", "SERVO3_FUNCTION")}) == "rudder"
    for model in ("skid", "kinematic"):
        t = ParamTable(model=model)
        assert autopilot.steering_kind({n: t[n] for n in ("SERVO1_FUNCTION", "SERVO3_FUNCTION")}) == "skid"
