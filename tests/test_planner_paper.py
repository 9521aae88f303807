"""The paper planner (Eqs 9-14, 18-26, Algorithm 1): hand-computed steps, limits under
wrap-around (hypothesis), readings, stall report, slot ids, the planner registry."""
from __future__ import annotations

import dataclasses
import math
import sys
import types

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import usvlink.planner as planner
from usvlink.config import (BoatConfig, FormationConfig, GainsConfig, LimitsConfig, PaperReadingsConfig,
                            SlotConfig)
from usvlink.planner import FleetState, Obstacles, initial_state
from usvlink.planner.paper import PaperMemory, desired_heading, follower_speed, limit_turn, step, wrap_angle
from usvlink.planner.params import build_params

LIMITS = LimitsConfig(leader_speed_mps=0.1, follower_max_speed_mps=0.2, max_turn_rate_dps=15)
OMEGA = math.radians(15)


def params(slots=((270.0, 3.0),), readings=None, limits=LIMITS, dt_s=1.0):
    form = FormationConfig(slots=tuple(SlotConfig(bearing_deg=b, distance_m=d) for b, d in slots))
    return build_params(dt_s=dt_s, limits=limits, gains=GainsConfig(), boat=BoatConfig(), formation=form,
                        n_boats=len(slots) + 1, readings=readings)


angle = st.floats(-3 * math.pi, 3 * math.pi, allow_nan=False)


# ---------------------------------------------------------------- heading and turn limit

def test_heading_atan2_keeps_the_quadrant_arctan_loses_it():
    f = np.array([[-1.0, 0.0], [-1.0, -1.0], [0.0, 0.0]])
    cur = np.array([0.3, 0.3, 0.3])
    np.testing.assert_allclose(desired_heading(f, cur, "atan2"), [math.pi, -3 * math.pi / 4, 0.3])  # ERRATA 4, 14
    np.testing.assert_allclose(desired_heading(f, cur, "arctan"), [0.0, math.pi / 4, 0.3])
    assert desired_heading(np.array([0.0, -2.0]), 1.0, "atan2") == pytest.approx(-math.pi / 2)
    assert desired_heading(np.array([0.0, 0.0]), 1.0) == 1.0


def test_turn_limit_across_the_wrap_hand_computed():
    c, d = math.radians(179), math.radians(-179)
    assert limit_turn(c, d, OMEGA) == pytest.approx(d)                 # 2 deg through 180, not 358 back
    assert limit_turn(math.radians(170), math.radians(-150), OMEGA) == pytest.approx(math.radians(-175))
    assert limit_turn(math.radians(-170), math.radians(150), OMEGA) == pytest.approx(math.radians(175))
    # literal Eqs 12-13: always +omega when the error is large, even when -omega is shorter
    assert limit_turn(0.0, math.radians(-90), OMEGA, "literal") == pytest.approx(OMEGA)


@settings(max_examples=300, deadline=None)
@given(angle, angle, st.floats(0.01, 1.5))
def test_turn_limit_property(current, desired, omega):
    """ERRATA 5: at most omega per step, by the shortest way, landing on the target when within omega;
    the scalar (leader) and vector (followers) forms agree."""
    new = limit_turn(current, desired, omega)
    vec = limit_turn(np.array([current]), np.array([desired]), omega)[0]
    assert wrap_angle(new - vec) == pytest.approx(0.0, abs=1e-9)
    assert -math.pi < new <= math.pi
    err = float(wrap_angle(desired - current))
    turned = float(wrap_angle(new - current))
    assert abs(turned) <= omega + 1e-9
    if abs(err) <= omega:
        assert abs(float(wrap_angle(new - desired))) < 1e-9
    elif abs(abs(err) - math.pi) > 1e-9:
        assert turned == pytest.approx(math.copysign(omega, err), abs=1e-9)


def test_follower_speed_eq25():
    d = np.array([5.0, 0.2, 0.05, 0.0])
    np.testing.assert_allclose(follower_speed(d, 0.2, 1.0), [0.2, 0.2, 0.05, 0.0])
    np.testing.assert_allclose(follower_speed(d, 0.2, 0.5), [0.2, 0.2, 0.1, 0.0])          # ERRATA 15: d / dt
    np.testing.assert_allclose(follower_speed(d, 0.2, 0.5, "literal"), [0.2, 0.2, 0.05, 0.0])


# ---------------------------------------------------------------- one step by hand

