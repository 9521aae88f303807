"""WGS84 <-> the planner's local frame, with ArduPilot's own flat-earth math.

The planner works in local ENU metres (x east, y north), angles counter-clockwise
from +x. MAVLink speaks degE7, NED and clockwise-from-north centidegrees. These
functions are the one place where the two meet, so that the planner, the
emulator and a real autopilot agree to the millimetre (ArduPilot's Location:
1e-7 deg of latitude = LATLON_TO_M, longitude scaled by max(cos(mid-lat), 0.01)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

LATLON_TO_M = 0.011131884502145034  # metres per 1e-7 degree of latitude (ArduPilot LOCATION_SCALING_FACTOR)


def longitude_scale(lat_e7: float) -> float:
    return max(math.cos(math.radians(lat_e7 * 1e-7)), 0.01)


def wrap_longitude_e7(lon_e7: float) -> float:
    while lon_e7 > 1_800_000_000:
        lon_e7 -= 3_600_000_000
    while lon_e7 < -1_800_000_000:
        lon_e7 += 3_600_000_000
    return lon_e7


def ne_offset_m(lat1_e7: float, lon1_e7: float, lat2_e7: float, lon2_e7: float) -> tuple[float, float]:
    """(north, east) metres from point 1 to point 2, scaled at their mid-latitude."""
    north = (lat2_e7 - lat1_e7) * LATLON_TO_M
    east = wrap_longitude_e7(lon2_e7 - lon1_e7) * LATLON_TO_M * longitude_scale((lat1_e7 + lat2_e7) / 2)
    return north, east


def offset_e7(lat_e7: float, lon_e7: float, north_m: float, east_m: float) -> tuple[float, float]:
    """Move a point by (north, east) metres; longitude scaled at the mid-latitude (Location::offset_latlng)."""
    dlat = north_m / LATLON_TO_M
    dlon = east_m / LATLON_TO_M / longitude_scale(lat_e7 + dlat / 2)
    return lat_e7 + dlat, wrap_longitude_e7(lon_e7 + dlon)


@dataclass(frozen=True)
class LocalFrame:
    """The local ENU frame anchored at an origin given in degE7."""

    origin_lat_e7: float
    origin_lon_e7: float

    @classmethod
    def from_degrees(cls, lat_deg: float, lon_deg: float) -> "LocalFrame":
        return cls(lat_deg * 1e7, lon_deg * 1e7)

    def to_local(self, lat_e7: float, lon_e7: float) -> tuple[float, float]:
        """degE7 -> (x east, y north) metres."""
        north, east = ne_offset_m(self.origin_lat_e7, self.origin_lon_e7, lat_e7, lon_e7)
        return east, north

    def to_global(self, x_m: float, y_m: float) -> tuple[float, float]:
        """(x east, y north) metres -> degE7 (floats; round when packing MAVLink)."""
        return offset_e7(self.origin_lat_e7, self.origin_lon_e7, y_m, x_m)


# ---------------------------------------------------------------- angles and vectors between frames

def wrap_pi(a: float) -> float:
    """Wrap an angle into (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def compass_to_enu_rad(heading_rad_cw_from_north: float) -> float:
    """A compass heading (clockwise from north, as ATTITUDE.yaw) -> ENU yaw (counter-clockwise from east)."""
    return wrap_pi(math.pi / 2 - heading_rad_cw_from_north)


def enu_to_compass_rad(yaw_enu_rad: float) -> float:
    """ENU yaw -> compass heading in (-pi, pi] (ATTITUDE.yaw convention)."""
    return wrap_pi(math.pi / 2 - yaw_enu_rad)


def hdg_cdeg_to_enu_rad(hdg_cdeg: int) -> float:
    """GLOBAL_POSITION_INT.hdg (cdeg, 0..35999, clockwise from north) -> ENU yaw."""
    return compass_to_enu_rad(math.radians(hdg_cdeg / 100.0))


def enu_rad_to_hdg_cdeg(yaw_enu_rad: float) -> int:
    """ENU yaw -> GLOBAL_POSITION_INT.hdg centidegrees in 0..35999."""
    return int(round(math.degrees(enu_to_compass_rad(yaw_enu_rad)) * 100)) % 36000


def ned_to_enu(north: float, east: float) -> tuple[float, float]:
    """A horizontal NED vector -> (x east, y north)."""
    return east, north


def enu_to_ned(x_east: float, y_north: float) -> tuple[float, float]:
    """An ENU vector -> (north, east)."""
    return y_north, x_east
