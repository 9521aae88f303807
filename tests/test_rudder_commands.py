"""A rudder boat's commands against what SITL's boat does with them: velocity targets led by the turn rate
the boat really makes (steering.rudder_response_per_s), and a boat held still kept off the rocks ahead of
its bow (usvlink.tick.hold_point)."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from usvlink.config import load_fleet
from usvlink.hull import hull_obstacle_clearance
from usvlink.planner.model import Obstacles
from usvlink.tick import (CREEP_MPS, HOLD_AHEAD_M, ROW, STOP_SPEED_MPS, FleetMember, TickSetup, clear_ahead_m,
                          hold_command, steer)

DATA = Path(__file__).resolve().parent / "data" / "replay"
ROCK = Obstacles(np.array([[3.0, 0.0]]), np.array([1.0]), np.zeros((1, 2)))
SITL_RESPONSE_PER_S = 0.93  # benchmarks/heading_response.py on 10 SITL cluttered runs, 0.3-0.7 m/s
ATC_STOP_SPEED = 0.1        # ArduRover's default, SITL's boats' (benchmarks/sitl_traces.py's parameters)


def rudder_setup(**steering) -> TickSetup:
    cfg = load_fleet(DATA / "fleet.yaml")
    cfg = dataclasses.replace(cfg, boat=dataclasses.replace(cfg.boat, steering="rudder"),
                              steering=dataclasses.replace(cfg.steering, **steering))
    return TickSetup.from_config(cfg)


def boat(xy=(0.0, 0.0), heading=0.0, speed=0.0) -> FleetMember:
    return FleetMember(0, "usv0", True, xy=xy, heading=heading, speed=speed, status=ROW, phase="active")


class Planned:
    """A planner result of one row: its velocity and the heading it turns towards."""

    def __init__(self, speed: float, course: float, wanted: float):
        self.velocities = np.array([[speed * math.cos(course), speed * math.sin(course)]])
        self.wanted_headings = np.array([wanted])


def turned_in_one_period(setup: TickSetup, response_per_s: float, planned_turn: float, speed=0.5) -> float:
    """A boat whose heading turns at ``response_per_s`` x the error of its velocity target (what SITL's
    boat does under ArduRover, to correlation 0.97), sent the target the service sends for a turn of
    ``planned_turn`` this period on the way to a heading 90 deg off."""
    m = boat(speed=speed)
    cmd = steer(setup, m, Planned(speed, planned_turn, math.pi / 2), 0)
    assert cmd[0] == "velocity" and math.isclose(math.hypot(cmd[1], cmd[2]), speed)
    heading, dt = 0.0, setup.params.dt_s / 100
    for _ in range(100):
        heading += response_per_s * (math.atan2(cmd[2], cmd[1]) - heading) * dt
    return heading


def test_led_by_the_measured_response_a_rudder_boat_turns_as_far_as_planned():
    setup = rudder_setup()
    assert setup.rudder_response_per_s == 1.0
    planned = 0.5 * setup.params.dt_s / setup.params.turn_radius_m  # a full turn at 0.5 m/s: 3.2 deg
    assert turned_in_one_period(setup, SITL_RESPONSE_PER_S, planned) == pytest.approx(planned, rel=0.1)
    # led for ATC_STR_ANG_P (2.0), as before, SITL's boat turned about half as far as planned
    by_p = rudder_setup(rudder_response_per_s=None)
    assert by_p.rudder_response_per_s == 2.0
    assert turned_in_one_period(by_p, SITL_RESPONSE_PER_S, planned) < 0.55 * planned


def test_clear_ahead_is_where_the_bow_meets_the_hard_margin():
    setup = rudder_setup()
    margin = setup.params.safety.hard_margin_m
    # bow 0.5 m ahead of the centre, rock edge at x = 2: the bow meets the margin at 1.5 - margin
    assert clear_ahead_m(setup, (0.0, 0.0), 0.0, ROCK, 3.0) == pytest.approx(1.5 - margin, abs=0.021)
    assert clear_ahead_m(setup, (0.0, 0.0), 0.0, ROCK, 1.0) == 1.0            # not within reach
    assert clear_ahead_m(setup, (0.0, 0.0), math.pi, ROCK, 3.0) == 3.0        # pointing away
    assert clear_ahead_m(setup, (1.5, 0.0), 0.0, ROCK, 3.0) == 0.0            # inside the margin already


def sitl_hold(cmd, v: float, dt: float, decel: float) -> float:
    """SITL's rudder boat's next forward speed under a hold command (benchmarks/sitl_traces.py): creeping is
    speed control, which brakes it (with reverse thrust) to 1 cm/s; a stop brakes it only above
    ATC_STOP_SPEED, overshooting into 8 cm/s astern, and below it cuts the throttle: the hull coasts on
    (drag 0.5 v^2 N on 2 kg)."""
    if cmd[0] == "velocity":
        return max(CREEP_MPS, v - decel * dt) if v > CREEP_MPS else min(CREEP_MPS, v + decel * dt)
    if v > ATC_STOP_SPEED:
        return max(-0.08, v - decel * dt)
    return v - 0.25 * v * abs(v) * dt


@pytest.mark.parametrize("bow_gap_m, speed", [(0.1, 0.09), (0.3, 0.09), (0.5, 0.5), (0.8, 1.0), (3.0, 0.3)])
def test_a_held_rudder_boat_comes_no_faster_than_creeping_at_the_rock_ahead(bow_gap_m, speed):
    """Held by the planner with its bow at a rock: its hold point is kept short of the rock, and a boat
    slower than ATC_STOP_SPEED is not told to stop (it would coast on: from 9 cm/s into the rock within
    a minute, emulated clutter5) but to creep, which brakes it. Closed loop for 60 s with SITL's answers."""
    setup = rudder_setup()
    x0 = 1.5 - bow_gap_m
    m = boat(xy=(x0, 0.0), speed=speed)
    dt, x, v = 0.1, x0, speed
    gaps, past0 = [], None
    for _ in range(600):
        m.xy, m.speed = (x, 0.0), abs(v)
        cmd = hold_command(setup, m, ROCK)
        past0 = x0 - m.hold_xy[0] if past0 is None else past0
        assert cmd in (("stop",), ("velocity", CREEP_MPS, 0.0))
        v = sitl_hold(cmd, v, dt, setup.brake_decel_mps2)
        x += v * dt
        gaps.append(float(hull_obstacle_clearance([(x, 0.0)], [0.0], 1.0, 0.8, ROCK.centres, ROCK.radii)[0, 0]))
    # at most its run-out and 60 s of creeping nearer than it was
    assert min(gaps) >= bow_gap_m - setup.run_out_m(speed) - 60 * (CREEP_MPS + 1e-3)
    assert m.hold_xy[0] <= x0 + setup.run_out_m(speed) + 1e-9   # never held farther than it would stop
    # (SITL's boat is never held still: creeping, it gains 0-2 cm/s on its hold point, docs/emulator.md)
    assert -0.1 <= x - m.hold_xy[0] <= max(past0, HOLD_AHEAD_M) + 60 * (CREEP_MPS + 1e-3)


