"""The vessels this process drives, their links, and the select set over the links' sockets.

A :class:`Vessel` ties one vessel's tick member, its rules and its VesselLink. The
shell observes a vessel for its rules (:func:`observe`), carries out their decisions,
and reads the links through a :class:`LinkSet` (a wake-up pipe lets a signal handler
end a select at once).
"""
from __future__ import annotations

import math
import os
import select
import time
from dataclasses import dataclass
from typing import Callable, Optional

from usvlink.config import ConfigError, FleetConfig
from usvlink.mavlink.link import ROVER_MODES, VesselLink
from usvlink.mavlink.wire import parse_link_url, read_signing_key
from usvlink.tick import FleetMember
from usvlink.vessel_rules import Observation, VesselRules

STREAM_CHECK_S = 5.0  # vessel seconds between checks that positions come at the rate asked for


@dataclass(eq=False, slots=True)  # one per vessel this process drives: compared (and hashed) by identity
class Vessel:
    member: FleetMember
    rules: VesselRules
    link: VesselLink
    mode_checked_rx: Optional[float] = None  # monotonic: the heartbeat the rules last looked at
    stream_check_vt: Optional[float] = None  # vessel seconds of the last look at its telemetry rate
    next_poll: float = -math.inf  # monotonic: when its link next has timed work

    @property
    def id(self) -> str:
        return self.member.id


def observe(v: Vessel, now: float, arm_text: bool = False) -> Observation:
    """The rules' observation of a vessel, from its link (``arm_text``: with its last word on arming)."""
    link = v.link
    t = link.telemetry
    return Observation(
        vehicle_time_s=link.vehicle_time_s(now), heartbeat_rx=link.heartbeat_rx, custom_mode=link.custom_mode,
        armed=link.armed, critical=link.critical, gcs_failsafe=link.gcs_failsafe, failsafe_rx=link.failsafe_rx,
        failsafe_cleared_rx=link.failsafe_cleared_rx, failsafe_reports=tuple(link.failsafe_reports),
        heartbeat_gap_s=link.heartbeat_gap_s(v.rules.confirmed_rx, now), has_gps_fix=link.has_gps_fix,
        has_position=t is not None and t.x_m is not None,
        arm_text=arming_refusal(link.statustexts) if arm_text else "",
        reboots=link.reboots, reboot_text=link.reboot_text, clock_unknown=link.clock_unknown)


def arming_refusal(statustexts) -> str:
    """The autopilot's latest reason not to arm ("PreArm: ..." or "Arm: ..."), or "". "Throttle armed"
    and "Throttle disarmed" say what happened, not why it did not: never a reason."""
    return next((s for s in reversed(statustexts) if s.lower().startswith(("prearm:", "arm:"))), "")


def open_vessels(cfg: FleetConfig, members: list, speedup: float, frame, tlog_path: Callable) -> list:
    """A Vessel with a VesselLink for each of ``members`` (ours); a link that cannot open is the
    config's fault, named before anything moved."""
    key = None
    if cfg.mavlink.signing_key_file:
        try:
            key = read_signing_key(cfg.mavlink.signing_key_file)
        except (OSError, ValueError) as e:
            raise ConfigError("mavlink.signing_key_file", str(e)) from None
    out = []
    for m in members:
        vc = cfg.vessels[m.index]
        try:
            link = VesselLink(vc, cfg.mavlink, speedup=speedup, frame=frame, tlog_path=tlog_path(m.id), signing_key=key)
        except OSError as e:  # an unknown host, a port in use
            for v in out:
                v.link.close()
            raise ConfigError(f"vessels[{m.index}].link", f"cannot open {vc.link}: {e.strerror or e}") from None
        st = cfg.startup
        out.append(Vessel(m, VesselRules(m.id, st.arm, st.force_arm, take_armed=st.take_armed,
                                         rejoin_after_reboot=st.rejoin_after_reboot), link))
    return out


def unsigned_exposed_links(cfg: FleetConfig, vessels: list) -> list[str]:
    """The network links of ``vessels`` that reach beyond this computer (not loopback) while MAVLink
    signing is off: anyone on that network can speak as the autopilot to us, and to the autopilot as
    us. (Serial links are a wire to the autopilot, or a radio whose own settings decide.)"""
    if cfg.mavlink.signing_key_file:
        return []
    out = []
    for v in vessels:
        a = parse_link_url(cfg.vessels[v.member.index].link)
        if a.kind != "serial" and a.host != "localhost" and not a.host.startswith("127."):
            out.append(f"{v.id} {a}")
    return out


