"""Who leads (usvlink.leadership): succession, failover triggers, terms, the majority rule, re-slotting
with an optimal assignment; properties over simulated fleets of agents (hypothesis)."""
from __future__ import annotations

import itertools
import math
import random

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from usvlink.leadership import Leadership, Reference, reslot
from usvlink.planner.assignment import min_cost_assignment
from usvlink.planner.formation import world_slots
from usvlink.tick import ROW, FleetMember

IDS = [f"usv{i}" for i in range(6)]
# a wedge behind the leader (x ahead, y to port), like the config's slots
OFFSETS = np.array([(-6.0, 6.0), (-6.0, -6.0), (-12.0, 12.0), (-12.0, 0.0), (-12.0, -12.0)])
TIMEOUT = 2.0


def fleet(own=IDS, n=6):
    ids = IDS[:n]
    return [FleetMember(i, vid, vid in own, xy=(-3.0 * i, 0.0), status=ROW) for i, vid in enumerate(ids)]


def ref(leader, term, seq=0, slots=None):
    return Reference(leader, term, seq, 0, 0.0, False, slots)


def test_term_one_is_led_by_the_first_vessel_and_a_process_driving_all_leads_at_once():
    members = fleet()
    lead = Leadership(IDS, set(IDS), TIMEOUT)
    assert lead.update(0.0, members, (), 0.0, OFFSETS) == []
    assert (lead.leader_id, lead.term, lead.leading, lead.quorum) == ("usv0", 1, True, True)
    assert lead.slots == {"usv1": 0, "usv2": 1, "usv3": 2, "usv4": 3, "usv5": 4}


def test_a_hands_off_leader_is_replaced_at_once_by_the_next_with_term_two_and_the_least_travel():
    members = fleet()
    lead = Leadership(IDS, set(IDS), TIMEOUT)
    lead.update(0.0, members, (), 0.0, OFFSETS)
    members[0].status = "hands-off"
    events = lead.update(0.1, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.leading) == ("usv1", 2, True)
    assert any("leader usv0 (term 1) failed: hands-off" in e for e in events)
    assert any(e.startswith("usv1 leads (term 2) after usv0: hands-off; followers re-slotted") for e in events)
    assert "usv0" not in lead.slots and "usv1" not in lead.slots
    # the table is the cheapest of all: brute force over every way to seat the four followers
    pts = world_slots(np.array(members[1].xy), 0.0, OFFSETS)
    followers = members[2:]
    cost = lambda seats: sum(math.dist(m.xy, pts[s]) for m, s in zip(followers, seats))  # noqa: E731
    best = min(cost(p) for p in itertools.permutations(range(5), 4))
    assert math.isclose(cost([lead.slots[m.id] for m in followers]), best)


def test_a_stale_leader_keeps_the_lead_for_the_timeout_then_the_next_leads():
    members = fleet()
    lead = Leadership(IDS, set(IDS), TIMEOUT)
    lead.update(0.0, members, (), 0.0, OFFSETS)
    members[0].status = "stale"
    lead.update(1.0, members, (), 0.0, OFFSETS)
    lead.update(2.9, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.leading) == ("usv0", 1, False)  # not steered: nobody leads meanwhile
    members[0].status = ROW  # back within the timeout: it leads on
    lead.update(2.95, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.leading) == ("usv0", 1, True)
    members[0].status = "stale"
    lead.update(3.0, members, (), 0.0, OFFSETS)
    events = lead.update(5.0, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term) == ("usv1", 2) and any("stale for 2 s" in e for e in events)


def test_a_failed_leader_that_comes_back_joins_as_a_follower_in_the_free_slot_nearest_it():
    members = fleet()
    lead = Leadership(IDS, set(IDS), TIMEOUT)
    lead.update(0.0, members, (), 0.0, OFFSETS)
    members[0].status = "stale"
    lead.update(0.1, members, (), 0.0, OFFSETS)
    lead.update(2.2, members, (), 0.0, OFFSETS)
    assert lead.leader_id == "usv1"
    members[0].status = ROW
    events = lead.update(2.3, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term) == ("usv1", 2)
    free = set(range(5)) - {s for vid, s in lead.slots.items() if vid != "usv0"}
    assert lead.slots["usv0"] in free and f"usv0 joins as a follower in slot {lead.slots['usv0']}" in events
    assert sorted(lead.slots.values()) == list(range(5))


