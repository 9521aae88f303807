"""planner: safe with real boats' motion: rudder boats that cannot turn without way on, followers
that carry their slot's motion (feed forward), a formation heading that turns at a followable rate."""
from __future__ import annotations

import math

import numpy as np
import pytest

from usvlink.config import BoatConfig, FormationConfig, GainsConfig, LimitsConfig, SafetyConfig, SlotConfig
from usvlink.planner import FleetState, Obstacles, step
from usvlink.planner.formation import world_slots
from usvlink.planner.paper import wrap_angle
from usvlink.planner.params import build_params
from usvlink.planner.safety import _rudder_candidates, motion_filter

LIMITS = LimitsConfig(leader_speed_mps=1.5, follower_max_speed_mps=2.0, max_turn_rate_dps=75.0)
DT = 0.1
RUDDER = BoatConfig(steering="rudder", turn_radius_m=0.9, steerage_speed_mps=0.5)
TRIANGLE = FormationConfig(slots=(SlotConfig(bearing_deg=240.0, distance_m=6.0),
                                  SlotConfig(bearing_deg=300.0, distance_m=6.0)))


def params(boat=RUDDER, formation=TRIANGLE, n=3, **safety):
    return build_params(dt_s=DT, limits=LIMITS, gains=GainsConfig(influence_m=4.0), boat=boat,
                        formation=formation, n_boats=n, safety=SafetyConfig(brake_decel_mps2=1.0, **safety))


def test_params_know_the_steering_kind():
    assert params().rudder and params().turn_radius_m == 0.9 and params().steerage_speed_mps == 0.5
    skid = params(boat=BoatConfig())
    assert not skid.rudder and skid.turn_radius_m == 0.0


def _turn_ok(h0, h1, v, p) -> bool:
    return abs(float(wrap_angle(h1 - h0))) <= min(p.max_turn_rad, abs(v) * DT / p.turn_radius_m) + 1e-9


def test_a_rudder_follower_facing_away_keeps_way_on_and_arcs_round_to_its_slot():
    # the leader parked at the goal; the follower 10 m ahead of its slot, pointing away from it: the
    # skid planner stops it and turns it on the spot, which a rudder boat cannot do
    p = params(formation=FormationConfig(slots=(SlotConfig(bearing_deg=270.0, distance_m=6.0),)), n=2)
    goal = np.zeros(2)
    slot = np.array([-6.0, 0.0])
    state = FleetState(np.array([[0.0, 0.0], [4.0, 5.0]]), np.array([0.0, 0.0]), np.zeros(2), 0.0)
    best = math.inf
    for _ in range(600):
        r = step("safe", p, state, goal, Obstacles.empty())
        v = float(np.hypot(*r.velocities[1]))
        d = float(np.hypot(*(state.positions[1] - slot)))
        if d > 1.0:  # on its way: never held still to turn
            assert v >= p.steerage_speed_mps - 1e-9, (d, v)
        assert _turn_ok(state.headings[1], r.state.headings[1], v, p)
        best = min(best, d)
        state = FleetState(r.state.positions, r.state.headings, np.hypot(*r.velocities.T), r.state.formation_heading,
                           r.state.memory)
    assert best < 0.5


def test_the_skid_planner_still_turns_on_the_spot():
    p = params(boat=BoatConfig(), formation=FormationConfig(slots=(SlotConfig(bearing_deg=270.0, distance_m=6.0),)), n=2)
    state = FleetState(np.array([[0.0, 0.0], [4.0, 5.0]]), np.array([0.0, 0.0]), np.zeros(2), 0.0)
    r = step("safe", p, state, np.zeros(2), Obstacles.empty())
    assert float(np.hypot(*r.velocities[1])) == 0.0
    assert abs(float(wrap_angle(r.state.headings[1]))) == pytest.approx(p.max_turn_rad)


def test_rudder_filter_candidates_turn_only_as_far_as_their_speed_allows():
    p = params()
    for h0, h1, v in [(0.0, 0.3, 2.0), (0.0, -0.3, 0.5), (1.0, 2.2, 0.2), (3.0, -3.0, 1.0)]:
        hs, vs = _rudder_candidates(h0, h1, v, p.max_turn_rad, DT, p.turn_radius_m)
        assert vs[-1] == 0.0 and hs[-1] == h0            # the fallback: stop straight ahead
        for h, s in zip(hs[1:], vs[1:]):
            assert _turn_ok(h0, h, s, p)
        lim = min(p.max_turn_rad, v * DT / p.turn_radius_m)  # the way out: the hardest turn both ways at speed
        turns = {round(float(wrap_angle(h - h0)), 9) for h, s in zip(hs, vs) if s == v}
        assert {round(lim, 9), round(-lim, 9)} <= turns


def test_the_rudder_filter_stops_straight_ahead_before_an_obstacle_rather_than_pivot():
    # a rudder boat heading at an obstacle with no room to arc away: the filter must not choose a turn
    # on the spot (which the skid filter may); it brakes straight, keeping the hard margin
    kw = dict(dt_s=DT, length_m=1.0, width_m=0.8, obstacle_centres=np.array([[3.0, 0.0]]),
              obstacle_radii=np.array([1.0]), obstacle_velocities=np.zeros((1, 2)), hard_margin_m=0.05,
              max_turn_rad=math.radians(7.5), max_speeds=np.array([2.0]), brake_decel_mps2=1.0,
              current_speeds=np.array([0.0]))
    rudder = motion_filter(np.zeros((1, 2)), np.zeros(1), turn_radius_m=0.9, **kw)
    r = rudder(np.array([0.0]), np.array([2.0]))
    assert r.limited[0]
    assert _turn_ok(0.0, r.headings[0], r.speeds[0], params())


