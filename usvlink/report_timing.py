"""How a vessel's position reports arrive: how many are lost, how late they come. Pure.

The vessel stamps each report with its own clock (time_boot_ms); we stamp its arrival (our clock,
run at the vessel's speed-up). Over the last ``window_s`` of its clock, fewer reports than its rate
asks for by more than ``lost_fraction`` is loss; the least delay (arrival minus stamp: the two
clocks' offset plus the trip) of the last ``delay_window_s`` above the least ever seen by more than
``late_s`` is latency. A minimum is blind to jitter and to our own pauses, which delay some reports,
never all of them. Each starts and ends as an event (ending at half the threshold: no flapping).
"""
from __future__ import annotations

from collections import deque
from typing import Optional


CHECK_EVERY_S = 0.5  # vessel seconds between verdicts


class ReportTiming:
    __slots__ = ("rate_hz", "window_s", "lost_fraction", "late_s", "delay_window_s", "lossy", "late", "_reports",
                 "_best_delay", "_since", "_next_check_s")

    def __init__(self, rate_hz: float, window_s: float = 5.0, lost_fraction: float = 0.3, late_s: float = 0.15,
                 delay_window_s: float = 2.0):
        self.rate_hz = rate_hz
        self.window_s = window_s
        self.lost_fraction = lost_fraction
        self.late_s = late_s
        self.delay_window_s = delay_window_s
        self.lossy = False
        self.late = False
        self._reports: deque = deque()  # (vessel stamp s, delay s)
        self._best_delay: Optional[float] = None
        self._since: Optional[float] = None  # the vessel stamp from which the account runs
        self._next_check_s = -1.0  # verdicts over seconds need no judging at every tick (CHECK_EVERY_S)

    def restart(self) -> None:
        """Start the window again (after a link loss: its gap is not loss); the least delay is kept."""
        self._reports.clear()
        self._since = None
        self._next_check_s = -1.0

    def report(self, stamp_s: float, arrival_s: float) -> None:
        if self._reports and stamp_s < self._reports[-1][0]:  # its clock started again: a new offset
            self.restart()
            self._best_delay = None
        if self._since is None:
            self._since = stamp_s
        delay = arrival_s - stamp_s
        self._reports.append((stamp_s, delay))
        if self._best_delay is None or delay < self._best_delay:
            self._best_delay = delay
        while self._reports[0][0] <= stamp_s - self.window_s:
            self._reports.popleft()

    def check(self, now_vessel_s: float, judge_latency: bool = True) -> Optional[str]:
        """An event text when loss or latency starts or ends, as of the vessel's clock now;
        ``judge_latency`` False: our own reading was late (latency neither starts nor ends)."""
        if self._since is None or now_vessel_s - self._since < self.window_s or now_vessel_s < self._next_check_s:
            return None
        self._next_check_s = now_vessel_s + CHECK_EVERY_S
        start = now_vessel_s - self.window_s
        got = sum(1 for t, _ in self._reports if t > start)
        lost = max(0.0, 1.0 - got / (self.window_s * self.rate_hz))
        if not self.lossy and lost > self.lost_fraction:
            self.lossy = True
            return f"positions lost: {lost:.0%} of the last {self.window_s:g} s"
        if self.lossy and lost < self.lost_fraction / 2:
            self.lossy = False
            return f"positions arrive again ({lost:.0%} lost over the last {self.window_s:g} s)"
        recent = [d for t, d in self._reports if t > now_vessel_s - self.delay_window_s]
        if not recent or not judge_latency:
            return None
        extra = min(recent) - self._best_delay
        if not self.late and extra > self.late_s:
            self.late = True
            return f"positions arrive {extra:.2f} s later than they did (latency)"
        if self.late and extra < self.late_s / 2:
            self.late = False
            return "positions arrive on time again"
        return None
