"""Is each boat following its targets? Commanded against achieved motion, per vessel, in vessel time.

The safety filter's guarantee assumes the boats go where they are told (docs/guarantee.md, Guarantee per
kind of boat). A boat that does not (a rudder boat given no way on, a fouled propeller, an autopilot
that ignores the targets, a current stronger than the boat) is found here: while velocity
targets of at least ``MIN_ASKED_MPS`` are sent, its speed along the asked course (its speed over
ground along its heading, projected onto the course) stays under ``FOLLOWING_SHARE`` of the
asked speed for ``NOT_FOLLOWING_S`` vessel seconds. Then it is not following: an event names it
("usv2 not following its targets: 0.01 m/s of 1.20 asked for 10 s"), and the tick no longer
plans it as a boat that goes where it is told: it is an obstacle to the others, moving as it
was seen to move, and it is held at its stopping point by a position target, which an
ArduRover boat drives to and holds in any steering kind. It is planned again once it has held
still there for ``REJOIN_S`` (a boat that follows a position target may follow velocity
targets again) and said so. A boat the planner itself holds still under way for HELD_LONG_S is named too (a rudder boat with a
boat or an obstacle ahead can neither turn nor back off). Pure: no clock; the tick calls it once a tick.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

MIN_ASKED_MPS = 0.3       # slower targets are not judged (a boat creeping to its slot is not failing)
FOLLOWING_SHARE = 0.25    # achieved along the course, of the asked speed
NOT_FOLLOWING_S = 10.0    # that long in a row (a rudder boat turning round takes some seconds to pick up)
REJOIN_S = 5.0            # held still this long: planned again
HELD_STILL_MPS = 0.3
HELD_LONG_S = 20.0        # a boat the planner holds still under way this long is named (it may be boxed in)


@dataclass(slots=True)
class Tracking:
    """One vessel's tracking state (kept by the tick in its FleetMember)."""

    asked: Optional[tuple] = None       # the velocity target sent at the last tick (vx, vy), if one was
    short_since_vt: Optional[float] = None  # vessel time it began falling short, while it does
    achieved_sum: float = 0.0           # speeds along the course while falling short (for the event)
    asked_sum: float = 0.0
    samples: int = 0
    following: bool = True
    still_since_vt: Optional[float] = None  # not following: held still since
    held_since_vt: Optional[float] = None   # under way, the planner has held it still since
    held_said: bool = False


def along_course(speed: float, heading: float, vx: float, vy: float) -> float:
    """The boat's speed along the asked course, from its speed and heading."""
    course = math.atan2(vy, vx)
    return speed * math.cos(heading - course)


def observe(tr: Tracking, vessel_id: str, t_vs: float, speed: float, heading: float) -> Optional[str]:
    """One tick's observation of a vessel (its clock, speed and heading as of the tick), against the target
    sent at the tick before. Returns the event, if its verdict changed."""
    if not tr.following:
        if abs(speed) < HELD_STILL_MPS:
            if tr.still_since_vt is None:
                tr.still_since_vt = t_vs
            elif t_vs - tr.still_since_vt >= REJOIN_S:
                tr.following, tr.still_since_vt, tr.asked = True, None, None
                return f"{vessel_id} held still at its stopping point: planned again"
        else:
            tr.still_since_vt = None
        return None
    asked = tr.asked
    asked_mps = math.hypot(*asked) if asked is not None else 0.0
    if asked is None or asked_mps < MIN_ASKED_MPS:
        tr.short_since_vt = None
        return None
    achieved = along_course(speed, heading, *asked)
    if achieved >= FOLLOWING_SHARE * asked_mps:
        tr.short_since_vt = None
        return None
    if tr.short_since_vt is None:
        tr.short_since_vt, tr.achieved_sum, tr.asked_sum, tr.samples = t_vs, 0.0, 0.0, 0
    tr.achieved_sum += achieved
    tr.asked_sum += asked_mps
    tr.samples += 1
    lasted = t_vs - tr.short_since_vt
    if lasted < NOT_FOLLOWING_S:
        return None
    tr.following, tr.still_since_vt, tr.short_since_vt = False, None, None
    return (f"{vessel_id} not following its targets: {tr.achieved_sum / tr.samples:.2f} m/s of "
            f"{tr.asked_sum / tr.samples:.2f} asked for {lasted:.0f} s")


def sent(tr: Tracking, command: Optional[tuple]) -> None:
    """What was sent to the vessel this tick (None: nothing new; a velocity target stands until replaced)."""
    if command is None:
        return
    tr.asked = (command[1], command[2]) if command[0] == "velocity" else None


def held_by_planner(tr: Tracking, vessel_id: str, t_vs: float, held: bool) -> Optional[str]:
    """Under way, whether the planner held the vessel still this tick. A rudder boat held with something
    ahead of it cannot turn away (no way on) nor back off: after HELD_LONG_S it is named, once a hold."""
    if not held:
        tr.held_since_vt, tr.held_said = None, False
        return None
    if tr.held_since_vt is None:
        tr.held_since_vt = t_vs
    if not tr.held_said and t_vs - tr.held_since_vt >= HELD_LONG_S:
        tr.held_said = True
        return f"{vessel_id} held still by the planner for {t_vs - tr.held_since_vt:.0f} s: no motion it can take keeps clear"
    return None
