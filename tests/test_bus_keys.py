"""The fleet's Zenoh key space: builders, parser, and that the subscribers' selectors match the keys."""
import pytest
import zenoh

from usvlink.bus import keys


def test_documented_keys():
    assert keys.state_key("demo", "usv0") == "usvlink/demo/vessels/usv0/state"
    assert keys.obstacle_key("demo", "radar", "t17") == "usvlink/demo/obstacles/radar/t17"
    assert keys.formation_key("demo") == "usvlink/demo/formation"
    assert keys.alive_key("demo", "usv0") == "usvlink/demo/alive/usv0"


@pytest.mark.parametrize("bad", ["", "a/b", "*", "**", "$*", "a b", "x" * 33, "@x", "é"])
def test_segments_that_would_break_the_key_space_are_refused(bad):
    with pytest.raises(ValueError):
        keys.state_key("demo", bad)
    with pytest.raises(ValueError):
        keys.obstacle_key(bad, "src", "id")


def test_parse_round_trip():
    assert keys.parse_key("demo", keys.state_key("demo", "usv3")) == keys.ParsedKey("state", vessel_id="usv3")
    assert keys.parse_key("demo", keys.obstacle_key("demo", "ais", "123")) == keys.ParsedKey(
        "obstacle", source="ais", obstacle_id="123")
    assert keys.parse_key("demo", keys.formation_key("demo")).kind == "formation"
    assert keys.parse_key("demo", keys.alive_key("demo", "usv0")) == keys.ParsedKey("alive", vessel_id="usv0")


@pytest.mark.parametrize("key", ["usvlink/other/formation", "usvlink/demo", "usvlink/demo/vessels/usv0",
                                 "usvlink/demo/vessels/usv0/state/x", "usvlink/demo/obstacles/radar",
                                 "usvlink/demo/formation/x", "usvlink/demox/formation", "usvlink/demo/misc"])
def test_parse_rejects_keys_outside_the_space(key):
    assert keys.parse_key("demo", key) is None


def test_selectors_match_exactly_their_fleet():
    """Checked with Zenoh's own key-expression matching, not string compares."""
    sel = zenoh.KeyExpr(keys.fleet_selector("demo"))
    for k in (keys.state_key("demo", "a"), keys.obstacle_key("demo", "s", "i"), keys.formation_key("demo")):
        assert sel.intersects(zenoh.KeyExpr(k))
    assert not sel.intersects(zenoh.KeyExpr(keys.state_key("demo2", "a")))
    assert zenoh.KeyExpr(keys.obstacles_selector("demo")).intersects(zenoh.KeyExpr(keys.obstacle_key("demo", "s", "i")))
    alive = zenoh.KeyExpr(keys.alive_selector("demo"))
    assert alive.intersects(zenoh.KeyExpr(keys.alive_key("demo", "usv0")))
    assert not alive.intersects(zenoh.KeyExpr(keys.state_key("demo", "usv0")))
