"""The live view's page model, pure: bus samples (as the wire carries them) -> page state; a run
log's lines -> replay pages; and the service's side, the picture samples it publishes."""
from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import pytest

from usvlink import bus_bridge
from usvlink.bus import keys
from usvlink.bus.schema import (EVENT_TEXT_MAX, EVENTS_MAX, MAX_PAYLOAD_BYTES, EventLog, Formation, Obstacle,
                                SchemaError, VesselState, VesselStatus, decode, encode)
from usvlink.bus.view import BusView
from usvlink.config import load_fleet
from usvlink.geo import LocalFrame
from usvlink.record import make_header, make_step
from usvlink.view.picture import (HANDS_OFF, STALE, STEERED, UNCERTAIN, LivePage, ReplayPages, shown_phase)

CFG = load_fleet(Path(__file__).resolve().parents[1] / "configs" / "fleet.yaml")
FRAME = LocalFrame.from_degrees(CFG.origin.lat_deg, CFG.origin.lon_deg)
F = CFG.fleet
IDS = [v.id for v in CFG.vessels]


def latlon(x, y):
    lat, lon = FRAME.to_global(x, y)
    return lat * 1e-7, lon * 1e-7


def put(view, msg, key, now):
    view.apply_sample(key, encode(msg), False, now)


def put_state(view, vid, x, y, now, heading_deg=90.0, **kw):
    lat, lon = latlon(x, y)
    s = VesselState(id=vid, lat_deg=lat, lon_deg=lon, heading_deg=heading_deg, speed_mps=0.0, mode="GUIDED",
                    commanded=True, fresh=True, **kw)
    put(view, s, keys.state_key(F, vid), now)


def put_status(view, vid, now, slot=None, **kw):
    base = dict(id=vid, phase="active", status="row", mode="GUIDED", link_age_s=0.05)
    if slot is not None:
        base["slot_lat_deg"], base["slot_lon_deg"] = latlon(*slot)
    base.update(kw)
    put(view, VesselStatus(**base), keys.status_key(F, vid), now)


def put_events(view, process, seq, events, now):
    put(view, EventLog(process=process, seq=seq, events=[list(e) for e in events]), keys.events_key(F, process), now)


def fleet_view(now=0.0):
    """Every vessel steered, at x = 2i, y = i, with a status and a slot 1 m north of it."""
    v = BusView(F, picture=True)
    for i, vid in enumerate(IDS):
        v.apply_liveliness(keys.alive_key(F, vid), True)
        put_state(v, vid, 2.0 * i, float(i), now)
        put_status(v, vid, now, slot=(2.0 * i, i + 1.0))
    put(v, Formation(leader_id="usv0", heading_deg=45.0, goal_index=0, phase="underway"), keys.formation_key(F), now)
    return v


def by_id(page):
    return {v["id"]: v for v in page["vessels"]}


def test_shown_phase_names_the_four_phases():
    assert shown_phase("row", "active") == (STEERED, "active")
    assert shown_phase("hands-off", "hands-off", "left GUIDED for MANUAL") == (HANDS_OFF, "left GUIDED for MANUAL")
    assert shown_phase("stale", "active")[0] == STALE
    assert shown_phase("peer-stale")[0] == STALE
    assert shown_phase("peer-gone") == (UNCERTAIN, "its process left the bus")
    assert shown_phase("failsafe", "failsafe") == (UNCERTAIN, "failsafe")
    assert shown_phase("unknown", "arming") == (UNCERTAIN, "arming")
    assert shown_phase(None) == (UNCERTAIN, "not on the bus")


def test_live_page_places_every_vessel_slot_obstacle_and_goal_in_local_metres():
    v = fleet_view()
    lat, lon = latlon(30.0, -5.0)
    put(v, Obstacle(source="radar", id="t1", lat_deg=lat, lon_deg=lon, radius_m=2.5, ttl_s=10.0),
        keys.obstacle_key(F, "radar", "t1"), 0.0)
    page = LivePage(CFG).page(v.snapshot(0.1), 0.1)
    json.dumps(page)  # the page goes over a websocket as JSON
    vs = by_id(page)
    assert [x["id"] for x in page["vessels"]] == IDS and page["leader"] == "usv0" and vs["usv0"]["leader"]
    for i, vid in enumerate(IDS):
        assert vs[vid]["xy"] == pytest.approx([2.0 * i, i], abs=0.02)
        assert vs[vid]["slot"] == pytest.approx([2.0 * i, i + 1.0], abs=0.02)
        assert vs[vid]["phase"] == STEERED and vs[vid]["mode"] == "GUIDED" and vs[vid]["link_age_s"] == 0.05
        assert vs[vid]["heading_rad"] == pytest.approx(0.0, abs=1e-3)  # compass 90 = east = ENU 0
    obstacles = {o["id"]: o for o in page["obstacles"]}
    assert [o["source"] for o in page["obstacles"]] == ["config"] * 3 + ["radar"]
    assert obstacles["config-1"]["xy"] == pytest.approx([25.0, 10.0]) and obstacles["config-1"]["r_m"] == 4.0
    assert obstacles["radar/t1"]["xy"] == pytest.approx([30.0, -5.0], abs=0.02)
    assert all(o["margin_m"] == CFG.safety.margin_m for o in page["obstacles"])
    assert page["waypoints"] == [pytest.approx([48.1, 38.1])] and page["goal"] == pytest.approx([48.1, 38.1])
    assert page["mission_phase"] == "underway" and page["frame"]


