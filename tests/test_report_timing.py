"""Loss and latency of a vessel's position reports (usvlink.report_timing)."""
from __future__ import annotations

import random

from usvlink.report_timing import ReportTiming


def feed(rt, t0, t1, rate=10.0, delay=0.01, loss=0.0, jitter=0.0, rnd=random.Random(1)):
    events = []
    n = round((t1 - t0) * rate)
    for k in range(n):
        t = t0 + k / rate
        if rnd.random() >= loss:
            rt.report(t, t + delay + rnd.uniform(0, jitter))
        text = rt.check(t)
        if text:
            events.append((round(t, 2), text))
    return events


def test_on_time_reports_with_jitter_raise_nothing():
    rt = ReportTiming(10.0)
    assert feed(rt, 0.0, 60.0, jitter=0.3, loss=0.1) == []


def test_half_the_reports_lost_is_an_event_and_its_end_too():
    rt = ReportTiming(10.0)
    feed(rt, 0.0, 10.0)
    ev = feed(rt, 10.0, 20.0, loss=0.5)
    assert len(ev) == 1 and ev[0][1].startswith("positions lost: ") and rt.lossy
    ev = feed(rt, 20.0, 30.0)
    assert len(ev) == 1 and "arrive again" in ev[0][1] and not rt.lossy


def test_a_latency_of_300_ms_is_an_event_once_and_its_end_too():
    rt = ReportTiming(10.0)
    feed(rt, 0.0, 10.0, jitter=0.05)
    ev = feed(rt, 10.0, 20.0, delay=0.31, jitter=0.05)
    assert len(ev) == 1 and "later than they did" in ev[0][1] and ev[0][0] <= 12.55, ev  # the 2 s window, judged every 0.5 s
    ev = feed(rt, 20.0, 30.0, jitter=0.05)
    assert [e[1] for e in ev] == ["positions arrive on time again"]


def test_a_clock_that_starts_again_starts_the_account_again():
    rt = ReportTiming(10.0)
    feed(rt, 100.0, 110.0)
    assert feed(rt, 0.0, 10.0, delay=5.0) == []  # a new offset, not 105 s of latency


def test_latency_is_not_judged_while_our_own_loop_is_late():
    rt = ReportTiming(10.0)
    feed(rt, 0.0, 10.0)
    for k in range(100):  # read 0.5 s late throughout: our loop, not the link
        t = 10.0 + k / 10
        rt.report(t, t + 0.5)
        assert rt.check(t, judge_latency=False) is None
    assert not rt.late
