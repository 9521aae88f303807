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
from usvlink.tick import CREEP_MPS, HOLD_AHEAD_M, ROW, FleetMember, TickSetup, clear_ahead_m, hold_command, steer

DATA = Path(__file__).resolve().parent / "data" / "replay"
ROCK = Obstacles(np.array([[3.0, 0.0]]), np.array([1.0]), np.zeros((1, 2)))
SITL_RESPONSE_PER_S = 0.93  # benchmarks/heading_response.py on 10 SITL cluttered runs, 0.3-0.7 m/s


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


@pytest.mark.parametrize("bow_gap_m, speed", [(0.05, 0.0), (0.2, 0.5), (0.6, 1.0), (3.0, 0.3)])
def test_a_held_rudder_boat_never_creeps_into_the_rock_ahead(bow_gap_m, speed):
    """Held by the planner with its bow at a rock, it used to creep on at 1 cm/s to 0.2 m past its stopping
    point: into the rock. Closed loop with SITL's answers (creep: on at 1 cm/s; stop: back off at 8 cm/s,
    its run-out first), its hull keeps the hard margin and stays within reach of its hold point."""
    setup = rudder_setup()
    margin = setup.params.safety.hard_margin_m
    x0 = 1.5 - bow_gap_m
    m = boat(xy=(x0, 0.0), speed=speed)
    dt, x, v = 0.1, x0, speed
    gaps = []
    for _ in range(3000):                      # 300 s
        m.xy, m.speed = (x, 0.0), abs(v)
        cmd = hold_command(setup, m, ROCK)
        if cmd[0] == "velocity":
            assert math.isclose(math.hypot(cmd[1], cmd[2]), CREEP_MPS)
            v = max(CREEP_MPS, v - setup.brake_decel_mps2 * dt) if v > CREEP_MPS else CREEP_MPS
        else:
            assert cmd == ("stop",)
            v = max(-0.08, v - setup.brake_decel_mps2 * dt)
        x += v * dt
        gaps.append(float(hull_obstacle_clearance([(x, 0.0)], [0.0], 1.0, 0.8, ROCK.centres, ROCK.radii)[0, 0]))
    assert min(gaps) >= min(margin, bow_gap_m) - 0.02
    hx = m.hold_xy[0]
    assert hx <= x0 + setup.run_out_m(speed) + 1e-9          # never held farther than it would stop
    assert -0.1 <= x - hx <= HOLD_AHEAD_M + 0.02              # and it is kept on its hold point


def test_without_obstacles_the_hold_point_is_the_stopping_point():
    setup = rudder_setup()
    m = boat(speed=1.0)
    assert hold_command(setup, m, Obstacles.empty())[0] == "velocity"
    assert m.hold_xy == pytest.approx((setup.run_out_m(1.0), 0.0))
