"""The bus within bounds (issue 14 item 5), on the pure view (usvlink.bus.view) and the wire schema:
obstacles too large or covering a boat refused, the cap keeps the nearest to the fleet's path,
replacement and withdrawal only by the publisher, strict JSON numbers, every drop noted; and the one
rule that limits repeated events and drop notices (usvlink.rate_limit)."""
from __future__ import annotations

import json

import pytest

from usvlink.bus import keys
from usvlink.bus.schema import Obstacle, SchemaError, decode, encode
from usvlink.bus.view import BusView
from usvlink.rate_limit import RepeatLimiter

F = "bounds"


def obstacle(oid="o1", source="radar", radius=4.0, lat=-35.0, lon=149.0, ttl=30.0) -> Obstacle:
    return Obstacle(source=source, id=oid, lat_deg=lat, lon_deg=lon, radius_m=radius, ttl_s=ttl)


def put(v: BusView, o: Obstacle, now=0.0, publisher="zid-a") -> None:
    v.apply_sample(keys.obstacle_key(F, o.source, o.id), encode(o), False, now, publisher)


def delete(v: BusView, source: str, oid: str, now=0.0, publisher="zid-a") -> None:
    v.apply_sample(keys.obstacle_key(F, source, oid), b"", True, now, publisher)


def ids(v: BusView, now=0.0) -> list:
    return [a.obstacle.id for a in v.snapshot(now).obstacles]


def test_an_obstacle_larger_than_the_limit_is_refused_and_noted():
    v = BusView(F, max_obstacle_radius_m=300.0)
    put(v, obstacle("huge", radius=10_000.0))
    put(v, obstacle("ok", radius=300.0))
    assert ids(v) == ["ok"]
    assert v.take_refusals() == [("radar", "huge", "radius 10000 m is over bus.max_obstacle_radius_m 300 m")]
    (notice,) = v.take_notices()
    assert notice == ("obstacle_radius", "obstacle radar/huge refused: radius 10000 m is over "
                                         "bus.max_obstacle_radius_m 300 m")
    assert v.snapshot(0.0).counters["dropped.obstacle_radius"] == 1


def test_an_obstacle_the_judge_finds_covering_a_boat_is_refused():
    v = BusView(F, judge=lambda o: (0.0, "it covers usv2 (radius 5 m)") if o.id == "on-usv2" else (10.0, None))
    put(v, obstacle("on-usv2"))
    put(v, obstacle("clear"))
    assert ids(v) == ["clear"]
    assert v.take_refusals() == [("radar", "on-usv2", "it covers usv2 (radius 5 m)")]


def test_a_full_table_keeps_the_obstacles_nearest_the_fleets_path():
    # the judge's distance from the path: the obstacle's longitude offset, in "metres"
    v = BusView(F, max_obstacles=3, judge=lambda o: (round((o.lon_deg - 149.0) * 1e4), None))
    for i, d in enumerate((50, 40, 30)):
        put(v, obstacle(f"far{i}", lon=149.0 + d * 1e-4))
    put(v, obstacle("farther", lon=149.0 + 60e-4))  # farther than all held: refused
    assert ids(v) == ["far0", "far1", "far2"] and v.take_refusals()[0][:2] == ("radar", "farther")
    put(v, obstacle("on-path", lon=149.0))  # on the path: the farthest held one goes
    assert ids(v) == ["far1", "far2", "on-path"]
    notices = v.take_notices()
    assert notices[-1][0] == "obstacle_evicted" and "radar/far0 (50 m from the fleet's path) dropped for " \
                                                    "radar/on-path (0 m)" in notices[-1][1]
    c = v.snapshot(0.0).counters
    assert c["dropped.obstacle_limit"] == 1 and c["dropped.obstacle_evicted"] == 1


