"""Where a vessel we cannot see may be, as circles for the planner (which takes obstacles as circles).

A lost vessel (stale telemetry, or a peer whose bus state is old) keeps driving on its last target
until that times out, then brakes: ArduRover holds a velocity target for 3 s after it arrived
(boat.guid_timeout_s), and we kept sending targets until its telemetry went stale. So it may be anywhere on the
straight run from its last report along its last velocity, as far as it can have gone by now:
:func:`run_out_m`. That region is a capsule (the hull circle swept along the run), given to the
planner as a row of circles (:func:`capsule_circles`). One circle round the whole run would block
a disc as wide as the run is long (11 m at 2 m/s): across the neighbouring slots of a formation,
where the capsule blocks only the lane the vessel can be in. The circles are still (velocity 0):
the region grows with the report's age instead, and is given as it will be a little ahead
(``lookahead_s``), so that it does not grow into a motion the planner has just allowed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

CIRCLE_OVER_HULL = 1.25  # circle radius per hull radius: circles 1.5 hull radii apart cover the capsule


def run_out_m(speed_mps: float, age_s: float, drive_s: float, brake_decel_mps2: float) -> float:
    """How far a vessel last seen at ``speed_mps`` can have gone ``age_s`` later: on at that speed for
    ``drive_s`` (its last target still in force), then braking at ``brake_decel_mps2`` to a stop."""
    v = max(speed_mps, 0.0)
    age = max(age_s, 0.0)
    if age <= drive_s:
        return v * age
    tb = min(age - drive_s, v / brake_decel_mps2)
    return v * drive_s + v * tb - 0.5 * brake_decel_mps2 * tb * tb


def capsule_circles(x_m: float, y_m: float, vx_mps: float, vy_mps: float, length_m: float,
                    hull_radius_m: float) -> list[tuple[float, float, float]]:
    """Circles (x, y, radius) covering the hull circle swept ``length_m`` from (x, y) along the velocity:
    radius CIRCLE_OVER_HULL x hull, at most 1.5 hull radii apart (each pair's lens then spans the
    hull's width: (1.25 r)^2 = r^2 + (0.75 r)^2)."""
    speed = math.hypot(vx_mps, vy_mps)
    if length_m <= 1e-6 or speed <= 1e-9:
        return [(x_m, y_m, hull_radius_m)]
    ux, uy = vx_mps / speed, vy_mps / speed
    n = math.ceil(length_m / (1.5 * hull_radius_m)) + 1
    r = CIRCLE_OVER_HULL * hull_radius_m
    return [(x_m + ux * length_m * k / (n - 1), y_m + uy * length_m * k / (n - 1), r) for k in range(n)]


@dataclass(frozen=True)
class LostReach:
    """How far the fleet's lost vessels can go: ``drive_s`` on their last velocity (the telemetry
    timeout, during which we still sent targets, plus the guided timeout), then braking."""

    drive_s: float
    brake_decel_mps2: float
    hull_radius_m: float
    lookahead_s: float

    def circles(self, x_m: float, y_m: float, vx_mps: float, vy_mps: float, age_s: float) -> list:
        """A vessel last seen at (x, y) moving at (vx, vy), ``age_s`` ago: the capsule of its run-out as
        it will be ``lookahead_s`` from now, as circles (x, y, radius)."""
        run = run_out_m(math.hypot(vx_mps, vy_mps), age_s + self.lookahead_s, self.drive_s, self.brake_decel_mps2)
        return capsule_circles(x_m, y_m, vx_mps, vy_mps, run, self.hull_radius_m)
