"""Geodesy and frames: ArduPilot's flat-earth math, ENU <-> NED, headings."""
from __future__ import annotations

import math

from hypothesis import given, strategies as st

from usvlink import geo


def test_one_e7_degree_of_latitude():
    f = geo.LocalFrame.from_degrees(-35.0, 149.0)
    x, y = f.to_local(-35.0 * 1e7 + 1, 149.0 * 1e7)
    assert x == 0 and math.isclose(y, 0.011131884502145034)


def test_longitude_scaled_by_mid_latitude():
    f = geo.LocalFrame.from_degrees(60.0, 10.0)
    x, _ = f.to_local(60.0e7, 10.0e7 + 1000)
    assert math.isclose(x, 1000 * geo.LATLON_TO_M * 0.5, rel_tol=1e-9)


@given(st.floats(-80, 80), st.floats(-179, 179), st.floats(-2000, 2000), st.floats(-2000, 2000))
def test_round_trip(lat, lon, x, y):
    f = geo.LocalFrame.from_degrees(lat, lon)
    lat_e7, lon_e7 = f.to_global(x, y)
    x2, y2 = f.to_local(lat_e7, lon_e7)
    assert abs(x2 - x) < 1e-3 and abs(y2 - y) < 1e-6


def test_headings():
    assert math.isclose(geo.hdg_cdeg_to_enu_rad(0), math.pi / 2)       # north
    assert math.isclose(geo.hdg_cdeg_to_enu_rad(9000), 0.0, abs_tol=1e-12)  # east
    assert geo.enu_rad_to_hdg_cdeg(math.pi) == 27000                  # west
    assert geo.enu_rad_to_hdg_cdeg(-math.pi / 2) == 18000             # south
    assert geo.ned_to_enu(1.0, 2.0) == (2.0, 1.0)


@given(st.floats(-20, 20))
def test_wrap_pi_range(a):
    w = geo.wrap_pi(a)
    assert -math.pi < w <= math.pi
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)