def test_trails_grow_as_vessels_move_and_not_while_they_stand():
    v = fleet_view()
    model = LivePage(CFG)
    model.page(v.snapshot(0.0), 0.0)
    model.page(v.snapshot(0.1), 0.1)  # no new position: no new point
    assert len(by_id(model.page(v.snapshot(0.2), 0.2))["usv1"]["trail"]) == 1
    for k in range(1, 5):
        put_state(v, "usv1", 2.0 + k, 1.0, 0.2 + k * 0.1)
    model_page = model.page(v.snapshot(0.6), 0.6)
    assert by_id(model_page)["usv1"]["trail"][-1] == pytest.approx([6.0, 1.0], abs=0.02)
    assert len(by_id(model_page)["usv1"]["trail"]) == 2  # one point per page update that saw it move


def test_stale_gone_and_hands_off_vessels_are_shown_as_such():
    v = fleet_view()
    put_status(v, "usv2", 0.0, phase="hands-off", status="hands-off", reason="left GUIDED for MANUAL")
    v.apply_liveliness(keys.alive_key(F, "usv3"), False)
    model = LivePage(CFG)
    vs = by_id(model.page(v.snapshot(0.5), 0.5))
    assert vs["usv2"]["phase"] == HANDS_OFF and vs["usv2"]["detail"] == "left GUIDED for MANUAL"
    assert vs["usv3"]["phase"] == UNCERTAIN and vs["usv3"]["detail"] == "its process left the bus"
    assert vs["usv1"]["phase"] == STEERED
    # no new state for longer than the telemetry timeout: stale, though its status still says row
    later = CFG.mavlink.telemetry_timeout_s + 0.5
    assert by_id(model.page(v.snapshot(later), later))["usv1"]["phase"] == STALE
    # a fresh state but a status older than STATUS_RECENT_S: judged from the state alone
    put_state(v, "usv1", 2.0, 1.0, 10.0)
    vs = by_id(model.page(v.snapshot(10.0), 10.0))
    assert vs["usv1"]["phase"] == STEERED and vs["usv1"]["link_age_s"] is None and vs["usv1"]["slot"] is None


def test_a_vessel_never_heard_of_has_no_position_and_is_uncertain():
    v = BusView(F, picture=True)
    page = LivePage(CFG).page(v.snapshot(0.0), 0.0)
    assert all(x["xy"] is None and x["phase"] == UNCERTAIN for x in page["vessels"])
    assert page["frame"]  # the config's origin


def test_without_a_configured_origin_the_frame_comes_from_the_leaders_process():
    cfg = load_fleet(Path(__file__).resolve().parents[1] / "configs" / "fleet.yaml")
    import dataclasses

    cfg = dataclasses.replace(cfg, origin=None)
    v = fleet_view()
    model = LivePage(cfg)
    v.apply_sample(keys.formation_key(F), b"", True, 0.0)  # dropped: a formation is never withdrawn
    snap = BusView(F, picture=True).snapshot(0.0)
    assert not model.page(snap, 0.0)["frame"]
    # the leader's next reference (a later seq: one of the same seq is a replay, dropped)
    put(v, Formation(leader_id="usv0", heading_deg=0.0, origin_lat_deg=CFG.origin.lat_deg,
                     origin_lon_deg=CFG.origin.lon_deg, seq=1), keys.formation_key(F), 0.0)
    page = model.page(v.snapshot(0.0), 0.0)
    assert page["frame"] and by_id(page)["usv2"]["xy"] == pytest.approx([4.0, 2.0], abs=0.02)