def test_one_step_hand_computed():
    p = params()
    s = initial_state(p, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(s.positions, [[0, 0], [-3, 0]], atol=1e-12)
    r = step(p, s, np.array([10.0, 0.0]), Obstacles.empty())
    # Eq 14: the leader moves v_f dt along theta; Eq 15: the slot 3 m astern of it
    np.testing.assert_allclose(r.state.positions[0], [0.1, 0.0], atol=1e-12)
    np.testing.assert_allclose(r.slots, [[0.1, 0.0], [-2.9, 0.0]], atol=1e-12)
    # Eqs 23, 25, 26: d = 0.1 m < v_m dt, so the follower lands exactly on its slot
    np.testing.assert_allclose(r.state.positions[1], [-2.9, 0.0], atol=1e-12)
    np.testing.assert_allclose(r.state.speeds, [0.1, 0.1])
    np.testing.assert_allclose(r.velocities, [[0.1, 0.0], [0.1, 0.0]], atol=1e-12)
    assert r.in_slot.tolist() == [False, True] and not r.leader_at_goal
    assert r.reference.tolist() == ["goal", "slot"] and not r.repelled.any()
    np.testing.assert_allclose(r.forces["attraction"][0], [50.0, 0.0])          # Eq 2: 5 x 10 m
    np.testing.assert_allclose(r.forces["total"], r.forces["attraction"] + r.forces["repulsion"])


def test_leader_turns_at_most_omega_then_stops_at_goal():
    p = params()
    s = initial_state(p, 0.0, 0.0, 0.0)
    r = step(p, s, np.array([0.0, 10.0]), Obstacles.empty())        # goal due north: 90 deg to turn
    assert r.state.formation_heading == pytest.approx(OMEGA)
    np.testing.assert_allclose(r.state.positions[0], [0.1 * math.cos(OMEGA), 0.1 * math.sin(OMEGA)])
    # within one step of the goal (ERRATA 13): at goal, and it no longer moves
    s2 = FleetState(np.array([[0.0, 9.95], [0.0, 6.95]]), np.full(2, math.pi / 2), np.zeros(2), math.pi / 2)
    r2 = step(p, s2, np.array([0.0, 10.0]), Obstacles.empty())
    assert r2.leader_at_goal and r2.state.speeds[0] == 0
    np.testing.assert_allclose(r2.state.positions[0], [0.0, 9.95])


def test_repelled_follower_heads_for_the_goal_with_capped_attraction():
    """Eqs 17, 24 and ERRATA 10: within rho_0 of an obstacle edge the follower's reference is the goal."""
    p = params()
    s = FleetState(np.array([[0.0, 0.0], [-3.0, 0.0]]), np.zeros(2), np.zeros(2), 0.0)
    obs = Obstacles(np.array([[-3.0, 2.5]]), np.array([2.0]), np.zeros((1, 2)))   # edge 0.5 m north of F1
    goal = np.array([20.0, 0.0])
    r = step(p, s, goal, obs)
    assert r.repelled.tolist() == [False, True] and r.reference.tolist() == ["goal", "goal"]
    rep = r.forces["repulsion"][1]
    np.testing.assert_allclose(rep, [0.0, -20.0], atol=1e-9)                 # Eq 4 at rho = 0.5
    att = r.forces["attraction"][1]
    assert np.linalg.norm(att) == pytest.approx(20.0)                         # capped to a |F_rep|
    assert att[1] == pytest.approx(0.0) and att[0] > 0                        # towards the goal
    assert r.state.speeds[1] == pytest.approx(0.2)                            # Eq 24: far from the goal


def test_slot_ids_choose_the_slots():
    p = params(slots=((240.0, 3.0), (300.0, 3.0)))
    s = initial_state(p, 0.0, 0.0, 0.0, slot_ids=np.array([1]))
    np.testing.assert_allclose(s.positions[1], p.slot_offsets[1], atol=1e-12)
    r = step(p, s, np.array([10.0, 0.0]), Obstacles.empty(), slot_ids=np.array([1]))
    np.testing.assert_allclose(r.slots[1], r.state.positions[0] + p.slot_offsets[1], atol=1e-12)


def test_sequential_update_sees_earlier_followers_new_positions():
    p_sim = params(slots=((270.0, 3.0), (270.0, 3.6)))
    p_seq = dataclasses.replace(p_sim, readings=PaperReadingsConfig(follower_update="sequential"))
    s = FleetState(np.array([[0.0, 0.0], [-2.0, 0.0], [-2.9, 0.2]]), np.zeros(3), np.zeros(3), 0.0)
    a = step(p_sim, s, np.array([10.0, 0.0]), Obstacles.empty())
    b = step(p_seq, s, np.array([10.0, 0.0]), Obstacles.empty())
    np.testing.assert_allclose(a.state.positions[:2], b.state.positions[:2])   # leader and F1 alike
    assert not np.allclose(a.forces["repulsion"][2], b.forces["repulsion"][2])


def test_step_is_pure():
    p = params()
    s = initial_state(p, 0.0, 0.0, 0.3)
    before = (s.positions.copy(), s.headings.copy(), s.speeds.copy())
    r1 = step(p, s, np.array([10.0, 5.0]), Obstacles.empty())
    r2 = step(p, s, np.array([10.0, 5.0]), Obstacles.empty())
    np.testing.assert_array_equal(s.positions, before[0])
    np.testing.assert_array_equal(s.headings, before[1])
    np.testing.assert_array_equal(r1.state.positions, r2.state.positions)


# ---------------------------------------------------------------- limits never exceeded

@st.composite
def fleets(draw):
    n = draw(st.integers(1, 7))
    m = draw(st.integers(0, 6))
    coords = st.floats(-15, 15, allow_nan=False)
    pos = np.array([[draw(coords), draw(coords)] for _ in range(n)])
    heads = np.array([draw(angle) for _ in range(n)])
    centres = np.array([[draw(coords), draw(coords)] for _ in range(m)]).reshape(-1, 2)
    radii = np.array([draw(st.floats(0.3, 4.0)) for _ in range(m)])
    goal = np.array([draw(coords), draw(coords)])
    theta = draw(angle)
    readings = PaperReadingsConfig(follower_update=draw(st.sampled_from(["simultaneous", "sequential"])),
                                   repelled_by=draw(st.sampled_from(["obstacles", "obstacles-and-boats"])))
    dt = draw(st.sampled_from([0.1, 0.5, 1.0]))
    return n, pos, heads, theta, Obstacles(centres, radii, np.zeros((m, 2))), goal, readings, dt


@settings(max_examples=150, deadline=None)
@given(fleets())
def test_speed_and_turn_limits_never_exceeded(case):
    n, pos, heads, theta, obs, goal, readings, dt = case
    shape = FormationConfig(shape="wedge")
    p = build_params(dt_s=dt, limits=LIMITS, gains=GainsConfig(), boat=BoatConfig(), formation=shape,
                     n_boats=n, readings=readings)
    heads = heads.copy()
    heads[0] = theta
    s = FleetState(pos, heads, np.zeros(n), theta)
    for _ in range(3):
        r = step(p, s, goal, obs)
        moved = np.linalg.norm(r.state.positions - s.positions, axis=1)
        assert r.state.speeds[0] in (0.0, pytest.approx(0.1))
        assert np.all(r.state.speeds[1:] <= 0.2 + 1e-12) and np.all(r.state.speeds >= 0)
        assert np.all(moved <= r.state.speeds * dt + 1e-9)
        np.testing.assert_allclose(np.linalg.norm(r.velocities, axis=1), moved / dt, atol=1e-9)
        turn = np.abs(wrap_angle(r.state.headings - s.headings))
        assert np.all(turn <= OMEGA * dt + 1e-9)
        assert abs(wrap_angle(r.state.formation_heading - s.formation_heading)) <= OMEGA * dt + 1e-9
        s = r.state


# ---------------------------------------------------------------- stall report and registry

def test_paper_planner_reports_a_stall_it_cannot_escape():
    """Goal inside a ring of obstacles: the leader never gets closer, and the planner says so."""
    p = params()
    ring = np.linspace(0, 2 * math.pi, 12, endpoint=False)
    obs = Obstacles(np.column_stack([20 + 4 * np.cos(ring), 4 * np.sin(ring)]), np.full(12, 1.5), np.zeros((12, 2)))
    s = initial_state(p, 0.0, 0.0, 0.0)
    goal = np.array([20.0, 0.0])
    for i in range(2000):
        r = step(p, s, goal, obs)
        s = r.state
        if r.stalled:
            break
    assert r.stalled and "local minimum" in r.stall_reason and not r.leader_at_goal
    assert isinstance(s.memory, PaperMemory)


def test_registry_resolves_paper_and_safe_lazily(monkeypatch):
    assert planner.planner_step("paper") is step
    with pytest.raises(ValueError, match="unknown planner"):
        planner.planner_step("magic")
    calls = []
    fake = types.ModuleType("usvlink.planner.safe")
    fake.step = lambda *a: calls.append(a) or "ran"
    monkeypatch.setitem(sys.modules, "usvlink.planner.safe", fake)
    p = params()
    s = initial_state(p, 0, 0, 0)
    assert planner.step("safe", p, s, np.zeros(2), Obstacles.empty()) == "ran"
    assert calls and calls[0][0] is p and calls[0][4] is None


def test_obstacles_model():
    from usvlink.config import ObstacleConfig

    o = Obstacles.from_config((ObstacleConfig(x_m=1, y_m=2, radius_m=3, vx_mps=0.5),))
    assert len(o) == 1 and o.velocities.tolist() == [[0.5, 0.0]]
    both = o.concat(Obstacles.empty())
    assert len(both) == 1
    np.testing.assert_allclose(o.moved(2.0).centres, [[2.0, 2.0]])
    with pytest.raises(ValueError):
        Obstacles(np.zeros((2, 2)), np.zeros(1), np.zeros((2, 2)))
