"""A recorded `usvlink fleet` run replays through the tick function (usvlink.tick.control_tick) to the
same commands, tick by tick; and the tick's rules on small scenes (no process, no socket).

tests/data/replay/: a run of three emulated boats round one obstacle to a goal 21 m away
(`usvlink emulate` and `usvlink fleet --exit-at-goal` at 5x on fleet.yaml there), velocity,
led heading and station position targets in it."""
from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np

from usvlink.config import load_fleet
from usvlink.geo import LocalFrame
from usvlink.mission import Mission
from usvlink.recorder import logged_command
from usvlink.fleet_picture import mission_goals
from usvlink.tick import ROW, UNKNOWN, FleetMember, PlannerMemory, TickSetup, control_tick

DATA = Path(__file__).resolve().parent / "data" / "replay"


def mission_for(cfg, frame) -> Mission:
    return Mission.for_fleet(cfg, mission_goals(cfg.mission, frame), TickSetup.from_config(cfg).params.slot_offsets)


def read_log(path: Path):
    with gzip.open(path, "rt") as f:
        lines = [json.loads(x) for x in f]
    return lines[0], [s for s in lines if s["kind"] == "step"]


def test_a_recorded_run_replays_through_the_tick_to_the_same_commands():
    cfg = load_fleet(DATA / "fleet.yaml")
    header, steps = read_log(DATA / "run.jsonl.gz")
    frame = LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)
    setup, mission, memory = TickSetup.from_config(cfg), mission_for(cfg, frame), PlannerMemory()
    members = [FleetMember(i, vid, vid in header["own_vessels"]) for i, vid in enumerate(header["vessels"])]
    obstacles = np.array(header["obstacles"], float).reshape(-1, 5)
    replayed = kinds = 0
    seen = set()
    for s in steps:
        if s.get("obstacles") is not None:
            obstacles = np.array(s["obstacles"], float).reshape(-1, 5)
        if s["phase"] == "stopping":  # the shutdown's line: no tick
            continue
        for m in members:
            xy = s["positions"][m.index]
            m.xy = None if xy[0] is None else tuple(xy)
            if m.xy is not None:
                m.heading, m.speed = s["headings"][m.index], s["speeds"][m.index]
            m.status = s["status"][m.id]
            m.reach = s.get("reach", {}).get(m.id)
            if m.own:
                m.phase, m.vessel_t_s = s["phases"][m.id], s["vessel_t_s"][m.id]
        lost = sum(len(m.reach or (None,)) for m in members if m.status not in (ROW, UNKNOWN))
        ext = obstacles[:len(obstacles) - lost]  # the tick appends the lost vessels itself
        external = ([tuple(c) for c in ext[:, :2]], list(ext[:, 2]), [tuple(v) for v in ext[:, 3:5]])
        tr = control_tick(setup, mission, memory, members, external, s["t_s"], s.get("formation"))
        got = {k: logged_command(c) for k, c in tr.commands.items()}
        assert got == s["commands"], (s["i"], got, s["commands"])
        assert (mission.phase, mission.goal_index) == (s["phase"], s["goal_index"]), s["i"]
        logged_events = [e["event"] for e in s["events"]]
        assert all(e in logged_events for e in tr.events), (s["i"], tr.events, logged_events)
        replayed += 1
        seen |= {c[0] for c in got.values()}
        kinds += len(got)
    assert replayed > 200 and kinds > 500
    assert seen == {"velocity", "heading", "position"}  # every kind of command in the run replayed


def scene(cfg):
    frame = LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)
    members = [FleetMember(i, f"usv{i}", True, xy=xy, heading=math.pi / 4, status=ROW, phase="active",
                           vessel_t_s=10.0)
               for i, xy in enumerate([(0.0, 0.0), (-4.2, -4.2), (4.2, -4.2)])]
    return TickSetup.from_config(cfg), mission_for(cfg, frame), PlannerMemory(), members


def no_obstacles() -> tuple:
    return [], [], []