def test_a_slow_boat_past_its_hold_point_creeps_and_a_fast_one_is_stopped():
    setup = rudder_setup()
    m = boat(xy=(0.0, 0.0), speed=0.0)
    hold_command(setup, m, Obstacles.empty())                  # hold point where it is
    m.xy = (HOLD_AHEAD_M + 0.1, 0.0)
    for speed, want in ((0.05, "velocity"), (STOP_SPEED_MPS, "velocity"), (0.3, "stop")):
        m.speed = speed
        assert hold_command(setup, m, Obstacles.empty())[0] == want, speed


def test_without_obstacles_the_hold_point_is_the_stopping_point():
    setup = rudder_setup()
    m = boat(speed=1.0)
    assert hold_command(setup, m, Obstacles.empty())[0] == "velocity"
    assert m.hold_xy == pytest.approx((setup.run_out_m(1.0), 0.0))


def test_under_way_a_rudder_boats_target_leads_its_heading_by_at_most_35_deg():
    """Led up to 90 deg at speed, followers of the demo fleet on SITL weaved (46-98 deg and back in 5 s)."""
    from usvlink.tick import UNDERWAY_LEAD_RAD
    setup = rudder_setup()
    for speed, turn in ((2.0, math.radians(7.5)), (1.0, math.radians(6.0)), (0.5, math.radians(3.2))):
        cmd = steer(setup, boat(speed=speed), Planned(speed, turn, math.pi), 0)
        assert turn < abs(math.atan2(cmd[2], cmd[1])) <= UNDERWAY_LEAD_RAD + 1e-9
