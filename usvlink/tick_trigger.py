"""When the next control tick runs.

Telemetry drives the tick (it is requested at the control rate): a tick runs as soon as every
vessel steered at the last tick has reported a new position since, but no sooner than
MIN_TICK_SPACING periods after it (a late burst followed by an on-time report does not wait
long); at the latest 1.5 periods after the last tick, so the phase locks onto the datagrams.
"""
from __future__ import annotations

import math
from typing import Optional

MIN_TICK_SPACING = 0.25   # periods
DEADLINE_PERIODS = 1.5


class TickTrigger:
    __slots__ = ("period_s", "last", "_awaited", "_steered", "_arrivals", "_all_new")

    def __init__(self, period_s: float):
        self.period_s = period_s  # wall seconds
        self.last = -math.inf     # monotonic: the last tick
        self._awaited: set = set()  # vessels steered at the last tick, yet to report a new position
        self._steered = 0
        self._arrivals = False    # a position report arrived since the loop last looked
        self._all_new = False     # every steered vessel has reported since the last tick

    def start(self, now: float, steered: set) -> None:
        """A tick at ``now`` starts a new set: every vessel in ``steered`` must report to complete it."""
        self.last = now
        self._all_new = False
        self._awaited = steered
        self._steered = len(steered)

    def arrived(self, vessel) -> None:
        """A new position from ``vessel``."""
        self._arrivals = True
        self._awaited.discard(vessel)

    def due(self, now: float) -> Optional[str]:
        """"telemetry" (the set is complete), "deadline" (1.5 periods without that) or None (not yet)."""
        if self._arrivals:  # has the set completed? only a new position can complete it
            self._arrivals = False
            self._all_new = self._steered > 0 and not self._awaited
        if self._all_new and now >= self.last + MIN_TICK_SPACING * self.period_s:
            return "telemetry"
        if now >= self.last + DEADLINE_PERIODS * self.period_s:
            return "telemetry" if self._all_new else "deadline"
        return None

    def wake_by(self, until: float) -> float:
        """The latest time (monotonic, at most ``until``) the loop must wake to run a due tick."""
        until = min(until, self.last + DEADLINE_PERIODS * self.period_s)
        if self._all_new:  # complete but too soon after the last tick: wake when it may run
            until = min(until, self.last + MIN_TICK_SPACING * self.period_s)
        return until
