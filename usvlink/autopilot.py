"""What each boat's autopilot says about the boat, against what the config tells the planner.

The planner plans one boat model for the fleet, from the config (``boat``, ``limits``,
``steering``). ArduRover knows some of it itself: which outputs drive the boat (SERVOn_FUNCTION:
26 ground steering is a rudder boat, 73 and 74 throttle left and right are two thrusters, a skid
boat), its turning circle (TURN_RADIUS), the cap of every velocity target (WP_SPEED) and its
heading controller's gain (ATC_STR_ANG_P, which the service leads); LOIT_RADIUS is reported (a
held boat wanders inside it, but by how much depends on the hull: SITL's rudder boat 2.7-3.8 m
with 2 m, its skid boat 1.1-1.2 m, so boat.hold_radius_m stays the config's). The service reads these at start-up (PARAM_REQUEST_READ) and says, per vessel,
where the autopilot and the config disagree, before the formation starts. Pure: values in, texts out.
"""
from __future__ import annotations

from typing import Optional

PARAMS_ASKED = ("SERVO1_FUNCTION", "SERVO2_FUNCTION", "SERVO3_FUNCTION", "TURN_RADIUS", "WP_SPEED", "LOIT_RADIUS",
                "ATC_STR_ANG_P")
GROUND_STEERING = 26
THROTTLE_LEFT, THROTTLE_RIGHT = 73, 74


def steering_kind(params: dict) -> Optional[str]:
    """"skid" (both 73 and 74 among the servo functions), "rudder" (26), or None (not known yet)."""
    functions = {int(v) for k, v in params.items() if k.startswith("SERVO") and k.endswith("_FUNCTION")}
    if {THROTTLE_LEFT, THROTTLE_RIGHT} <= functions:
        return "skid"
    if GROUND_STEERING in functions:
        return "rudder"
    return None


def summary(params: dict) -> str:
    """The autopilot's word on the boat, for the start-up report."""
    kind = steering_kind(params)
    parts = [f"{kind} steering" if kind else "steering unknown"]
    for name, unit in (("TURN_RADIUS", " m"), ("WP_SPEED", " m/s"), ("LOIT_RADIUS", " m"), ("ATC_STR_ANG_P", "")):
        if name in params:
            parts.append(f"{name} {params[name]:g}{unit}")
    return ", ".join(parts)


def disagreements(cfg, params: dict) -> list[str]:
    """Where the autopilot's parameters (name -> value, those it answered) and the FleetConfig differ in
    what the planner relies on."""
    out = []
    kind = steering_kind(params)
    if kind is not None and kind != cfg.boat.steering:
        fns = ", ".join(f"{k} {int(v)}" for k, v in sorted(params.items()) if k.endswith("_FUNCTION"))
        out.append(f"the autopilot drives a {kind} boat ({fns}); the config plans boat.steering {cfg.boat.steering}")
    if cfg.boat.steering == "rudder" and "TURN_RADIUS" in params:
        r = params["TURN_RADIUS"]
        if abs(r - cfg.boat.turn_radius_m) > 0.1 * cfg.boat.turn_radius_m:
            out.append(f"TURN_RADIUS {r:g} m on the autopilot; the config plans boat.turn_radius_m "
                       f"{cfg.boat.turn_radius_m:g}")
    if "WP_SPEED" in params:
        fastest = max(cfg.limits.leader_speed_mps, cfg.limits.follower_max_speed_mps)
        if params["WP_SPEED"] + 1e-6 < fastest:
            out.append(f"WP_SPEED {params['WP_SPEED']:g} m/s caps every velocity target below the "
                       f"{fastest:g} m/s the config plans")
    p = cfg.steering.atc_str_ang_p
    if p is not None and "ATC_STR_ANG_P" in params and abs(params["ATC_STR_ANG_P"] - p) > 0.05 * p:
        out.append(f"ATC_STR_ANG_P {params['ATC_STR_ANG_P']:g} on the autopilot; headings are led for "
                   f"steering.atc_str_ang_p {p:g}")
    return out