def test_an_agent_waits_for_a_peer_successor_and_follows_its_later_term():
    members = fleet(own=["usv3"])
    lead = Leadership(IDS, {"usv3"}, TIMEOUT)
    lead.update(0.0, members, (ref("usv0", 1),), 0.0, OFFSETS)
    assert lead.reference.leader_id == "usv0" and not lead.leading
    members[0].alive = False  # its agent gone: liveliness token withdrawn
    lead.update(0.1, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.deposed) == ("usv0", 1, True)  # usv1's agent leads, not us
    table = {"usv2": 0, "usv3": 1, "usv4": 2, "usv5": 3}
    events = lead.update(0.2, members, (ref("usv1", 2, slots=table),), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.deposed) == ("usv1", 2, False)
    assert lead.slots == table and lead.reference.term == 2
    assert events == ["leader usv1 (term 2): its reference has a later term"]


def test_a_stale_term_is_never_followed_and_is_counted():
    members = fleet(own=["usv3"])
    lead = Leadership(IDS, {"usv3"}, TIMEOUT)
    lead.update(0.0, members, (ref("usv1", 2),), 0.0, OFFSETS)
    lead.update(0.1, members, (ref("usv0", 1, seq=99),), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.stale_references) == ("usv1", 2, 1)


def test_two_leaders_in_one_term_the_first_in_succession_wins_and_the_other_steps_down():
    members = fleet(own=["usv2"])
    lead = Leadership(IDS, {"usv2"}, TIMEOUT)
    members[0].alive = members[1].alive = True
    lead.update(0.0, members, (ref("usv0", 1),), 0.0, OFFSETS)
    members[0].alive = False
    members[1].status = "hands-off"
    lead.update(2.1, members, (), 0.0, OFFSETS)  # usv1 hands-off too: usv2 (ours) leads term 2
    assert (lead.leader_id, lead.term, lead.leading) == ("usv2", 2, True)
    members[1].status = ROW  # usv1 back, and its agent had taken term 2 on its own view
    events = lead.update(2.2, members, (ref("usv1", 2),), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.leading) == ("usv1", 2, False)
    assert events == ["leader usv1 (term 2): two leaders in term 2: usv1 comes first in succession; "
                      "usv2 steps down"]
    # a later term beats an earlier place in succession
    lead.update(2.3, members, (ref("usv1", 2), ref("usv4", 3)), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term) == ("usv4", 3)


def test_fewer_than_a_majority_alive_the_leader_stops_leading_and_nobody_takes_over():
    members = fleet(own=["usv0"])
    lead = Leadership(IDS, {"usv0"}, TIMEOUT)
    lead.update(0.0, members, (), 0.0, OFFSETS)
    lead.update(2.0, members, (), 0.0, OFFSETS)  # listened first, then leads term 1
    assert lead.leading and lead.quorum
    for m in members[2:]:
        m.alive = False  # a partition: usv0 and usv1 on one side, four on the other
    events = lead.update(2.1, members, (), 0.0, OFFSETS)
    assert not lead.leading and not lead.quorum
    assert events == ["usv0 stops leading: 2 of 6 vessels alive, fewer than a majority; holding station"]
    # three of six is not a majority either
    members[2].alive = True
    lead.update(2.2, members, (), 0.0, OFFSETS)
    assert not lead.quorum and not lead.leading


def test_an_agent_with_peers_listens_before_it_leads_term_one():
    members = fleet(own=["usv0"])
    lead = Leadership(IDS, {"usv0"}, TIMEOUT)
    lead.update(10.0, members, (), 0.0, OFFSETS)
    lead.update(11.9, members, (), 0.0, OFFSETS)
    assert not lead.leading
    lead.update(12.0, members, (), 0.0, OFFSETS)
    assert lead.leading
    # restarted mid-run, it hears the later term first and follows it
    late = Leadership(IDS, {"usv0"}, TIMEOUT)
    late.update(50.0, members, (ref("usv3", 4),), 0.0, OFFSETS)
    late.update(53.0, members, (ref("usv3", 4),), 0.0, OFFSETS)
    assert (late.leader_id, late.term, late.leading) == ("usv3", 4, False)


def test_the_first_leader_not_heard_of_yet_is_given_the_start_up_grace():
    members = fleet(own=["usv1"])
    members[0].alive, members[0].status = False, "unknown"
    lead = Leadership(IDS, {"usv1"}, TIMEOUT, startup_grace_s=30.0)
    lead.update(0.0, members, (), 0.0, OFFSETS)
    lead.update(29.0, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term) == ("usv0", 1)
    lead.update(30.0, members, (), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.leading) == ("usv1", 2, True)


