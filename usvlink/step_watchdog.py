"""Boats held while a planner step overruns its budget.

The planner step runs in the control loop (one thread: the tick's inputs and outputs stay in one
place). A step that takes longer than its budget would leave every boat coasting on its last
velocity target until GUID_TIMEOUT. So a watchdog thread looks at the running step every
``budget_s / 3`` and, once it has run for ``budget_s``, calls ``hold()`` (the safe command of each
boat's kind, usvlink.tick.hold_command) at the control period until the step ends. It sends only
inside its lock and only while a step runs, and the loop sends nothing while a step runs, so the
links are never written by both threads at once. Wall clock throughout.
"""
from __future__ import annotations

import threading
import time
from typing import Callable, Optional


class StepWatchdog:
    def __init__(self, budget_s: float, period_s: float, hold: Callable[[], None],
                 clock: Callable[[], float] = time.monotonic):
        self.budget_s = budget_s
        self.period_s = period_s
        self.hold = hold
        self.clock = clock
        self._lock = threading.Lock()
        self._started: Optional[float] = None  # the running step's start (None: no step running)
        self._held_at: Optional[float] = None   # the last hold() of the running step
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name="step-watchdog", daemon=True)
        self._thread.start()

    def step_started(self) -> None:
        self._started = self.clock()

    def step_ended(self) -> bool:
        """The step is over; did it overrun (and the boats were held)?"""
        with self._lock:
            self._started = None
            overran, self._held_at = self._held_at is not None, None
        return overran

    def _run(self) -> None:
        look = max(self.budget_s / 3.0, 0.002)
        while not self._closed.wait(look):
            started = self._started
            if started is None:
                continue
            now = self.clock()
            if now - started < self.budget_s or (self._held_at is not None and now - self._held_at < self.period_s):
                continue
            with self._lock:
                if self._started is started:  # still the same step
                    self._held_at = now
                    try:
                        self.hold()
                    except Exception:  # a failing send must not end the watchdog
                        pass

    def close(self) -> None:
        self._closed.set()
        self._thread.join(1.0)
