"""The bus's pure logic: peers, liveliness, obstacle TTL against the caller's clock, drops counted."""
import json

import pytest
from hypothesis import given, settings, strategies as st

from usvlink.bus import keys
from usvlink.bus.schema import Formation, Obstacle, VesselState, encode
from usvlink.bus.view import BusView
from usvlink.geo import LocalFrame

F = "demo"


def state(vid="usv2", **kw):
    base = dict(id=vid, lat_deg=-35.0, lon_deg=149.0, heading_deg=10.0, speed_mps=1.0)
    base.update(kw)
    return VesselState(**base)


def obstacle(oid="o1", ttl=10.0, **kw):
    base = dict(source="radar", id=oid, lat_deg=-35.0, lon_deg=149.0, radius_m=4.0, ttl_s=ttl)
    base.update(kw)
    return Obstacle(**base)


def put_obstacle(view, o, now):
    view.apply_sample(keys.obstacle_key(F, o.source, o.id), encode(o), False, now)


def test_obstacle_expires_after_ttl_of_the_callers_clock():
    v = BusView(F)
    put_obstacle(v, obstacle(ttl=5.0), now=100.0)
    assert [a.obstacle.id for a in v.snapshot(104.999).obstacles] == ["o1"]
    snap = v.snapshot(105.0)
    assert snap.obstacles == () and snap.counters["obstacles.expired"] == 1


def test_republishing_refreshes_the_ttl_and_replaces_the_obstacle():
    v = BusView(F)
    put_obstacle(v, obstacle(ttl=5.0), now=0.0)
    put_obstacle(v, obstacle(ttl=5.0, radius_m=9.0), now=4.0)
    (a,) = v.snapshot(8.0).obstacles
    assert a.obstacle.radius_m == 9.0 and a.expires_s == 9.0
    assert v.snapshot(9.0).obstacles == ()


def test_delete_withdraws_an_obstacle_before_its_ttl():
    v = BusView(F)
    put_obstacle(v, obstacle("a"), 0.0)
    put_obstacle(v, obstacle("b"), 0.0)
    v.apply_sample(keys.obstacle_key(F, "radar", "a"), b"", True, 1.0)
    assert [a.obstacle.id for a in v.snapshot(1.0).obstacles] == ["b"]


def test_obstacles_from_different_sources_with_the_same_id_are_distinct():
    v = BusView(F)
    put_obstacle(v, obstacle("t1"), 0.0)
    put_obstacle(v, obstacle("t1", source="ais"), 0.0)
    assert [a.key for a in v.snapshot(0.0).obstacles] == [("ais", "t1"), ("radar", "t1")]


def test_obstacle_flood_is_bounded_and_counted():
    v = BusView(F, max_obstacles=3)
    for i in range(5):
        put_obstacle(v, obstacle(f"o{i}", ttl=1.0), 0.0)
    snap = v.snapshot(0.5)
    assert len(snap.obstacles) == 3 and snap.counters["dropped.obstacle_limit"] == 2
    put_obstacle(v, obstacle("late", ttl=1.0), 2.0)  # the old ones have expired: room again
    assert [a.obstacle.id for a in v.snapshot(2.0).obstacles] == ["late"]


def test_moving_obstacle_to_local_is_carried_forward():
    frame = LocalFrame.from_degrees(-35.0, 149.0)
    v = BusView(F)
    put_obstacle(v, obstacle(ve_mps=2.0, vn_mps=-1.0), 10.0)
    (a,) = v.snapshot(10.0).obstacles
    x0, y0, r, vx, vy = a.to_local(frame)
    x1, y1, *_ = a.to_local(frame, now_s=13.0)
    assert (x0, y0, r, vx, vy) == pytest.approx((0, 0, 4.0, 2.0, -1.0), abs=1e-9)
    assert (x1, y1) == pytest.approx((6.0, -3.0))


def test_peers_exclude_own_vessels_and_carry_liveliness():
    v = BusView(F, own_ids=["usv0"])
    v.apply_sample(keys.state_key(F, "usv0"), encode(state("usv0")), False, 1.0)
    v.apply_sample(keys.state_key(F, "usv2"), encode(state("usv2")), False, 1.0)
    snap = v.snapshot(1.0)
    assert list(snap.peers) == ["usv2"] and not snap.peers["usv2"].alive
    assert snap.counters["states.own"] == 1
    v.apply_liveliness(keys.alive_key(F, "usv2"), True)
    assert v.snapshot(2.0).peers["usv2"].alive and v.snapshot(2.0).peers["usv2"].age_s(2.0) == 1.0
    v.apply_liveliness(keys.alive_key(F, "usv2"), False)
    snap = v.snapshot(3.0)
    assert not snap.peers["usv2"].alive and "usv2" not in snap.alive
    assert snap.peers["usv2"].state.heading_deg == 10.0  # last known state kept: the service makes it an obstacle


def test_latest_state_wins():
    v = BusView(F)
    for t, hdg in ((1.0, 10.0), (2.0, 20.0)):
        v.apply_sample(keys.state_key(F, "usv2"), encode(state(heading_deg=hdg)), False, t)
    p = v.snapshot(2.0).peers["usv2"]
    assert p.state.heading_deg == 20.0 and p.received_s == 2.0


