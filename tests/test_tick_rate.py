"""The control loop's rate account (usvlink.tick_rate) and the overrun watchdog (usvlink.step_watchdog)."""
from __future__ import annotations

import threading
import time

from usvlink.step_watchdog import StepWatchdog
from usvlink.tick_rate import TickRate


def test_late_ticks_are_counted_and_a_low_rate_is_an_event_once_until_it_recovers():
    r = TickRate(10.0)
    t, events = 0.0, []
    for _ in range(40):  # 4 s on time
        events.append(r.tick(t))
        t += 0.1
    assert not any(events) and r.late == 0 and r.rate_now_hz == 10.0
    assert r.intervals_ms[:3] == [100.0, 100.0, 100.0]
    t += 0.05
    r.tick(t)  # at the trigger's deadline (1.5 periods after the last): not late
    assert r.late == 0
    for _ in range(20):  # 6.5 Hz, one tick of 2.35 s among them
        t += 1 / 6.5
        events.append(r.tick(t))
    t += 2.35
    events.append(r.tick(t))
    low = [e for e in events if e]
    assert len(low) == 1 and "below 80% of 10 Hz" in low[0] and r.low, low
    assert r.late == 1 and max(r.intervals_ms) == 2350.0  # 154 ms ticks are within the deadline's slack
    for _ in range(30):
        t += 0.1
        events.append(r.tick(t))
    back = [e for e in events if e and "back" in e]
    assert len(back) == 1 and not r.low


def test_the_watchdog_holds_only_while_a_step_overruns_at_the_period():
    held = []
    w = StepWatchdog(budget_s=0.06, period_s=0.05, hold=lambda: held.append(time.monotonic()))
    try:
        w.step_started()
        time.sleep(0.03)
        assert not w.step_ended() and held == []  # on time: nothing
        w.step_started()
        t0 = time.monotonic()
        time.sleep(0.4)  # an overrun: held from 60 ms on, every 50 ms
        n = len(held)
        assert w.step_ended()
        assert 4 <= n <= 8 and held[0] - t0 >= 0.06, (n, held[0] - t0)
        time.sleep(0.15)
        assert len(held) == n  # no step running: no hold
        assert not w.step_ended()
    finally:
        w.close()


def test_the_watchdog_never_holds_after_the_step_ended():
    """step_ended takes the watchdog's lock: a hold in progress finishes first, none starts after."""
    inside = threading.Event()
    release = threading.Event()
    calls = []

    def hold():
        calls.append(1)
        inside.set()
        release.wait(1.0)

    w = StepWatchdog(budget_s=0.01, period_s=0.01, hold=hold)
    try:
        w.step_started()
        assert inside.wait(1.0)
        ended = []
        t = threading.Thread(target=lambda: ended.append(w.step_ended()))
        t.start()
        time.sleep(0.05)
        assert ended == []  # waits for the hold in progress
        release.set()
        t.join(1.0)
        assert ended == [True]
        n = len(calls)
        time.sleep(0.05)
        assert len(calls) == n
    finally:
        release.set()
        w.close()
