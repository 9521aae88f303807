"""The tracking watch (usvlink.tracking): a boat that does not follow its velocity targets is named,
taken out of the planned rows (an obstacle moving as it was seen to move, held at its stopping
point by a position target) and planned again once it has held still; through the tick
(usvlink.tick.control_tick) on a small scene."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from usvlink import tracking
from usvlink.config import load_fleet
from usvlink.mission import Mission
from usvlink.tick import ROW, FleetMember, PlannerMemory, TickSetup, control_tick

DATA = Path(__file__).resolve().parent / "data" / "replay"


def feed(tr, speeds, heading=0.0, asked=(1.2, 0.0), t0=0.0, dt=0.1):
    said = []
    for k, v in enumerate(speeds):
        tracking.sent(tr, ("velocity", *asked))
        e = tracking.observe(tr, "usv2", t0 + k * dt, v, heading)
        if e is not None:
            said.append((round(t0 + k * dt, 1), e))
    return said


def test_a_boat_that_does_not_pick_up_speed_is_named_after_ten_seconds():
    tr = tracking.Tracking()
    said = feed(tr, [0.01] * 101)
    assert said == [(10.0, "usv2 not following its targets: 0.01 m/s of 1.20 asked for 10 s")]
    assert not tr.following


def test_a_boat_that_follows_or_is_asked_little_is_not_judged():
    tr = tracking.Tracking()
    assert feed(tr, [1.0] * 200) == [] and tr.following            # 83 % of what it is asked
    assert feed(tr, [0.0] * 200, asked=(0.2, 0.0)) == [] and tr.following  # creeping to its slot
    # falling short for 9 s at a time, with a good moment between: never ten seconds in a row
    assert feed(tr, ([0.0] * 90 + [1.0]) * 3) == [] and tr.following


def test_a_boat_going_the_wrong_way_is_not_following():
    tr = tracking.Tracking()
    said = feed(tr, [1.5] * 101, heading=math.pi)  # full speed, the opposite way
    assert len(said) == 1 and "-1.50 m/s of 1.20 asked" in said[0][1]


def test_a_boat_not_following_is_planned_again_after_holding_still_five_seconds():
    tr = tracking.Tracking()
    feed(tr, [0.0] * 101)
    assert not tr.following
    assert tracking.observe(tr, "usv2", 20.0, 0.5, 0.0) is None      # moving: not yet
    assert tracking.observe(tr, "usv2", 20.1, 0.1, 0.0) is None
    assert tracking.observe(tr, "usv2", 25.0, 0.1, 0.0) is None
    assert tracking.observe(tr, "usv2", 25.1, 0.1, 0.0) == "usv2 held still at its stopping point: planned again"
    assert tr.following and tr.asked is None


def test_through_the_tick_a_boat_that_does_not_follow_is_an_obstacle_held_at_its_stopping_point():
    cfg = load_fleet(DATA / "fleet.yaml")
    setup = TickSetup.from_config(cfg)
    mission = Mission.for_fleet(cfg, [np.array([60.0, 60.0])], setup.params.slot_offsets)
    members = [FleetMember(i, f"usv{i}", True, xy=xy, heading=math.pi / 4, status=ROW, phase="active")
               for i, xy in enumerate([(0.0, 0.0), (-4.2, -4.2), (4.2, -4.2)])]
    memory = PlannerMemory()
    dt = setup.params.dt_s
    said = []
    for k in range(200):
        t = k * dt
        for m in members:
            m.vessel_t_s = t
        tr = control_tick(setup, mission, memory, members, ([], [], []), t)
        said += tr.events
        for m in members[:2]:  # the leader and usv1 go as told; usv2 stays where it is, stopped
            kind, *cmd = tr.commands[m.id]
            if kind == "velocity":
                m.xy = (m.xy[0] + cmd[0] * dt, m.xy[1] + cmd[1] * dt)
                m.speed, m.heading = math.hypot(*cmd), math.atan2(cmd[1], cmd[0])
        if not members[2].tracking.following:
            break
    assert any(e.startswith("usv2 not following its targets: 0.00 m/s of") for e in said)
    # the next tick: usv2 is not planned, it is an obstacle where it is, and it is held there
    tr = control_tick(setup, mission, memory, members, ([], [], []), 20.1)
    assert members[2] not in tr.planned and members[2] not in tr.rows
    assert tr.commands["usv2"] == ("position", 4.2, -4.2)
    assert any(np.allclose(c, (4.2, -4.2)) for c in tr.obstacles.centres)


def test_a_boat_the_planner_holds_still_under_way_is_named_once_after_twenty_seconds():
    tr = tracking.Tracking()
    said = [tracking.held_by_planner(tr, "usv4", 0.1 * k, True) for k in range(400)]
    named = [(k, e) for k, e in enumerate(said) if e is not None]
    assert named == [(200, "usv4 held still by the planner for 20 s: no motion it can take keeps clear")]
    assert tracking.held_by_planner(tr, "usv4", 40.1, False) is None  # it moved: a new hold is judged afresh
    assert all(tracking.held_by_planner(tr, "usv4", 40.2 + 0.1 * k, True) is None for k in range(150))