@given(st.lists(st.lists(st.floats(0, 100), min_size=6, max_size=6), min_size=1, max_size=5))
@settings(max_examples=200, deadline=None)
def test_the_assignment_is_the_cheapest_of_all(rows):
    cost = [list(r) for r in rows]
    cols = min_cost_assignment(cost)
    assert len(set(cols)) == len(cols)
    got = sum(cost[i][c] for i, c in enumerate(cols))
    best = min(sum(cost[i][p[i]] for i in range(len(cost))) for p in itertools.permutations(range(6), len(cost)))
    assert math.isclose(got, best, abs_tol=1e-9)


def test_reslot_seats_every_placed_follower_once():
    members = fleet()
    slots, travel = reslot(members[2], [members[0], members[1], members[3]], 0.5, OFFSETS)
    assert set(slots) == {"usv0", "usv1", "usv3"} and len(set(slots.values())) == 3 and travel > 0


# ------------------------------------------------------------ simulated fleets of agents

def simulate(n: int, script: list, partition_at: int | None, seed: int):
    """Agents (one vessel each) over rounds 0.5 s apart; each round every live agent updates from the
    shared truth (statuses, which agents are up, optionally split into two sides) and the references
    the leading agents published in the round before. Yields (round, agents, truth)."""
    ids = IDS[:n]
    rng = random.Random(seed)
    agents = {vid: Leadership(ids, {vid}, TIMEOUT) for vid in ids}
    status = {vid: ROW for vid in ids}
    up = {vid: True for vid in ids}
    published: dict = {}
    side = {vid: 0 for vid in ids}
    for r, change in enumerate(script):
        t = 0.5 * r
        if change is not None:
            vid, what = ids[change[0] % n], change[1]
            if what == "kill":
                up[vid] = False
                agents[vid] = Leadership(ids, {vid}, TIMEOUT)  # a restart begins afresh
            elif what == "restart":
                up[vid] = True
            else:
                status[vid] = what
        if partition_at is not None and r == partition_at:
            side = {vid: rng.randint(0, 1) for vid in ids}
        if partition_at is not None and r == partition_at + 12:
            side = {vid: 0 for vid in ids}
        now: dict = {}
        for vid, lead in agents.items():
            if not up[vid]:
                continue
            members = []
            for i, other in enumerate(ids):
                seen = other == vid or (up[other] and side[other] == side[vid])
                members.append(FleetMember(i, other, other == vid, xy=(-3.0 * i, 1.0 * i),
                                           status=status[other] if seen else "peer-gone", alive=seen))
            heard = [src for src in published if src != vid and up[src] and side[src] == side[vid]]
            refs = tuple(published[src][0] for src in heard if published[src][0] is not None)
            lead.update(t, members, refs, 0.0, OFFSETS, claims=[published[src][1] for src in heard])
            now[vid] = (Reference(vid, lead.term, r, 0, 0.0, False, dict(lead.slots)) if lead.leading else None,
                        (lead.leader_id, lead.term))
        published = now
        yield r, {v: a for v, a in agents.items() if up[v]}, status, side


changes = st.one_of(st.none(), st.tuples(st.integers(0, 6), st.sampled_from(
    ["stale", "hands-off", ROW, ROW, "kill", "restart"])))


@given(n=st.integers(3, 6), script=st.lists(changes, min_size=5, max_size=40),
       partition_at=st.one_of(st.none(), st.integers(0, 30)), seed=st.integers(0, 1000))
@settings(max_examples=300, deadline=None)
def test_no_split_brain_terms_only_grow_and_the_leader_is_always_steerable(n, script, partition_at, seed):
    terms: dict = {}
    for r, agents, status, side in simulate(n, script + [None] * 12, partition_at, seed):
        leading = [v for v, a in agents.items() if a.leading]
        # at most one agent leads per side of a partition, and only one with a majority on its side
        by_side: dict = {}
        for v in leading:
            by_side.setdefault(side[v], []).append(v)
            assert agents[v].quorum and agents[v].leader_id == v and status[v] == ROW
        assert all(len(vs) <= 1 for vs in by_side.values()), (r, leading)
        assert len(by_side) <= 1, (r, leading)
        for v, a in agents.items():
            if v in terms and terms[v][0] is a:
                assert a.term >= terms[v][1]  # a term never goes back (in one agent's life)
            terms[v] = (a, a.term)
            assert len(set(a.slots.values())) == len(a.slots)  # a slot holds one boat
            assert all(0 <= s < len(OFFSETS) for s in a.slots.values())