def test_steered_vessels_get_velocity_targets_and_a_lost_one_is_an_obstacle_where_it_is():
    cfg = load_fleet(DATA / "fleet.yaml")
    setup, mission, memory, members = scene(cfg)
    members[2].status = "hands-off"
    tr = control_tick(setup, mission, memory, members, no_obstacles(), 1.0)
    assert set(tr.commands) == {"usv0", "usv1"} and tr.commands["usv0"][0] == "velocity"
    assert [m.id for m in tr.rows] == ["usv0", "usv1"] and tr.lost == [members[2]]
    assert np.allclose(tr.obstacles.centres, [(4.2, -4.2)]) and tr.obstacles.radii[0] == setup.hull_radius_m
    assert mission.phase == "underway" and memory.row_ids == ("usv0", "usv1")


def test_without_the_leader_the_followers_hold_position_where_they_are_resent_once_a_second():
    cfg = load_fleet(DATA / "fleet.yaml")
    setup, mission, memory, members = scene(cfg)
    members[0].status = "stale"
    tr = control_tick(setup, mission, memory, members, no_obstacles(), 1.0)
    assert tr.commands == {"usv1": ("position", -4.2, -4.2), "usv2": ("position", 4.2, -4.2)}
    assert tr.events == ["leader lost: followers keep station where they are"] and tr.result is None
    for m in members[1:]:
        m.vessel_t_s += 0.5
    assert control_tick(setup, mission, memory, members, no_obstacles(), 1.5).commands == {}
    for m in members[1:]:
        m.vessel_t_s += 0.5
    assert set(control_tick(setup, mission, memory, members, no_obstacles(), 2.0).commands) == {"usv1", "usv2"}
    members[0].status = ROW
    tr = control_tick(setup, mission, memory, members, no_obstacles(), 2.1)
    assert tr.events == ["leader back: formation resumes"] and all(m.station_xy is None for m in members)
    assert {c[0] for c in tr.commands.values()} <= {"velocity", "heading"}


def test_at_the_goal_a_far_follower_is_steered_and_a_near_one_gets_its_station():
    cfg = load_fleet(DATA / "fleet.yaml")
    setup, mission, memory, members = scene(cfg)
    mission.formation_heading = math.pi / 4
    mission.arrive(5.0, members)
    members[0].xy = tuple(members[0].station_xy)
    members[1].xy = (members[1].station_xy[0] - 8.0, members[1].station_xy[1])  # 8 m from its station
    members[2].xy = tuple(members[2].station_xy)
    tr = control_tick(setup, mission, memory, members, no_obstacles(), 6.0)
    assert tr.commands["usv1"][0] in ("velocity", "heading") and tr.result is not None
    assert tr.commands["usv0"][0] == tr.commands["usv2"][0] == "position"


def test_loiter_station_keeping_puts_each_vessel_in_loiter_once():
    cfg = load_fleet(DATA / "fleet.yaml")
    setup, mission, memory, members = scene(cfg)
    mission.station_keeping = "loiter"
    mission.formation_heading = 0.0
    mission.arrive(5.0, members)
    tr = control_tick(setup, mission, memory, members, no_obstacles(), 6.0)
    assert tr.commands == {m.id: ("mode", "LOITER") for m in members}
    for m in members:
        m.phase = "station"  # what the rules make of it (VesselRules.to_station_mode)
    assert control_tick(setup, mission, memory, members, no_obstacles(), 6.1).commands == {}


def test_a_tick_runs_when_every_steered_vessel_reported_or_at_the_deadline():
    from usvlink.tick_trigger import TickTrigger

    trig = TickTrigger(0.1)
    a, b = object(), object()
    trig.start(0.0, {a, b})
    trig.arrived(a)
    assert trig.due(0.05) is None  # b has not reported
    trig.arrived(b)
    assert trig.due(0.02) is None and trig.wake_by(1.0) == 0.025  # complete, too soon: wake when it may run
    assert trig.due(0.025) == "telemetry"
    trig.start(0.03, {a, b})
    trig.arrived(a)
    assert trig.due(0.179) is None and trig.due(0.181) == "deadline"  # 1.5 periods without b
    trig.start(0.2, set())  # nothing steered: only the deadline
    assert trig.due(0.349) is None and trig.due(0.351) == "deadline"