def test_each_leaders_newest_reference_is_kept_and_an_older_seq_of_its_term_dropped():
    v = BusView(F)
    put = lambda f, now: v.apply_sample(keys.formation_key(F), encode(f), False, now)  # noqa: E731
    put(Formation(leader_id="usv0", heading_deg=30.0, term=1, seq=5), 1.0)
    put(Formation(leader_id="usv0", heading_deg=31.0, term=1, seq=4), 1.1)  # reordered: dropped
    put(Formation(leader_id="usv1", heading_deg=40.0, term=2, seq=0, slots={"usv2": 0}), 1.2)
    put(Formation(leader_id="usv0", heading_deg=32.0, term=1, seq=6), 1.3)
    snap = v.snapshot(2.0)
    got = {f.leader_id: (f.term, f.seq, f.heading_deg, t) for f, t in snap.formations}
    assert got == {"usv0": (1, 6, 32.0, 1.3), "usv1": (2, 0, 40.0, 1.2)}
    assert snap.counters["formation.old_seq"] == 1 and snap.formation.leader_id == "usv0"
    # a state says which leader and term its agent follows; older senders' states still decode
    s = state(leader_id="usv1", term=2)
    v.apply_sample(keys.state_key(F, "usv2"), encode(s), False, 2.0)
    assert v.snapshot(2.0).peers["usv2"].state.term == 2
    old = json.loads(encode(state()))
    old.pop("leader_id", None), old.pop("term", None)
    v.apply_sample(keys.state_key(F, "usv3"), json.dumps({**old, "id": "usv3"}).encode(), False, 2.1)
    assert v.snapshot(2.1).peers["usv3"].state.term == 0


def test_formation_is_kept_with_its_arrival_time():
    v = BusView(F)
    v.apply_sample(keys.formation_key(F), encode(Formation(leader_id="usv0", heading_deg=30.0)), False, 7.0)
    snap = v.snapshot(8.0)
    assert snap.formation.heading_deg == 30.0 and snap.formation_received_s == 7.0


@pytest.mark.parametrize("key, payload, deleted, reason", [
    (keys.state_key(F, "usv2"), b"\x00\x01garbage", False, "not_json"),
    (keys.state_key(F, "usv2"), encode(state("usv3")), False, "key_mismatch"),
    (keys.obstacle_key(F, "radar", "x"), encode(obstacle("y")), False, "key_mismatch"),
    (keys.state_key(F, "usv2"), b"", True, "unexpected_delete"),
    (keys.formation_key(F), encode(state()), False, "wrong_type"),
    ("usvlink/demo/whatever/else", encode(state()), False, "unknown_key"),
    (keys.state_key(F, "usv2"), json.dumps({"v": 9}).encode(), False, "bad_version"),
])
def test_malformed_samples_are_dropped_and_counted(key, payload, deleted, reason):
    v = BusView(F)
    v.apply_sample(key, payload, deleted, 0.0)
    snap = v.snapshot(0.0)
    assert snap.counters["dropped"] == 1 and snap.counters[f"dropped.{reason}"] == 1
    assert not snap.peers and not snap.obstacles and snap.formation is None


def test_a_validation_bug_is_counted_not_raised(monkeypatch):
    import usvlink.bus.view as view_mod

    def boom(*a):
        raise RuntimeError("bug")

    monkeypatch.setattr(view_mod, "decode", boom)
    v = BusView(F)
    v.apply_sample(keys.state_key(F, "usv2"), encode(state()), False, 0.0)
    assert v.snapshot(0.0).counters["dropped.internal"] == 1


@settings(max_examples=300, deadline=None)
@given(suffix=st.sampled_from(["vessels/usv2/state", "obstacles/radar/t1", "formation", "x"]),
       payload=st.one_of(st.binary(max_size=300),
                         st.dictionaries(st.sampled_from(["v", "type", "id", "lat_deg", "source", "ttl_s"]),
                                         st.one_of(st.none(), st.booleans(), st.integers(), st.floats(),
                                                   st.text(max_size=40)), max_size=6)
                         .map(lambda d: json.dumps(d).encode())),
       deleted=st.booleans())
def test_fuzzed_samples_never_raise_and_are_either_taken_or_counted(suffix, payload, deleted):
    v = BusView(F)
    v.apply_sample(f"usvlink/{F}/{suffix}", payload, deleted, 0.0)
    c = v.snapshot(0.0).counters
    taken = c.get("states.received", 0) + c.get("obstacles.received", 0) + c.get("formation.received", 0) \
        + c.get("obstacles.withdrawn", 0)
    assert taken + c.get("dropped", 0) == 1


def test_fleet_bus_queue_overflow_is_counted_and_the_rest_delivered():
    """What Zenoh callbacks do (enqueue without blocking), without a session: a full queue drops and counts."""
    from usvlink.bus import FleetBus
    from usvlink.config import ZenohConfig

    bus = FleetBus(ZenohConfig(), F, ["usv0"], queue_max=2)
    for hdg in (1.0, 2.0, 3.0):
        bus._enqueue((0, keys.state_key(F, "usv2"), encode(state(heading_deg=hdg)), False, None))
    snap = bus.poll(0.0)
    assert snap.counters["dropped.queue_full"] == 1 and snap.counters["states.received"] == 2
    assert snap.peers["usv2"].state.heading_deg == 2.0
    assert bus.poll(1.0).counters["dropped.queue_full"] == 1  # counted once, not again