def test_events_are_merged_once_each_in_order_across_processes_and_restarts():
    v = fleet_view()
    model = LivePage(CFG)
    put_events(v, "usv0", 2, [(1.0, "usv0", "armed"), (2.0, "", "all vessels ready")], 0.0)
    model.page(v.snapshot(0.0), 0.0)
    put_events(v, "usv0", 2, [(1.0, "usv0", "armed"), (2.0, "", "all vessels ready")], 0.5)  # the same again
    put_events(v, "usv3", 1, [(3.0, "usv3", "stale")], 0.5)
    page = model.page(v.snapshot(0.5), 0.5)
    assert [e["text"] for e in page["events"]] == ["armed", "all vessels ready", "stale"]
    assert page["events"][2] == {"t_s": 3.0, "vessel": "usv3", "text": "stale", "process": "usv3"}
    # 20 events later only the last 8 travel; a restarted process counts from 1 again
    put_events(v, "usv0", 22, [(float(k), "", f"e{k}") for k in range(14, 22)], 1.0)
    put_events(v, "usv3", 1, [(0.5, "", "restarted")], 1.0)
    texts = [e["text"] for e in model.page(v.snapshot(1.0), 1.0)["events"]]
    assert texts[-9:] == [f"e{k}" for k in range(14, 22)] + ["restarted"] and len(texts) == 12


def test_malformed_picture_samples_are_dropped_and_counted():
    v = fleet_view()
    v.apply_sample(keys.status_key(F, "usv1"), b'{"v":1,"type":"status","id":"usv1","link_age_s":-1}', False, 0.0)
    v.apply_sample(keys.status_key(F, "usv1"), encode(VesselStatus(id="usv2")), False, 0.0)  # key mismatch
    v.apply_sample(keys.events_key(F, "usv0"), b'{"v":1,"type":"events","process":"usv0","events":[[1]]}', False, 0.0)
    v.apply_sample(keys.events_key(F, "usv0"), b"\xff", False, 0.0)
    snap = v.snapshot(0.0)
    c = snap.counters
    assert c["dropped.bad_field"] == 2 and c["dropped.key_mismatch"] == 1 and c["dropped.not_json"] == 1
    assert by_id(LivePage(CFG).page(snap, 0.0))["usv1"]["phase"] == STEERED  # the good status stands


def test_a_control_loops_view_skips_the_picture_undecoded():
    v = BusView(F)  # picture=False: as FleetBus gives the service
    v.apply_sample(keys.status_key(F, "usv1"), b"garbage", False, 0.0)
    v.apply_sample(keys.events_key(F, "usv0"), encode(EventLog(process="usv0")), False, 0.0)
    snap = v.snapshot(0.0)
    assert dict(snap.statuses) == {} and dict(snap.event_logs) == {} and snap.counters.get("dropped", 0) == 0


def test_schema_round_trips_and_bounds_the_picture_messages():
    st = VesselStatus(id="usv1", phase="station", status="row", mode="GUIDED", link_age_s=0.1,
                      slot_lat_deg=-35.0, slot_lon_deg=149.0, reason="")
    assert decode(VesselStatus, encode(st)) == st
    log = EventLog(process="usv0", seq=3, events=[[1.5, "usv1", "x" * EVENT_TEXT_MAX]] * EVENTS_MAX)
    assert decode(EventLog, encode(log)) == log and len(encode(log)) < MAX_PAYLOAD_BYTES
    with pytest.raises(SchemaError):
        encode(EventLog(process="usv0", events=[[1.0, "", "x"]] * (EVENTS_MAX + 1)))
    with pytest.raises(SchemaError):
        encode(EventLog(process="usv0", events=[[1.0, "a/b", "x"]]))  # not a vessel id
    with pytest.raises(ValueError):  # not JSON: the publisher must not send it
        encode(VesselStatus(id="usv1", link_age_s=math.nan))
    with pytest.raises(SchemaError):
        encode(VesselStatus(id="usv1", link_age_s=-0.1))


class _Bus:
    def __init__(self):
        self.sent = []

    def publish_status(self, m):
        self.sent.append(encode(m))  # what the real bus would put on the wire (it validates)

    def publish_events(self, m):
        self.sent.append(encode(m))


def _vessel(vid, phase="active", status="row", age=0.04, reason=""):
    link = SimpleNamespace(telemetry_age_s=lambda now: age, mode_name="GUIDED")
    return SimpleNamespace(id=vid, member=SimpleNamespace(status=status), link=link,
                           rules=SimpleNamespace(phase=phase, hands_off_reason=reason))


