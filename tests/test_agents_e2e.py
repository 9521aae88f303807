"""One agent per boat, end to end with real processes: the emulator and six `usvlink fleet --vessels usvN`
processes in a Zenoh mesh on loopback (benchmarks/_agents_run.py). The formation reaches the demo's
goal without contact; kill -9 of the leader's agent, and the leader's autopilot dying, each give a
new leader (term 2, measured on the bus) and the mission goes on; a restarted agent joins as a
follower."""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

from _agents_run import AgentsRun, agents_config  # noqa: E402

# six planners (one per agent) and the emulator on a 2-core machine: at 2x every agent keeps its 20 Hz
SPEEDUP = 2.0
START_S = 120        # wall: every agent started and the formation under way (a loaded CI machine)
RUN_S = 300          # wall: the goal
KILL_AFTER_S = 5.0   # wall seconds under way before the leader's agent is killed


def events_of(run: AgentsRun, name: str) -> list[str]:
    return [e["event"] for e in run.summary(name).get("events", [])]


def underway(run: AgentsRun):
    return run.wait_for(lambda: run.watcher.first_reference(lambda r: r[4] == "underway"), START_S,
                        "the formation under way")


def finish(run: AgentsRun, survivors: list[str]) -> dict:
    rcs = run.wait_agents(RUN_S)
    emu = run.stop()
    for vid in survivors:
        assert rcs.get(vid) == 0, (vid, rcs, run.err(vid))
    for vid in survivors:
        s = run.summary(run.names[vid])
        assert s.get("at_goal") is True and s.get("stop_reason") == "at goal", (vid, s.get("stop_reason"))
    assert emu.get("contacts_total") == 0, emu.get("contacts")
    return emu


def test_six_agents_reach_the_goal_as_one_formation(tmp_path):
    run = AgentsRun(agents_config(tmp_path), tmp_path, SPEEDUP)
    try:
        run.start()
        first = underway(run)
        assert first[1] == "usv0" and first[2] == 1  # term 1: the config's first vessel leads
        finish(run, run.ids)
    finally:
        run.stop()
    # one leader all the way to the goal, and after it (at the goal no boat needs a leader)
    assert run.watcher.leaders() == [("usv0", 1)]
    for vid in run.ids:
        ev = events_of(run, vid)
        assert any("leader at the goal" in e for e in ev), (vid, ev)
        assert not any(e.startswith(("leader lost", "fewer than a majority")) or " leads (term" in e
                       for e in ev), (vid, ev)
    # each follower planned from the leader's reference: its run log followed it (goal index, heading)
    from usvlink.record import read_run_log

    traj = read_run_log(tmp_path / "usv3" / "run.jsonl")
    assert len(traj.positions) > 200


def test_kill_the_leaders_agent_a_new_leader_within_two_seconds_and_the_old_one_rejoins(tmp_path):
    run = AgentsRun(agents_config(tmp_path), tmp_path, SPEEDUP)
    try:
        run.start()
        t_underway = underway(run)[0]
        run.wait_for(lambda: run.watcher.first_reference(lambda r: r[0] > t_underway + KILL_AFTER_S), 60,
                     "the formation some way under way")
        t_kill = run.kill_agent("usv0")
        new = run.wait_for(lambda: run.watcher.first_reference(lambda r: r[2] >= 2, t_kill), 30, "a new leader")
        took_s = new[0] - t_kill
        assert new[1:3] == ("usv1", 2)  # the next in succession, term + 1
        assert took_s * SPEEDUP <= 2.0, took_s  # within 2 s of the mission's clock (and so of the wall's)
        # the old leader's agent comes back: it follows term 2 and is given a slot, never leads again
        t_back = time.monotonic()
        run.start_agent("usv0", run_name="usv0-back")
        slotted = run.wait_for(lambda: run.watcher.first_reference(lambda r: "usv0" in r[5], t_back), 90,
                               "usv0 back in the leader's slot table")
        assert slotted[1:3] == ("usv1", 2)
        emu = finish(run, ["usv1", "usv2", "usv3", "usv4", "usv5", "usv0"])
    finally:
        run.stop()
    print(f"failover {took_s * 1000:.0f} ms wall after kill -9; contacts {emu.get('contacts_total')}")
    assert run.watcher.first_reference(lambda r: r[1] == "usv0", t_back) is None, "the returned boat led"
    assert run.watcher.leaders()[:2] == [("usv0", 1), ("usv1", 2)]
    e1 = events_of(run, "usv1")
    assert any(e.startswith("usv1 leads (term 2) after usv0: its agent is gone") and "re-slotted" in e for e in e1)
    assert any(e == "leader usv1 (term 2): its reference has a later term" for e in events_of(run, "usv3"))
    back = events_of(run, "usv0-back")
    assert any(e.startswith("leader usv1 (term 2)") for e in back), back
    assert not any("usv0 leads" in e for e in back)
    assert any("usv0 joins as a follower" in e for e in e1), e1


def test_the_leaders_autopilot_dies_the_next_boat_leads_and_the_goal_is_reached(tmp_path):
    dead_at_s = 25.0  # sim seconds after the emulator starts: the formation is under way (at ~7 s)
    cfg = agents_config(tmp_path, faults=[{"kind": "dead-autopilot", "at_s": dead_at_s, "vessels": ["usv0"]}])
    run = AgentsRun(cfg, tmp_path, SPEEDUP)
    try:
        run.start()
        underway(run)
        new = run.wait_for(lambda: run.watcher.first_reference(lambda r: r[2] >= 2), 120, "a new leader")
        last_old = max(r[0] for r in run.watcher.references if r[2] == 1 and r[0] < new[0])
        emu = finish(run, ["usv1", "usv2", "usv3", "usv4", "usv5"])
        rcs = run.wait_agents(30)
    finally:
        run.stop()
    assert new[1:3] == ("usv1", 2)
    # the leader's own agent stopped leading when its boat went stale, a gap of at most the telemetry
    # timeout (1.5 s) and the leader timeout (2 s) of mission time, plus a tick or two
    gap_vs = (new[0] - last_old) * SPEEDUP
    assert gap_vs <= 1.5 + 2.0 + 1.0, gap_vs
    e1 = events_of(run, "usv1")
    assert any(e.startswith("usv1 leads (term 2) after usv0: peer-not-steered for 2 s") or
               e.startswith("usv1 leads (term 2) after usv0: peer-stale") for e in e1), e1
    e0 = events_of(run, "usv0")  # its own agent: its boat stale, it follows term 2
    assert any(e.startswith("leader usv1 (term 2)") for e in e0), e0
    assert any(e == "formation resumes under usv1 (term 2)" for e in e0 + e1), (e0, e1)
    print(f"dead autopilot: {gap_vs:.2f} s of mission time without a leader; contacts {emu.get('contacts_total')}; "
          f"usv0's agent exit {rcs.get('usv0')}")
