"""The parameters an emulated boat honours, under ArduRover 4.6 names and the newer aliases.

Defaults are ArduRover's, but for what SITL's stock parameter files set for the SITL-faithful
hulls (MODEL_DEFAULTS: ``emulator.model`` rudder or skid).

One value per parameter; every name (old and new) reads and writes it, the
way a client written for either firmware expects. PARAM_VALUE carries floats
(integer parameters are cast, as ArduPilot does), with the MAV_PARAM_TYPE of
the real parameter.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from usvlink.config import ConfigError
from usvlink.mavlink.wire import mavlink

REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT8 = mavlink.MAV_PARAM_TYPE_INT8
INT16 = mavlink.MAV_PARAM_TYPE_INT16
INT32 = mavlink.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    default: float
    param_type: int
    aliases: tuple[str, ...] = ()
    lo: float = -math.inf
    hi: float = math.inf
    models: tuple[str, ...] = ()  # the emulator.model values whose boats have it; empty: every boat


SITL_HULLS = ("rudder", "skid")  # the hulls that run ArduRover's controllers (sim/rover_control.py)

PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("WP_SPEED", 2.0, REAL32, lo=0.0, hi=100.0),
    ParamSpec("WP_RADIUS", 2.0, REAL32, lo=0.0, hi=1000.0),
    ParamSpec("LOIT_RADIUS", 2.0, REAL32, lo=0.0, hi=1000.0),
    ParamSpec("GUID_TIMEOUT", 3.0, REAL32, lo=0.1, hi=3600.0),
    ParamSpec("FS_GCS_ENABLE", 0, INT8, lo=0, hi=2),
    ParamSpec("FS_GCS_TIMEOUT", 5.0, REAL32, lo=0.0, hi=3600.0),
    ParamSpec("FS_TIMEOUT", 1.5, REAL32, lo=0.0, hi=3600.0),  # a failsafe must last this long to act
    ParamSpec("FS_ACTION", 2, INT8, lo=0, hi=6),
    ParamSpec("FS_THR_ENABLE", 1, INT8, lo=0, hi=2),  # the radio (throttle) failsafe; Rover's default is on
    ParamSpec("BATT_LOW_VOLT", 0.0, REAL32, lo=0.0, hi=1000.0),  # 0: no voltage failsafe (Rover's default)
    ParamSpec("BATT_LOW_TIMER", 10, INT8, lo=0, hi=120),  # seconds below BATT_LOW_VOLT before it acts
    ParamSpec("BATT_FS_LOW_ACT", 0, INT8, lo=0, hi=5),  # 0 none, 1 RTL, 2 HOLD, 3/4 SmartRTL, 5 disarm
    ParamSpec("FS_EKF_ACTION", 1, INT8, lo=0, hi=2),  # 0 nothing, 1 HOLD (Rover's default), 2 report only
    ParamSpec("FS_EKF_THRESH", 0.8, REAL32, lo=0.0, hi=100.0),  # variances at or over it are bad; 0: no EKF check
    ParamSpec("SYSID_THISMAV", 1, INT16, aliases=("MAV_SYSID",), lo=1, hi=255),
    ParamSpec("SYSID_MYGCS", 255, INT16, aliases=("MAV_GCS_SYSID",), lo=1, hi=255),
    # 1: act only on packets from SYSID_MYGCS and its own sysid (newer firmware: MAV_OPTIONS bit 0)
    ParamSpec("SYSID_ENFORCE", 0, INT8, lo=0, hi=1),
    ParamSpec("ARMING_CHECK", 1, INT32),
    # what drives the boat: 26 ground steering and 70 throttle (ArduRover's defaults: a rudder boat), or
    # 73 / 74 throttle left / right (two thrusters, a skid boat); MODEL_DEFAULTS set them per hull
    ParamSpec("SERVO1_FUNCTION", 26, INT16, lo=-1, hi=200),
    ParamSpec("SERVO3_FUNCTION", 70, INT16, lo=-1, hi=200),
    # AP_Scheduler's LOOP_RATE: the main loop, on whose ticks telemetry goes out (sim/streams.py);
    # Rover's default 50 Hz, the documented 50..400; read at boot, as ArduPilot needs a reboot for it
    ParamSpec("SCHED_LOOP_RATE", 50, INT16, lo=50, hi=400),
    # the controllers of the SITL-faithful hulls (sim/rover_control.py), ArduRover's own defaults; the
    # kinematic boat has none of them. SITL's stock files change some (MODEL_DEFAULTS below).
    ParamSpec("CRUISE_SPEED", 2.0, REAL32, lo=0.0, hi=100.0, models=SITL_HULLS),
    ParamSpec("CRUISE_THROTTLE", 50, INT8, lo=0, hi=100, models=SITL_HULLS),
    ParamSpec("ATC_STR_ANG_P", 2.0, REAL32, lo=1.0, hi=10.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_RAT_FF", 0.2, REAL32, lo=0.0, hi=3.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_RAT_P", 0.2, REAL32, lo=0.0, hi=2.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_RAT_I", 0.2, REAL32, lo=0.0, hi=2.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_RAT_IMAX", 1.0, REAL32, lo=0.0, hi=1.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_RAT_MAX", 120.0, REAL32, lo=0.0, hi=1000.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_ACC_MAX", 120.0, REAL32, lo=0.0, hi=1000.0, models=SITL_HULLS),
    ParamSpec("ATC_STR_DEC_MAX", 0.0, REAL32, lo=0.0, hi=1000.0, models=SITL_HULLS),
    ParamSpec("ATC_TURN_MAX_G", 0.6, REAL32, lo=0.1, hi=10.0, models=SITL_HULLS),
    ParamSpec("ATC_SPEED_P", 0.2, REAL32, lo=0.0, hi=2.0, models=SITL_HULLS),
    ParamSpec("ATC_SPEED_I", 0.2, REAL32, lo=0.0, hi=2.0, models=SITL_HULLS),
    ParamSpec("ATC_SPEED_IMAX", 1.0, REAL32, lo=0.0, hi=1.0, models=SITL_HULLS),
    ParamSpec("ATC_ACCEL_MAX", 1.0, REAL32, lo=0.0, hi=10.0, models=SITL_HULLS),
    ParamSpec("ATC_DECEL_MAX", 0.0, REAL32, lo=0.0, hi=10.0, models=SITL_HULLS),
    ParamSpec("ATC_BRAKE", 1, INT8, lo=0, hi=1, models=SITL_HULLS),
    ParamSpec("ATC_STOP_SPEED", 0.1, REAL32, lo=0.0, hi=0.5, models=SITL_HULLS),
    ParamSpec("MOT_SLEWRATE", 100, INT16, lo=0, hi=1000, models=SITL_HULLS),
    ParamSpec("MOT_SPD_SCA_BASE", 1.0, REAL32, lo=0.0, hi=10.0, models=SITL_HULLS),
    ParamSpec("MOT_THR_MAX", 100, INT8, lo=5, hi=100, models=SITL_HULLS),
    ParamSpec("LOIT_TYPE", 0, INT8, lo=0, hi=2, models=SITL_HULLS),
    ParamSpec("TURN_RADIUS", 0.9, REAL32, lo=0.0, hi=100.0, models=SITL_HULLS),
    ParamSpec("WP_PIVOT_ANGLE", 60.0, REAL32, lo=0.0, hi=360.0, models=SITL_HULLS),
    ParamSpec("WP_PIVOT_RATE", 60.0, REAL32, lo=0.0, hi=360.0, models=SITL_HULLS),
    ParamSpec("LOIT_SPEED_GAIN", 0.5, REAL32, lo=0.0, hi=5.0, models=SITL_HULLS),
)

# What SITL's stock parameter files set (Tools/autotest/default_params): rover.parm + motorboat.parm for
# the rudder boat (sim_vehicle.py -f motorboat), and rover-skid.parm on top for the skid boat.
_ROVER_PARM = {"ATC_SPEED_P": 0.1, "ATC_STR_RAT_FF": 0.75, "CRUISE_SPEED": 5.0, "CRUISE_THROTTLE": 30,
               "WP_RADIUS": 3.0, "WP_SPEED": 5.0}
_SKID_SERVOS = {"SERVO1_FUNCTION": 73, "SERVO3_FUNCTION": 74}
MODEL_DEFAULTS: dict[str, dict[str, float]] = {
    "kinematic": _SKID_SERVOS,  # the paper's boat turns on the spot
    "rudder": _ROVER_PARM,
    "skid": {**_ROVER_PARM, **_SKID_SERVOS, "ATC_STR_RAT_FF": 0.2, "CRUISE_SPEED": 3.0, "CRUISE_THROTTLE": 75,
             "WP_SPEED": 3.0},
}


class ParamTable:
    """Values by canonical name; ``names`` lists every name (aliases too) in index order."""

    def __init__(self, overrides: dict | None = None, path: str = "emulator.params", model: str = "kinematic"):
        self._spec: dict[str, ParamSpec] = {}
        self._canonical: dict[str, str] = {}
        self.names: list[str] = []
        specs = [spec for spec in PARAMS if not spec.models or model in spec.models]
        for spec in specs:
            for n in (spec.name, *spec.aliases):
                self._canonical[n] = spec.name
                self.names.append(n)
            self._spec[spec.name] = spec
        self._values = {s.name: float(s.default) for s in specs}
        for name, value in MODEL_DEFAULTS[model].items():
            self._values[name] = float(value)
        for name, value in (overrides or {}).items():
            if name not in self._canonical:
                raise ConfigError(f"{path}.{name}", f"not a parameter the emulator honours (known: {', '.join(self.names)})")
            if self.set(name, value) is None:
                spec = self._spec[self._canonical[name]]
                raise ConfigError(f"{path}.{name}", f"must be between {spec.lo:g} and {spec.hi:g}")

    def __contains__(self, name: str) -> bool:
        return name in self._canonical

    def __getitem__(self, name: str) -> float:
        return self._values[self._canonical[name]]

    def param_type(self, name: str) -> int:
        return self._spec[self._canonical[name]].param_type

    def index(self, name: str) -> int:
        return self.names.index(name)

    def set(self, name: str, value: float) -> str | None:
        """Set by any name; returns the canonical name, or None if unknown or out of range."""
        canon = self._canonical.get(name)
        if canon is None or not math.isfinite(value):
            return None
        spec = self._spec[canon]
        if not spec.lo <= value <= spec.hi:
            return None
        if spec.param_type != REAL32:
            value = float(round(value))
        self._values[canon] = float(value)
        return canon