def test_the_service_publishes_each_vessels_status_and_its_latest_events():
    bus = _Bus()
    vessels = [_vessel("usv0"), _vessel("usv1", phase="waiting", status="unknown", age=math.inf),
               _vessel("usv2", phase="hands-off", status="hands-off", reason="R" * 300)]
    events = [{"t_s": float(k), "event": "long " * 50, **({"vessel": "usv1"} if k % 2 else {})} for k in range(11)]
    bus_bridge.publish_picture(bus, FRAME, vessels, {"usv0": (3.0, 4.0)}, events, now=0.0)
    assert all(len(b) < MAX_PAYLOAD_BYTES for b in bus.sent)
    s0, s1, s2, log = (json.loads(b) for b in bus.sent)
    assert s0["slot_lat_deg"] == pytest.approx(latlon(3.0, 4.0)[0]) and s0["status"] == "row"
    assert "link_age_s" not in s1 and "slot_lat_deg" not in s1 and s1["phase"] == "waiting"  # never heard
    assert s2["phase"] == "hands-off" and len(s2["reason"]) == EVENT_TEXT_MAX
    assert log["process"] == "usv0" and log["seq"] == 11 and len(log["events"]) == EVENTS_MAX
    assert log["events"][-1][:2] == [10.0, ""] and log["events"][-2][1] == "usv1"


def _run_log(tmp_path=None):
    """A three-step run of two vessels: it moves, an event, a bus obstacle appears."""
    header = make_header(planner="safe", dt_s=0.1, n_boats=2, boat_length_m=1.0, boat_width_m=0.8, goal=[10, 0],
                         obstacles=[[5.0, 5.0, 1.0, 0.0, 0.0]], source="usvlink fleet", vessels=["a", "b"],
                         waypoints=[[5, 0], [10, 0]], fleet="t", margin_m=0.3)
    steps = []
    for i in range(3):
        steps.append(make_step(
            i=i, t_s=0.1 * i, positions=[[i, 0.0], [i - 2.0, 0.0]], headings=[0.0, 0.1], speeds=[1.0, 1.0],
            slots=[[None, None], [i - 1.5, 0.0]], forces=None, reference=["goal", "slot"], repelled=[False] * 2,
            in_slot=[False] * 2, leader_at_goal=False,
            obstacles=[[5.0, 5.0, 1.0, 0.0, 0.0], [8.0, 1.0, 2.0, 0.0, 0.0]] if i == 2 else None,
            goal=[5.0, 0.0], goal_index=0, phase="underway", status={"a": "row", "b": "row" if i < 2 else "stale"},
            modes={"a": "GUIDED", "b": "GUIDED"}, phases={"a": "active", "b": "active"},
            events=[{"t_s": 0.1, "event": "b lost", "vessel": "b"}] if i == 1 else []))
    return header, json.loads(json.dumps(steps))  # as read back from the file


def test_replay_pages_follow_the_run_log():
    pages = ReplayPages(*_run_log())
    assert pages.duration_s == pytest.approx(0.2)
    assert pages.index_at(-1.0) == 0 and pages.index_at(0.15) == 1 and pages.index_at(99) == 2
    p0, p1, p2 = (pages.page(k) for k in range(3))
    json.dumps(p2)
    assert p0["source"] == "replay" and p0["leader"] == "a" and p0["step"] == 0 and p0["steps"] == 3
    assert [v["xy"] for v in p2["vessels"]] == [[2.0, 0.0], [0.0, 0.0]]
    assert p2["vessels"][0]["trail"] == [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
    assert p0["vessels"][0]["slot"] is None and p2["vessels"][1]["slot"] == [0.5, 0.0]
    assert [v["phase"] for v in p1["vessels"]] == [STEERED, STEERED]
    assert [v["phase"] for v in p2["vessels"]] == [STEERED, STALE]
    assert p0["events"] == [] and [e["text"] for e in p2["events"]] == ["b lost"]
    assert [o["id"] for o in p1["obstacles"]] == ["config-0"]
    assert [(o["source"], o["r_m"], o["margin_m"]) for o in p2["obstacles"]] == [("config", 1.0, 0.3), ("run", 2.0, 0.3)]
    assert p0["waypoints"] == [[5.0, 0.0], [10.0, 0.0]] and p0["goal"] == [5.0, 0.0]


def test_replay_of_a_sim_run_log_without_vessel_ids_or_statuses():
    header, steps = _run_log()
    del header["vessels"]
    for s in steps:
        del s["status"], s["phases"], s["modes"]
    page = ReplayPages(header, steps).page(0)
    assert [v["id"] for v in page["vessels"]] == ["boat0", "boat1"]
    assert all(v["phase"] == STEERED for v in page["vessels"])