def send_command(v: Vessel, cmd: tuple, now: float) -> None:
    """Send one of a tick's commands (usvlink.tick) to its vessel."""
    kind = cmd[0]
    if kind == "velocity":
        v.link.send_velocity(cmd[1], cmd[2], now)
    elif kind == "heading":
        v.link.send_heading(cmd[1], now)
    elif kind == "position":
        v.link.send_position(cmd[1], cmd[2], now)
    elif kind == "stop":
        v.link.send_stop(now)
    elif kind == "mode":  # a station mode at the goal: our own hand
        mode = ROVER_MODES[cmd[1]]
        v.link.set_mode(mode, now)
        v.rules.to_station_mode(mode)


def stream_too_slow(v: Vessel, now: float, rate_hz: float) -> Optional[float]:
    """The spacing of a vessel's positions when it streams them slower than half the control rate
    (judged by its own time_boot_ms spacing, so a late or paused reader is no evidence) over the last
    STREAM_CHECK_S and no telemetry request is under way: the request was lost with its retries, or
    the autopilot rebooted, which forgets message intervals. None otherwise."""
    link = v.link
    vt = link.vehicle_time_s(now)
    if v.stream_check_vt is None or vt < v.stream_check_vt:  # the first look, or its clock started again
        v.stream_check_vt = vt
        link.take_shortest_position_gap_s()
        return None
    if vt - v.stream_check_vt < STREAM_CHECK_S:
        return None
    v.stream_check_vt = vt
    gap_s = link.take_shortest_position_gap_s()
    if math.isfinite(gap_s) and gap_s > 2.0 / rate_hz and not link.telemetry_request_pending():
        return gap_s
    return None


class LinkSet:
    """select over the links' sockets and a wake-up pipe. A link's socket changes only when its
    transport (re)connects or drops, so the list is brought in step only when a link is polled or
    read (cheaper than asking every link each turn)."""

    def __init__(self, vessels: list):
        self.vessels = vessels
        self._fd_vessel: dict[int, Vessel] = {}
        self._rlist: list[int] = []
        self._wake_r, self._wake_w = os.pipe()  # a signal handler wakes the select loop through it
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        for v in vessels:
            self.watch(v)

    def wake(self) -> None:
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def watch(self, v: Vessel) -> None:
        fd = v.link.fileno()
        if self._fd_vessel.get(fd) is v:
            return
        for old in [k for k, w in self._fd_vessel.items() if w is v]:
            del self._fd_vessel[old]
        if fd >= 0:
            self._fd_vessel[fd] = v
        self._rlist = list(self._fd_vessel) + [self._wake_r]

    def poll(self, v: Vessel, now: float) -> None:
        """The link's timed work (heartbeat, retries, reconnects) and when it is next due."""
        v.link.poll(now)
        self.watch(v)
        v.next_poll = min(v.link.next_deadline(now), now + 0.05)

    def wait(self, until: float, on_read: Callable[[Vessel, float], None]) -> None:
        """Block until a link is readable, a wake-up or ``until`` (monotonic); read each readable link
        and call ``on_read(vessel, now)``."""
        timeout = max(0.0, until - time.monotonic())
        try:
            ready, _, _ = select.select(self._rlist, [], [], timeout)
        except InterruptedError:
            return
        now = time.monotonic()
        for fd in ready:
            if fd == self._wake_r:
                try:
                    os.read(self._wake_r, 512)
                except OSError:
                    pass
                continue
            v = self._fd_vessel.get(fd)
            if v is None:  # closed and replaced since the list was made
                continue
            v.link.on_readable(now)
            self.watch(v)
            on_read(v, now)

    def hold(self, to_hold: list, mode: int, deadline: float, on_read) -> list:
        """Ask each of ``to_hold`` for ``mode`` until it is acknowledged or its heartbeat shows it, or the
        deadline (monotonic); a refusal or a timeout is asked again. The ids not confirmed."""
        now = time.monotonic()
        pending = {v.id: v.link.set_mode(mode, now) for v in to_hold}
        for v in self.vessels:  # (whatever state the loop left the select list in)
            self.watch(v)
        while pending and time.monotonic() < deadline:
            self.wait(min(deadline, time.monotonic() + 0.05), on_read)
            now = time.monotonic()
            for v in to_hold:
                if v.id not in pending:
                    continue
                pc = pending[v.id]
                v.link.poll(now)
                self.watch(v)
                if v.link.custom_mode == mode or pc.result == "accepted":
                    del pending[v.id]
                elif pc.done:  # refused or timed out: ask again until the deadline
                    pending[v.id] = v.link.set_mode(mode, now)
        return list(pending)

    def close(self) -> None:
        """Close the links (not the wake-up pipe: a late signal may still write to it)."""
        for v in self.vessels:
            v.link.close()
