"""The mission state machine (usvlink.mission): waypoints, arrival and stations, leader lost and
back, settling for --exit-at-goal, and a stall that ends the run, said once; then the stall through
the real service against scripted boats (exit 1, HOLD to every boat, the reason said once)."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

from test_service_rules import HOLD, MAV_CMD_DO_SET_MODE, serve_two_boats_in_process
from usvlink.mission import SETTLE_MAX_S, Mission
from usvlink.tick import FleetMember

OFFSETS = np.array([[-4.0, 4.0], [-4.0, -4.0]])  # two followers, 4 m astern, to either side


def mission(goals, station_keeping="position") -> Mission:
    return Mission([np.array(g, float) for g in goals], arrival_radius_m=2.0, station_keeping=station_keeping,
                   slot_offsets=OFFSETS)


def members() -> list:
    return [FleetMember(i, f"usv{i}", True, phase="active") for i in range(3)]


def test_waypoints_are_visited_goal_by_goal_then_the_stations_are_set_at_the_last():
    m, ms = mission([(10.0, 0.0), (20.0, 0.0)]), members()
    assert m.formation_runs() == [] and m.phase == "underway"
    assert m.leader_moved((5.0, 0.0), False, 1.0, ms) == [] and m.goal_index == 0
    assert m.leader_moved((8.5, 0.0), False, 2.0, ms) == ["waypoint 1 of 2 reached; next goal"]
    assert m.goal_index == 1 and not m.at_final_goal
    m.formation_heading = 0.0  # east
    assert m.leader_moved((15.0, 0.0), True, 3.0, ms) == ["leader at the goal: station keeping (position)"]
    assert m.at_final_goal and m.phase == "at-goal" and m.at_goal_t_s == 3.0
    assert ms[0].station_xy == (20.0, 0.0)
    assert np.allclose(ms[1].station_xy, (16.0, 4.0)) and np.allclose(ms[2].station_xy, (16.0, -4.0))


def test_the_stations_turn_with_the_planned_formation_heading():
    m, ms = mission([(0.0, 0.0)]), members()
    m.formation_heading = math.pi / 2  # north: astern is south, the first follower's left is west
    m.arrive(0.0, ms)
    assert np.allclose(ms[1].station_xy, (-4.0, -4.0)) and np.allclose(ms[2].station_xy, (4.0, -4.0))


def test_leader_lost_and_back_are_said_once_each():
    m = mission([(50.0, 0.0)])
    m.formation_runs()
    assert m.leader_lost() == ["leader lost: followers keep station where they are"]
    assert m.leader_lost() == [] and m.phase == "leader-lost"
    assert m.formation_runs() == ["leader back: formation resumes"] and m.phase == "underway"
    assert m.formation_runs() == []


def test_a_stall_ends_the_run_said_once():
    m = mission([(50.0, 0.0)])
    m.formation_runs()
    assert m.planned(False, None) == [] and m.stop_reason is None and m.exit_status == 0
    said = m.planned(True, "leader: no free path to the goal")
    assert len(said) == 1 and "leader: no free path to the goal" in said[0] and "HOLD" in said[0]
    assert m.phase == "stalled" and m.stop_reason == "planner stalled" and m.exit_status == 1
    assert m.planned(True, "leader: no free path to the goal") == []  # never again


def test_settled_with_position_station_keeping_needs_every_vessel_near_and_slow():
    m, ms = mission([(0.0, 0.0)]), members()
    assert not m.settled(ms, 100.0)  # not at the goal yet
    m.formation_heading = 0.0
    m.arrive(10.0, ms)
    for v in ms:
        v.xy, v.speed = v.station_xy, 0.1
    assert not m.settled(ms, 12.0)  # too soon after the arrival
    assert m.settled(ms, 13.5)
    ms[1].xy = (ms[1].station_xy[0] + 2.5, ms[1].station_xy[1])
    assert not m.settled(ms, 13.5)  # outside the arrival radius
    ms[1].xy, ms[1].speed = ms[1].station_xy, 0.8
    assert not m.settled(ms, 13.5)  # passing through its station is not there yet
    ms[1].phase = "hands-off"
    assert m.settled(ms, 13.5)  # a vessel not steered does not hold the others up
    ms[1].phase = "active"
    assert m.settled(ms, 10.0 + SETTLE_MAX_S + 0.1)  # at most a minute


def test_settled_with_a_station_mode_is_two_seconds_after_the_arrival():
    m, ms = mission([(0.0, 0.0)], station_keeping="loiter"), members()
    m.arrive(10.0, ms)
    assert not m.settled(ms, 11.9) and m.settled(ms, 12.1)


def test_the_leaders_process_decides_the_goal_and_heading():
    m, ms = mission([(10.0, 0.0), (20.0, 0.0)]), members()
    assert m.follow(1, 0.3, False, 5.0, ms) == [] and m.goal_index == 1 and m.formation_heading == 0.3
    assert m.follow(5, 0.3, True, 6.0, ms) == ["leader at the goal: station keeping (position)"]
    assert m.goal_index == 1 and m.at_final_goal
    assert m.follow(1, 0.3, True, 7.0, ms) == []  # arrived once


def test_a_stall_ends_the_service_run_with_hold_and_status_1_said_once(tmp_path, monkeypatch):
    """The planner reports a stall (here: its real result marked stalled from the 20th step): the
    service says so once, puts every boat in HOLD and exits 1 well before --max-duration-s."""
    from usvlink import planner

    calls = {"n": 0}
    real_step = planner.step

    def stalling_step(*a, **kw):
        calls["n"] += 1
        r = real_step(*a, **kw)
        return dataclasses.replace(r, stalled=True, stall_reason="leader: walled in") if calls["n"] >= 20 else r

    monkeypatch.setattr(planner, "step", stalling_step)
    rc, boats = serve_two_boats_in_process(tmp_path, 60.0)
    assert rc == 1 and calls["n"] == 20  # the run ended at the first stalled step
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stop_reason"] == "planner stalled" and summary["vessel_s"] < 30
    said = [e["event"] for e in summary["events"] if "walled in" in e["event"]]
    assert said == ["planner reports the leader stalled: leader: walled in; the run ends, HOLD to every vessel"]
    for b in boats:
        modes = [int(m.param2) for m in b.received("COMMAND_LONG") if m.command == MAV_CMD_DO_SET_MODE]
        assert modes[-1] == HOLD and b.mode == HOLD
    steps = [json.loads(x) for x in (tmp_path / "run" / "run.jsonl").read_text().splitlines()]
    assert sum(1 for s in steps if s.get("stalled")) == 1