def _run_straight(p, steps=400, lag_s=1.0, delay_steps=3):
    """The triangle driving east in open water, the followers 2 m behind their slots; each boat takes a
    command ``delay_steps`` late (telemetry age plus the autopilot's own loop) and its speed lags it
    (first order, ``lag_s``: a real boat's surge); headings as commanded. Every follower's slot error."""
    state = FleetState(np.array([[0.0, 0.0], [-5.0, 5.196], [-5.0, -5.196]]), np.zeros(3), np.full(3, 1.5), 0.0)
    speed = np.full(3, 1.5)
    queue = [np.full(3, 1.5)] * delay_steps
    errors = []
    for _ in range(steps):
        r = step("safe", p, state, np.array([1000.0, 0.0]), Obstacles.empty())
        queue.append(np.hypot(*r.velocities.T))
        speed = speed + (queue.pop(0) - speed) * (DT / lag_s)
        h = r.state.headings
        pos = state.positions + (speed * DT)[:, None] * np.column_stack([np.cos(h), np.sin(h)])
        state = FleetState(pos, h, speed, r.state.formation_heading, r.state.memory)
        errors.append(np.hypot(*(pos[1:] - world_slots(pos[0], 0.0, p.slot_offsets)).T))
    return np.array(errors)


def test_feed_forward_followers_keep_their_slot_on_a_boat_that_lags_its_command():
    plain = _run_straight(params(boat=BoatConfig()))
    ff = _run_straight(params(boat=BoatConfig(), slot_time_constant_s=1.5))
    rms_plain = float(np.sqrt((plain[200:] ** 2).mean()))
    rms_ff = float(np.sqrt((ff[200:] ** 2).mean()))
    # Eq 25 aims to land on the slot within one step: against a boat that answers late it surges round it
    assert rms_plain > 0.2
    # with the slot's own motion fed forward, and the error corrected over seconds, it settles in it
    assert rms_ff < 0.05


def test_the_formation_heading_turns_no_faster_than_configured():
    p = params(boat=BoatConfig(), formation_turn_rate_dps=5.0, slot_time_constant_s=1.5)
    state = FleetState(np.array([[0.0, 0.0], [-3.0, 5.196], [-3.0, -5.196]]), np.zeros(3), np.zeros(3), 0.0)
    goal = np.array([0.0, 200.0])  # 90 deg to port
    last = 0.0
    for _ in range(200):
        r = step("safe", p, state, goal, Obstacles.empty())
        theta = r.state.formation_heading
        assert abs(float(wrap_angle(theta - last))) <= math.radians(5.0) * DT + 1e-12
        last = theta
        state = FleetState(r.state.positions, r.state.headings, np.hypot(*r.velocities.T), theta, r.state.memory)
    assert abs(float(wrap_angle(last - math.pi / 2))) < math.radians(5.0)   # it got round all the same




def test_the_rudder_filter_keeps_room_to_turn_where_there_is_some():
    """Whatever a rudder boat is asked to do, from a pose where its turning circle clears the obstacles by
    the hard margin it ends the step at one where it still does (SITL's demo once held a rudder follower
    beside an obstacle with its bow past the edge: it could neither turn, with no way on, nor go ahead).
    Poses drawn where that room is tight (0.05-0.4 m): the filter without the rule lost it in 21 of 400."""
    from usvlink.hull import hull_circumradius
    from usvlink.planner.safety import turning_room
    centres, radii = np.array([[4.0, 0.0], [-1.0, 5.0]]), np.array([2.0, 1.5])
    rad = hull_circumradius(1.0, 0.8)
    rng = np.random.default_rng(1)
    tried = 0
    while tried < 400:
        x, y = rng.uniform(-3, 3, 2)
        h0 = float(rng.uniform(-math.pi, math.pi))
        pos = np.array([[x, y]])
        if not 0.05 <= turning_room(pos[0], h0, 0.9, rad, centres, radii) <= 0.4:
            continue
        tried += 1
        want, v, v_now = float(rng.uniform(-math.pi, math.pi)), float(rng.uniform(0, 2)), float(rng.uniform(0, 2))
        kw = dict(dt_s=DT, length_m=1.0, width_m=0.8, obstacle_centres=centres, obstacle_radii=radii,
                  obstacle_velocities=np.zeros((2, 2)), hard_margin_m=0.05, soft_margin_m=0.3,
                  max_turn_rad=math.radians(7.5), max_speeds=np.array([2.0]), brake_decel_mps2=1.0,
                  current_speeds=np.array([v_now]))
        turn = min(math.radians(7.5), v * DT / 0.9)
        h1 = h0 + max(-turn, min(turn, float(wrap_angle(want - h0))))
        r = motion_filter(pos, np.array([h0]), turn_radius_m=0.9, **kw)(np.array([h1]), np.array([v]))
        end = pos[0] + r.speeds[0] * DT * np.array([math.cos(r.headings[0]), math.sin(r.headings[0])])
        assert turning_room(end, r.headings[0], 0.9, rad, centres, radii) >= 0.05 - 1e-9, (x, y, h0, want, v)