def test_without_a_judge_a_full_table_refuses_the_newcomer():
    v = BusView(F, max_obstacles=1)
    put(v, obstacle("a"))
    put(v, obstacle("b"))
    assert ids(v) == ["a"] and v.take_refusals() == [("radar", "b", "1 obstacles held")]


def test_only_the_publisher_replaces_or_withdraws_its_obstacle():
    v = BusView(F)
    put(v, obstacle("rock"), publisher="zid-a")
    delete(v, "radar", "rock", publisher="zid-b")          # another session: refused
    delete(v, "radar", "rock", publisher=None)             # no session id at all: refused
    put(v, obstacle("rock", radius=0.1, ttl=0.01), publisher="zid-b")  # shrunk to nothing: refused
    (held,) = v.snapshot(1.0).obstacles
    assert held.obstacle.radius_m == 4.0 and held.publisher == "zid-a"
    c = v.snapshot(1.0).counters
    assert c["dropped.foreign_source"] == 3 and c.get("obstacles.withdrawn", 0) == 0
    assert [r for r, _ in v.take_notices()] == ["foreign_source"] * 3
    put(v, obstacle("rock", radius=5.0), publisher="zid-a")  # its own publisher: replaced
    delete(v, "radar", "rock", publisher="zid-a")            # and withdrawn
    assert ids(v, 1.0) == []


def test_once_expired_an_obstacle_key_is_anyones_again():
    v = BusView(F)
    put(v, obstacle("rock", ttl=1.0), publisher="zid-a")
    put(v, obstacle("rock", ttl=5.0), 2.0, publisher="zid-b")
    assert [a.publisher for a in v.snapshot(2.0).obstacles] == ["zid-b"]


def body(**kw) -> bytes:
    b = {"v": 1, "type": "obstacle", "source": "radar", "id": "o1", "lat_deg": -35.0, "lon_deg": 149.0,
         "radius_m": 4.0, "ttl_s": 30.0}
    b.update(kw)
    return json.dumps(b).encode()


@pytest.mark.parametrize("raw, reason", [
    (body(v=1.0), "bad_version"),
    (body(v=True), "bad_version"),
    (body(v="1"), "bad_version"),
    (body().replace(b'"radius_m": 4.0', b'"radius_m": NaN'), "not_json"),
    (body().replace(b'"radius_m": 4.0', b'"radius_m": Infinity'), "not_json"),
    (body().replace(b'"radius_m": 4.0', b'"radius_m": ' + b"4" * 1000), "not_json"),
    (body().replace(b'"radius_m": 4.0', b'"radius_m": 4.' + b"0" * 1000), "not_json"),
    (body().replace(b'"v": 1', b'"v": 1' + b"0" * 40), "not_json"),
])
def test_strict_json_numbers_and_an_integer_version(raw, reason):
    with pytest.raises(SchemaError) as e:
        decode(Obstacle, raw)
    assert e.value.reason == reason
    v = BusView(F)
    v.apply_sample(keys.obstacle_key(F, "radar", "o1"), raw, False, 0.0, "zid-a")
    assert ids(v) == [] and [r for r, _ in v.take_notices()] == [reason]


def test_ordinary_numbers_still_pass():
    o = decode(Obstacle, body(lat_deg=-35.123456789012345, radius_m=3, ttl_s=1e3))
    assert (o.radius_m, o.ttl_s) == (3.0, 1000.0)


def test_repeat_limiter_passes_the_first_then_one_per_period_with_the_count():
    lim = RepeatLimiter(10.0)
    assert lim.admit("stall", 0.0) == 0
    assert [lim.admit("stall", t) for t in (1.0, 2.0, 9.9)] == [None, None, None]
    assert lim.admit("other", 3.0) == 0  # per key
    assert lim.admit("stall", 10.0) == 3
    assert lim.admit("stall", 11.0) is None and lim.held() == {"stall": 1}
    assert lim.end("stall") == 1 and lim.admit("stall", 12.0) == 0  # a new run starts afresh
