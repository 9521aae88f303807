"""Bus messages: encode/decode round trip and rejection of malformed samples."""
import json
import math

import pytest
from hypothesis import given, strategies as st

from usvlink.bus.schema import (MAX_PAYLOAD_BYTES, Formation, Obstacle, SchemaError, VesselState,
                                decode, encode)

ids = st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)
finite = st.floats(allow_nan=False, allow_infinity=False, min_value=-1e6, max_value=1e6)


@given(id=ids, lat=st.floats(-90, 90), lon=st.floats(-180, 180),
       hdg=st.floats(0, 359.999), speed=st.floats(0, 100), vn=st.floats(-100, 100),
       mode=st.sampled_from(["GUIDED", "HOLD", ""]), commanded=st.booleans(), stamp=finite)
def test_state_round_trip(id, lat, lon, hdg, speed, vn, mode, commanded, stamp):
    s = VesselState(id=id, lat_deg=lat, lon_deg=lon, heading_deg=hdg, speed_mps=speed, vn_mps=vn,
                    mode=mode, commanded=commanded, stamp_unix=stamp)
    assert decode(VesselState, encode(s)) == s


@given(source=ids, id=ids, radius=st.floats(0.01, 10_000), ttl=st.floats(0.001, 86_400))
def test_obstacle_round_trip(source, id, radius, ttl):
    o = Obstacle(source=source, id=id, lat_deg=-35.0, lon_deg=149.0, radius_m=radius, ttl_s=ttl, ve_mps=0.5)
    assert decode(Obstacle, encode(o)) == o


def test_formation_round_trip_with_optionals():
    f = Formation(leader_id="usv0", heading_deg=45.0, goal_index=2, goal_lat_deg=-35.1, goal_lon_deg=149.2,
                  origin_lat_deg=-35.0, origin_lon_deg=149.0, leader_at_goal=True, phase="underway",
                  slots={"usv1": 0, "usv2": 1})
    assert decode(Formation, encode(f)) == f
    bare = Formation(leader_id="usv0", heading_deg=0.0)
    assert decode(Formation, encode(bare)) == bare
    assert "goal_lat_deg" not in json.loads(encode(bare))  # absent optionals stay off the wire


def test_wire_format_is_versioned_json():
    body = json.loads(encode(VesselState(id="a", lat_deg=1, lon_deg=2, heading_deg=3, speed_mps=4)))
    assert body["v"] == 1 and body["type"] == "state" and body["lat_deg"] == 1.0


GOOD = {"v": 1, "type": "state", "id": "usv0", "lat_deg": -35.0, "lon_deg": 149.0,
        "heading_deg": 90.0, "speed_mps": 1.5}


def _with(**kw):
    body = dict(GOOD)
    for k, v in kw.items():
        if v is ...:
            del body[k]
        else:
            body[k] = v
    return json.dumps(body).encode()


def test_unknown_extra_fields_are_ignored():
    assert decode(VesselState, _with(future_field=[1, 2])).id == "usv0"


@pytest.mark.parametrize("data, reason", [
    (b"", "not_json"),
    (b"\xff\xfe garbage", "not_json"),
    (b"[1, 2]", "not_json"),
    (b'{"v": 1, "lat_deg": NaN}', "not_json"),
    (b'{"v": 1, "lat_deg": Infinity}', "not_json"),
    (b"[" * 100_000, "too_large"),
    (b"{" + b" " * MAX_PAYLOAD_BYTES + b"}", "too_large"),
    (_with(v=2), "bad_version"),
    (_with(v=True), "bad_version"),
    (_with(v=...), "bad_version"),
    (_with(type="obstacle"), "wrong_type"),
    (_with(id=...), "missing_field"),
    (_with(lat_deg=None), "missing_field"),
    (_with(lat_deg="-35"), "bad_field"),
    (_with(lat_deg=True), "bad_field"),
    (_with(lat_deg=91.0), "bad_field"),
    (_with(lon_deg=-180.5), "bad_field"),
    (_with(heading_deg=360.0), "bad_field"),
    (_with(speed_mps=-0.1), "bad_field"),
    (_with(id="a/b"), "bad_field"),
    (_with(id="**"), "bad_field"),
    (_with(id="x" * 33), "bad_field"),
    (_with(commanded=1), "bad_field"),
    (_with(mode=5), "bad_field"),
    (_with(mode="M" * 33), "bad_field"),
])
def test_malformed_state_is_rejected_with_a_reason(data, reason):
    with pytest.raises(SchemaError) as e:
        decode(VesselState, data)
    assert e.value.reason == reason


@pytest.mark.parametrize("field, value", [("radius_m", 0.0), ("radius_m", -1.0), ("ttl_s", 0.0),
                                          ("ttl_s", 1e9), ("vn_mps", 1e3)])
def test_obstacle_limits(field, value):
    body = {"v": 1, "type": "obstacle", "source": "radar", "id": "t1", "lat_deg": 0.0, "lon_deg": 0.0,
            "radius_m": 5.0, "ttl_s": 10.0, field: value}
    with pytest.raises(SchemaError, match=field):
        decode(Obstacle, json.dumps(body).encode())


def test_bad_slot_map_rejected():
    body = {"v": 1, "type": "formation", "leader_id": "usv0", "heading_deg": 0.0, "slots": {"usv1": -1}}
    with pytest.raises(SchemaError):
        decode(Formation, json.dumps(body).encode())


def test_encode_refuses_invalid_messages():
    with pytest.raises(SchemaError):
        encode(VesselState(id="usv0", lat_deg=95.0, lon_deg=0, heading_deg=0, speed_mps=0))
    with pytest.raises(ValueError):
        encode(VesselState(id="usv0", lat_deg=math.nan, lon_deg=0, heading_deg=0, speed_mps=0))