@given(n=st.integers(3, 6), kills=st.lists(st.integers(0, 5), min_size=0, max_size=2), seed=st.integers(0, 1000))
@settings(max_examples=150, deadline=None)
def test_with_a_majority_steerable_one_leader_is_agreed_on_within_a_few_rounds(n, kills, seed):
    """Kill some agents (never a majority): within the timeout and a few rounds everyone alive agrees on
    one leader, which leads."""
    kills = sorted(set(k % n for k in kills))[: (n - 1) // 2]
    script = [None] * 6 + [(k, "kill") for k in kills] + [None] * 12
    last = None
    for r, agents, status, side in simulate(n, script, None, seed):
        last = agents
    leaders = {(a.leader_id, a.term) for a in last.values()}
    assert len(leaders) == 1, leaders
    (leader_id, term), = leaders
    assert leader_id in last and last[leader_id].leading
    assert (term >= 2) == (0 in kills)  # only the leader's loss changes the term


def test_a_failed_leader_back_before_its_successors_reference_does_not_lead_its_old_term_again():
    members = fleet(own=["usv0"])
    lead = Leadership(IDS, {"usv0"}, TIMEOUT)
    lead.update(0.0, members, (), 0.0, OFFSETS)
    lead.update(2.0, members, (), 0.0, OFFSETS)
    assert lead.leading
    members[0].status = "stale"  # our boat's telemetry stops (a dead autopilot)
    lead.update(2.1, members, (), 0.0, OFFSETS)
    events = lead.update(4.2, members, (), 0.0, OFFSETS)
    assert events == ["leader usv0 (term 1) failed: stale for 2 s"] and lead.deposed
    members[0].status = ROW  # back, but usv1's agent has taken term 2 (its reference not heard yet)
    lead.update(4.3, members, (), 0.0, OFFSETS)
    assert not lead.leading and lead.leader_id == "usv0"
    lead.update(4.4, members, (ref("usv1", 2, slots={"usv0": 0, "usv2": 1}),), 0.0, OFFSETS)
    assert (lead.leader_id, lead.term, lead.leading, lead.slots["usv0"]) == ("usv1", 2, False, 0)


def test_in_the_tick_the_next_vessel_leads_and_plans_first_with_the_new_slots():
    from pathlib import Path

    from usvlink.config import load_fleet
    from usvlink.fleet_picture import mission_goals
    from usvlink.geo import LocalFrame
    from usvlink.mission import Mission
    from usvlink.tick import PlannerMemory, TickSetup, control_tick

    cfg = load_fleet(Path(__file__).resolve().parent / "data" / "replay" / "fleet.yaml")
    frame = LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)
    setup = TickSetup.from_config(cfg)
    mission = Mission.for_fleet(cfg, mission_goals(cfg.mission, frame), setup.params.slot_offsets)
    memory = PlannerMemory()
    members = [FleetMember(i, f"usv{i}", True, xy=xy, heading=math.pi / 4, status=ROW, phase="active",
                           vessel_t_s=10.0) for i, xy in enumerate([(0.0, 0.0), (-4.2, -4.2), (4.2, -4.2)])]
    none = ([], [], [])
    tr = control_tick(setup, mission, memory, members, none, 1.0)
    assert [m.id for m in tr.rows] == ["usv0", "usv1", "usv2"] and set(tr.commands) == {"usv0", "usv1", "usv2"}
    members[0].status = "hands-off"
    tr = control_tick(setup, mission, memory, members, none, 1.1)
    assert any(e.startswith("usv1 leads (term 2)") for e in tr.events), tr.events
    assert [m.id for m in tr.rows] == ["usv1", "usv2"] and set(tr.commands) == {"usv1", "usv2"}
    assert tr.commands["usv1"][0] in ("velocity", "heading") and mission.leader_own
    assert np.allclose(tr.obstacles.centres[-1], (0.0, 0.0))  # the old leader: an obstacle where it is
    assert mission.slot_of(members[2]) is not None and mission.slot_of(members[0]) is None
    assert memory.row_ids == ("usv1", "usv2")


def test_leader_timeout_is_a_checked_config_field_in_the_schema(tmp_path):
    import json
    import subprocess
    import sys

    import pytest
    import yaml

    from usvlink.config import ConfigError, embedded_config_path, load_fleet

    data = yaml.safe_load(embedded_config_path("fleet.yaml").read_text())
    assert load_fleet(embedded_config_path("fleet.yaml")).leader_timeout_s == 2.0
    data["leader_timeout_s"] = 0.0
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as e:
        load_fleet(bad)
    assert "leader_timeout_s" in str(e.value)
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "fleet", "--config", str(bad)], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "leader_timeout_s" in r.stderr and "Traceback" not in r.stderr
    schema = json.loads(subprocess.run([sys.executable, "-m", "usvlink.cli", "config", "schema"], capture_output=True,
                                       text=True, timeout=60).stdout)
    prop = schema["$defs"]["FleetConfig"]["properties"]["leader_timeout_s"]
    assert prop["minimum"] == 0.2 and prop["maximum"] == 600
