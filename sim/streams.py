"""When one emulated boat sends its streamed telemetry: ArduPilot's GCS_MAVLINK scheduling, on the
boat's own main-loop ticks.

What ArduPilot does (libraries/GCS_MAVLink/GCS_Common.cpp and GCS.h, libraries/AP_Scheduler,
Rover/Rover.cpp), and so what this does:

- The main loop runs at SCHED_LOOP_RATE (50 Hz for Rover, the default outside Copter and Sub) from
  the boat's own start; GCS::update_send is a 400 Hz task, so it runs on every tick, and a streamed
  message is only ever sent from there: on the boat's own grid of ticks.
- Intervals are whole milliseconds (SET_MESSAGE_INTERVAL's microseconds / 1000; under 1 ms is 1 ms),
  capped at 1.25 loop periods (cap_message_interval: no faster than 0.8 x SCHED_LOOP_RATE).
- Streamed messages live in 10 buckets, one interval each (set_ap_message_interval): a message joins
  the bucket with exactly its interval; otherwise a free bucket is started for it, its clock set to
  the request's time; with none free it joins the bucket of the closest interval. HEARTBEAT is not
  in a bucket: it has its own interval and clock (deferred_message).
- On a tick, a bucket (or HEARTBEAT) whose interval has passed since its last_sent is sent whole;
  last_sent then moves on by the interval, not to the tick, so the long-run rate is exactly
  1000 / interval_ms per second (10 Hz at 50 Hz is every 5th tick; 30 Hz, 33 ms, is 30.3 Hz on
  ticks 40, 40, 20 ms apart); a bucket more than an interval behind restarts from the tick.
- A message the code sends of its own accord (send_message) goes out on the next tick.
"""
from __future__ import annotations

from usvlink.mavlink.wire import mavlink

N_BUCKETS = 10
OWN_CLOCK = (mavlink.MAVLINK_MSG_ID_HEARTBEAT,)  # deferred_message[]: not in a bucket


def interval_ms_from_us(interval_us: float) -> int:
    """SET_MESSAGE_INTERVAL's interval (us, > 0) as GCS_MAVLINK keeps it: whole ms, at least 1,
    at most 60 s."""
    if interval_us < 1000:
        return 1
    if interval_us > 60_000_000:
        return 60_000
    return int(interval_us // 1000)


class _Clock:
    __slots__ = ("interval_ms", "last_ms", "ids")

    def __init__(self, interval_ms: int, last_ms: int, ids: list[int]):
        self.interval_ms = interval_ms
        self.last_ms = last_ms
        self.ids = ids


class LoopStreams:
    """The streams of one boat: which messages go out on which of its loop ticks.

    Times are integer microseconds of the boat's clock (its time_boot_ms x 1000); ticks fall at
    ``phase_us + k * period_us``."""

    def __init__(self, loop_rate_hz: float, phase_us: int):
        self.period_us = int(1_000_000 // loop_rate_hz)  # AP_Scheduler::init: _loop_period_us
        self.phase_us = int(phase_us) % self.period_us
        self.min_interval_ms = max(1, int(self.period_us / 800))  # cap_message_interval
        self.own: dict[int, _Clock] = {}
        self.buckets: list[_Clock] = []
        self.pushed: list[int] = []
        self._pushed_us: int | None = None
        self.done_us = -1  # the last tick sent
        self.skipped = 0   # messages not sent because the loop fell more than an interval behind
        self._next: int | None = None
        self._stale = True

    # ------------------------------------------------------------ the grid

    def tick_at_or_after(self, t_us: int) -> int:
        k = -((self.phase_us - t_us) // self.period_us)  # ceil((t - phase) / period)
        return self.phase_us + k * self.period_us

    def tick_at_or_before(self, t_us: int) -> int:
        return self.phase_us + ((t_us - self.phase_us) // self.period_us) * self.period_us

    # ------------------------------------------------------------ intervals

    def interval_ms(self, msgid: int) -> int:
        """The interval msgid is streamed at; 0: not streamed."""
        c = self.own.get(msgid)
        if c is not None:
            return c.interval_ms
        for b in self.buckets:
            if msgid in b.ids:
                return b.interval_ms
        return 0

    def set_interval(self, msgid: int, interval_ms: int, now_us: int, send_first: bool = False) -> int:
        """set_ap_message_interval; 0 stops the message. Returns the interval kept (capped).
        ``send_first``: due on the next tick (the streams a boat starts with, so it is heard at once)
        rather than one interval after the request."""
        if interval_ms > 0:
            interval_ms = max(interval_ms, self.min_interval_ms)
        now_ms = now_us // 1000
        start_ms = now_ms - interval_ms if send_first else now_ms
        self._stale = True
        if msgid in OWN_CLOCK:
            if interval_ms <= 0:
                self.own.pop(msgid, None)
            else:
                self.own[msgid] = _Clock(interval_ms, start_ms, [msgid])
            return interval_ms
        in_bucket = next((b for b in self.buckets if msgid in b.ids), None)
        if in_bucket is not None:
            if in_bucket.interval_ms == interval_ms:
                return interval_ms
            in_bucket.ids.remove(msgid)
            if not in_bucket.ids:
                self.buckets.remove(in_bucket)  # an empty bucket is free again
        if interval_ms <= 0:
            return 0
        same = next((b for b in self.buckets if b.interval_ms == interval_ms), None)
        if same is None and len(self.buckets) < N_BUCKETS:
            same = _Clock(interval_ms, start_ms, [])
            self.buckets.append(same)
        elif same is None:
            same = min(self.buckets, key=lambda b: abs(b.interval_ms - interval_ms))
        same.ids.append(msgid)
        return interval_ms

    def push(self, msgid: int, now_us: int) -> None:
        """send_message: out on the next tick (once, however often it is pushed before)."""
        if msgid not in self.pushed:
            self.pushed.append(msgid)
        if self._pushed_us is None:
            t = self.tick_at_or_after(now_us)
            self._pushed_us = t if t > self.done_us else self.done_us + self.period_us
            self._stale = True

    # ------------------------------------------------------------ sending

    def next_send_us(self) -> int | None:
        """The next tick on which something goes out (None: nothing streamed)."""
        if self._stale:
            best = self._pushed_us
            for c in (*self.own.values(), *self.buckets):
                t = self.tick_at_or_after((c.last_ms + c.interval_ms) * 1000)
                if t <= self.done_us:
                    t = self.done_us + self.period_us
                if best is None or t < best:
                    best = t
            self._next = best
            self._stale = False
        return self._next

    def send_at(self, tick_us: int) -> list[int]:
        """The messages sent on the tick at tick_us (update_send: HEARTBEAT, then what was pushed,
        then the buckets due), in order; moves their clocks on."""
        tick_ms = tick_us // 1000
        out: list[int] = []
        pushed_due = self._pushed_us is not None and self._pushed_us <= tick_us
        for group in (self.own.values(), None, self.buckets):
            if group is None:
                if pushed_due:
                    out.extend(self.pushed)
                    self.pushed.clear()
                    self._pushed_us = None
                continue
            for c in group:
                while tick_ms - c.last_ms >= c.interval_ms:
                    out.extend(c.ids)
                    c.last_ms += c.interval_ms  # a regular clock: the rate holds whatever the ticks
                    behind = tick_ms - c.last_ms
                    if behind > c.interval_ms:  # but no catching up a backlog
                        self.skipped += len(c.ids) * (behind // c.interval_ms)
                        c.last_ms = tick_ms
        self.done_us = tick_us
        self._stale = True
        return out
