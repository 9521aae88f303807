"""How the control loop keeps its rate: a pure account of tick times (vessel seconds).

Every interval between ticks is kept for the summary's percentiles. An interval beyond the tick
trigger's own deadline (usvlink/tick_trigger.py: 1.5 periods, for telemetry that is late) by more
than LATE_SLACK of it is a late tick: the loop itself, not the telemetry, was late. The control
rate is the ticks of the last RATE_WINDOW_S; below LOW_RATE_FRACTION of the configured rate over
a whole window it is an event, and so is its recovery (to BACK_RATE_FRACTION: no flapping).
"""
from __future__ import annotations

from collections import deque
from typing import Optional

from usvlink.tick_trigger import DEADLINE_PERIODS

LATE_SLACK = 0.1
RATE_WINDOW_S = 2.0
LOW_RATE_FRACTION = 0.8
BACK_RATE_FRACTION = 0.9


class TickRate:
    __slots__ = ("rate_hz", "period_s", "intervals_ms", "late", "low", "rate_now_hz", "last_late", "_times",
                 "_first")

    def __init__(self, rate_hz: float):
        self.rate_hz = rate_hz
        self.period_s = 1.0 / rate_hz
        self.intervals_ms: list[float] = []
        self.late = 0
        self.low = False                        # below LOW_RATE_FRACTION, until back at BACK_RATE_FRACTION
        self.rate_now_hz: Optional[float] = None  # over the last window, once a window has passed
        self.last_late = False                  # the newest tick was late
        self._times: deque = deque()
        self._first: Optional[float] = None

    def tick(self, t_s: float) -> Optional[str]:
        """A tick at vessel time ``t_s``; an event text when the rate falls low or recovers."""
        if self._first is None:
            self._first = t_s
        else:
            dt = t_s - self._times[-1]
            self.intervals_ms.append(round(dt * 1000, 3))
            self.last_late = dt > DEADLINE_PERIODS * self.period_s * (1 + LATE_SLACK)
            self.late += self.last_late
        self._times.append(t_s)
        while self._times[0] <= t_s - RATE_WINDOW_S:
            self._times.popleft()
        if t_s - self._first < RATE_WINDOW_S:
            return None
        rate = self.rate_now_hz = len(self._times) / RATE_WINDOW_S
        if not self.low and rate < LOW_RATE_FRACTION * self.rate_hz:
            self.low = True
            return (f"control rate {rate:.1f} Hz over the last {RATE_WINDOW_S:g} s, below "
                    f"{LOW_RATE_FRACTION:.0%} of {self.rate_hz:g} Hz ({self.late} late ticks so far)")
        if self.low and rate >= BACK_RATE_FRACTION * self.rate_hz:
            self.low = False
            return f"control rate back to {rate:.1f} Hz"
        return None


    @property
    def behind(self) -> bool:
        """Is the loop itself late now (its newest tick, or its rate)? It then reads datagrams late too."""
        return self.last_late or self.low
