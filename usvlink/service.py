"""`usvlink fleet`: drive a fleet of ArduRover boats in formation.

The imperative shell around the pure planner. One thread, one event loop
(``select`` over the vessel links and a wake-up pipe for signals):

- start-up: wait for every vessel this process drives (heartbeat, GPS fix,
  position), request telemetry at the control rate, arm (normal arm retried
  until the EKF is ready; forced only with ``startup.force_arm``), GUIDED,
  confirmed from the heartbeat;
- control loop: a tick as soon as every commanded vessel has reported a new
  position (telemetry is requested at the control rate), or when the period
  is over; the fleet state in the local frame; one planner step; a velocity
  target streamed to each commanded vessel (so a dead service leaves the
  boats stopping within GUID_TIMEOUT); station keeping at the goal;
- the operator's rules: a vessel that leaves GUIDED by someone else's hand is
  never commanded again and becomes an obstacle; a stale vessel is not
  commanded, is an obstacle at its last position, and rejoins when fresh;
  only configured sysids are commanded; SIGINT/SIGTERM put every commanded
  vessel in HOLD and exit 0;
- the boat's GCS failsafe (our heartbeats lost: HOLD, or FS_ACTION's mode) is
  ours to recover: told from an operator's hand and from the boat's other
  failsafes by what it says (see _gcs_failsafe_seen), the vessel is an obstacle
  until the failsafe clears, then asked back into GUIDED; a mode change
  meanwhile (other than the failsafe's own) is hands-off;
- any other failsafe (radio, battery, EKF) means the boat or its safety
  pilot's link is in trouble: hands-off at once, the reason naming it;
- Zenoh: publishes the vessels it drives (and, with the leader, the
  formation); peers driven by other processes join the planner's picture,
  obstacles from anyone are avoided until their TTL runs out;
- recording: the run log (usvlink.record format), a tlog per vessel, and a
  summary (counters, latencies, CPU).

Time: the vessels' clock runs ``--speedup`` times the wall clock; the control
rate, station-keeping and freshness are in vessel seconds.
"""
from __future__ import annotations

import gc
import json
import math
import os
import resource
import select
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from usvlink import planner as planner_pkg
from usvlink.config import ConfigError, FleetConfig, GeoPointConfig, load_fleet
from usvlink.geo import LocalFrame, compass_to_enu_rad, enu_to_compass_rad
from usvlink.hull import hull_circumradius
from usvlink.mavlink.link import (FAILSAFE_MODES, GUIDED, HEARTBEAT_GAP_FOR_GCS_FAILSAFE_S, HOLD, LOITER,
                                  MODE_NAMES, VesselLink, carried_forward)
from usvlink.mavlink.wire import read_signing_key
from usvlink.planner.formation import world_slots
from usvlink.planner.model import FleetState, Obstacles
from usvlink.planner.params import params_from_fleet
from usvlink.record import LOG_NAME, RunLogWriter, make_header, make_step, obstacles_rows
from usvlink.steering import led_heading

ARM_RETRY_S = 2.0         # vessel seconds between normal arm attempts while the EKF is not ready
MODE_RETRY_S = 1.0        # vessel seconds between GUIDED requests until the heartbeat confirms
STATION_RESEND_S = 1.0    # vessel seconds between station-keeping position targets
# a position target is driven to in a straight line (no avoidance): only this close to the station;
# farther away the planner keeps steering the vessel there (LOIT_RADIUS 2 m plus a metre)
STATION_NEAR_M = 3.0
STATION_SETTLED_MPS = 0.5  # at the goal a vessel this slow inside the arrival radius has settled at its station
STREAM_CHECK_S = 5.0      # vessel seconds between checks that positions come at the rate asked for
MIN_VELOCITY_MPS = 1e-3   # slower than this the planner holds a boat still: it is told a heading instead
STOP_DEADLINE_S = 1.2     # wall seconds to wait for HOLD acknowledgements at shutdown
PROGRESS_EVERY_S = 1.0    # wall seconds between progress lines
MIN_TICK_SPACING = 0.25   # periods: a late telemetry burst followed by an on-time one does not wait long


def fleet_params(cfg: FleetConfig):
    return params_from_fleet(cfg, 1.0 / cfg.control_rate_hz)


def point_to_local(p: GeoPointConfig, frame: LocalFrame) -> np.ndarray:
    if p.x_m is not None:
        return np.array([p.x_m, p.y_m], float)
    return np.array(frame.to_local(p.lat_deg * 1e7, p.lon_deg * 1e7), float)


@dataclass(eq=False)  # one per configured vessel: compared (and hashed) by identity
class Vessel:
    """The service's picture of one configured vessel (own: driven by this process)."""

    index: int
    id: str
    sysid: int
    own: bool
    link: Optional[VesselLink] = None
    phase: str = "waiting"  # waiting, arming, to-guided, active, station, failsafe, hands-off
    hands_off_reason: str = ""
    expected_mode: Optional[int] = None  # the mode we put it in (hands-off when it leaves it)
    leaving_mode: Optional[int] = None  # the mode we are taking it out of, until the heartbeat confirms
    commanded: bool = False  # we changed its mode or sent it targets: HOLD at shutdown
    confirmed_rx: float = -math.inf  # monotonic: the last heartbeat showing expected_mode
    mode_checked_rx: Optional[float] = None  # monotonic: the heartbeat _check_mode last looked at
    lost_contact: bool = False  # stale since then (a failsafe's STATUSTEXT may have been lost with the link)
    failsafe_mode: Optional[int] = None  # the mode the vessel's own failsafe put it in
    resume_phase: str = "active"  # what a cleared failsafe returns to (phase, expected_mode)
    next_arm_vt: float = -math.inf
    next_mode_vt: float = -math.inf
    intervals_requested: bool = False
    stream_check_vt: Optional[float] = None  # vessel seconds of the last look at its telemetry rate
    was_row: bool = False
    was_fresh: bool = False
    last_xy: Optional[tuple[float, float]] = None
    last_heading: float = 0.0
    last_speed: float = 0.0
    station_xy: Optional[tuple[float, float]] = None
    next_station_vt: float = -math.inf
    next_poll: float = -math.inf  # monotonic: when its link next has timed work


@dataclass
class Summary:
    ticks: int = 0
    latencies_ms: list = field(default_factory=list)  # trigger datagram arrival -> last command sent
    ages_ms: list = field(default_factory=list)       # every commanded vessel's telemetry age at command time
    step_ms: list = field(default_factory=list)      # planning and sending the commands, per tick
    planner_ms: list = field(default_factory=list)   # the planner step alone
    deadline_ticks: int = 0  # ticks not caused by fresh telemetry (a late or silent vessel)
    gc_ms: list = field(default_factory=list)  # garbage-collector pauses during formation control
    events: list = field(default_factory=list)


class FleetService:
    def __init__(self, cfg: FleetConfig, *, own_ids: list[str], speedup: float = 1.0,
                 out_dir: Path, quiet: bool = False, exit_at_goal: bool = False,
                 max_duration_s: float | None = None, status_file: str | None = None,
                 zenoh_listen=None, zenoh_connect=None):
        self.cfg = cfg
        self.speedup = speedup
        self.out = out_dir
        self.quiet = quiet
        self.exit_at_goal = exit_at_goal
        self.max_duration_s = max_duration_s
        self.status_file = status_file
        self.period_vs = 1.0 / cfg.control_rate_hz
        self.params = fleet_params(cfg)
        self.hull_radius = hull_circumradius(cfg.boat.length_m, cfg.boat.width_m)
        self.frame: Optional[LocalFrame] = (LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)
                                            if cfg.origin is not None else None)
        self.vessels = [Vessel(i, v.id, v.sysid, v.id in own_ids) for i, v in enumerate(cfg.vessels)]
        self.by_id = {v.id: v for v in self.vessels}
        self.own = [v for v in self.vessels if v.own]
        self.leader = self.vessels[0]
        self.summary = Summary()
        self.stop_reason: Optional[str] = None
        self.exit_status = 0
        self.goal_index = 0
        self.phase = "starting"
        self.state_memory = None
        self.memory_rows: Optional[tuple] = None
        self.formation_heading: Optional[float] = None
        self.at_final_goal = False
        self.at_goal_vs: Optional[float] = None
        self.tick_i = 0
        self.last_tick = -math.inf
        self.t0 = time.monotonic()
        self.log: Optional[RunLogWriter] = None
        self.bus = None
        self._zenoh_listen = zenoh_listen
        self._zenoh_connect = zenoh_connect
        self._last_progress = 0.0
        self._recorded_obstacles: Obstacles | None = None  # the last obstacles the run log was given
        self._pending_events: list = []
        self._bus_obstacles: set = set()
        self._tick_latency_ms: Optional[float] = None
        self._trigger = "none"
        self._arrivals = False  # a position report arrived since the loop last looked
        self._all_new = False  # every steered vessel has reported since the last tick
        self._awaited: set = set()  # steered vessels (as of the last tick) yet to report a new position
        self._steered_at_tick = 0
        self._fd_vessel: dict[int, Vessel] = {}  # the links' sockets (they change only when polled or read)
        self._rlist: list[int] = []
        self._goals: Optional[list] = None
        self._static: Optional[tuple] = None
        self._wake_r, self._wake_w = os.pipe()  # a signal handler wakes the select loop through it
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "tlogs").mkdir(exist_ok=True)
        key = None
        if cfg.mavlink.signing_key_file:
            try:
                key = read_signing_key(cfg.mavlink.signing_key_file)
            except (OSError, ValueError) as e:
                raise ConfigError("mavlink.signing_key_file", str(e)) from None
        for v in self.own:
            try:
                v.link = VesselLink(cfg.vessels[v.index], cfg.mavlink, speedup=speedup, frame=self.frame,
                                    tlog_path=self.out / "tlogs" / f"{v.id}.tlog", signing_key=key)
            except OSError as e:  # an unknown host, a port in use: the config's fault, before anything moved
                for w in self.own:
                    if w.link is not None:
                        w.link.close()
                raise ConfigError(f"vessels[{v.index}].link", f"cannot open {cfg.vessels[v.index].link}: "
                                                              f"{e.strerror or e}") from None

    # ------------------------------------------------------------ clocks and events

    def vs(self, now: float) -> float:
        """Mission time in vessel seconds since the service started."""
        return (now - self.t0) * self.speedup

    def event(self, now: float, text: str, vessel: str | None = None, **extra) -> None:
        e = {"t_s": round(self.vs(now), 3), "event": text, **({"vessel": vessel} if vessel else {}), **extra}
        self.summary.events.append(e)
        self._pending_events.append(e)
        if not self.quiet:
            self._clear_progress()
            who = f" {vessel}" if vessel else ""
            print(f"usvlink fleet: [{e['t_s']:8.1f} s]{who} {text}", file=sys.stderr, flush=True)

    def _clear_progress(self) -> None:
        if sys.stderr.isatty():
            print("\r\033[K", end="", file=sys.stderr)

    # ------------------------------------------------------------ I/O

    def _watch_socket(self, v: Vessel) -> None:
        """Keep the select list in step with v's link, whose socket changes only when its transport
        (re)connects or drops: when the link is polled or read (cheaper than asking every link each turn)."""
        fd = v.link.fileno()
        if self._fd_vessel.get(fd) is v:
            return
        for old in [k for k, w in self._fd_vessel.items() if w is v]:
            del self._fd_vessel[old]
        if fd >= 0:
            self._fd_vessel[fd] = v
        self._rlist = list(self._fd_vessel) + [self._wake_r]

    def _await_reports(self, now: float) -> None:
        """A tick starts a new set: every vessel steered now must report a new position to complete it."""
        self._awaited = {v for v in self.own if v.phase in ("active", "station") and v.link.is_fresh(now)}
        self._steered_at_tick = len(self._awaited)

    def _wait_and_read(self, until: float) -> None:
        """Block in select until a link is readable, a signal arrives or ``until`` (monotonic)."""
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
            self._watch_socket(v)
            t = v.link.telemetry
            if t is not None and t.rx_monotonic == now:
                self._arrivals = True
                self._awaited.discard(v)
            if v.link.heartbeat_rx != v.mode_checked_rx or v.phase == "failsafe":  # a new heartbeat
                v.mode_checked_rx = v.link.heartbeat_rx
                self._check_mode(v, now)

    def _check_mode(self, v: Vessel, now: float) -> None:
        """Hands-off when a vessel we steer leaves the mode we put it in by someone else's hand, or
        reports a failsafe of its own; a failsafe phase when its GCS failsafe did it (_failsafe_step)."""
        if self.phase == "stopping":
            return  # the HOLD we send at shutdown is our own hand
        link = v.link
        if v.phase == "failsafe":
            self._failsafe_step(v, now)
            return
        if v.phase in ("active", "station") and link.heartbeat is not None:
            own = self._boat_failsafe(v, now)
            if own is not None:
                self.hands_off(v, now, own)
                return
            if link.custom_mode == v.expected_mode:
                v.leaving_mode = None  # our own mode change is confirmed
                if link.armed:
                    v.confirmed_rx = link.heartbeat_rx
                    v.lost_contact = False
            elif link.custom_mode == v.leaving_mode:
                return  # we asked for another mode; its heartbeat has not caught up yet
            if link.custom_mode != v.expected_mode or not link.armed:
                got = link.mode_name + ("" if link.armed else ", disarmed")
                was = MODE_NAMES.get(v.expected_mode, v.expected_mode)
                if link.armed and link.custom_mode in FAILSAFE_MODES and self._gcs_failsafe_seen(v, now):
                    v.phase = "failsafe"
                    v.failsafe_mode = link.custom_mode
                    v.resume_phase = "station" if v.expected_mode != GUIDED else "active"
                    v.next_mode_vt = -math.inf
                    self.event(now, f"GCS failsafe: left {was} for {got} by itself; an obstacle until it "
                                    f"clears, then back to {was}", v.id)
                elif link.critical:
                    self.hands_off(v, now, f"a failsafe of its own put it in {got} (CRITICAL heartbeat; "
                                           f"no failsafe STATUSTEXT received)")
                else:
                    self.hands_off(v, now, f"left {was} by another hand ({got})")

    def _ours_possible(self, v: Vessel, now: float) -> bool:
        """Could our heartbeats have stopped reaching the vessel since it last confirmed our mode? Its
        telemetry went stale (a link loss is both ways), or we paused sending them long enough."""
        return v.lost_contact or \
            v.link.heartbeat_gap_s(v.confirmed_rx, now) >= HEARTBEAT_GAP_FOR_GCS_FAILSAFE_S

    def _gcs_failsafe_seen(self, v: Vessel, now: float) -> bool:
        """Did the vessel's GCS failsafe act since it last confirmed our mode? "GCS Failsafe" (or
        "... Cleared" when the trigger was lost), or a "Radio Failsafe" text or CRITICAL heartbeat
        while our heartbeats could not reach it: Rover announces its GCS failsafe as "Radio
        Failsafe" (see usvlink.mavlink.link), and a text may be lost with the link."""
        link = v.link
        texts = [t for t in (link.failsafe_rx, link.failsafe_cleared_rx) if t is not None]
        if link.gcs_failsafe or any(t >= v.confirmed_rx for t in texts):
            return True
        triggered = link.critical or any(not r.cleared for r in link.failsafe_reports_since(v.confirmed_rx))
        return triggered and self._ours_possible(v, now)

    def _boat_failsafe(self, v: Vessel, now: float) -> Optional[str]:
        """A failsafe of the vessel's own reported since it last confirmed our mode, as a hands-off
        reason naming it; None if none. Battery and EKF failsafes say so; the radio failsafe by its
        clearance ("Radio Failsafe Cleared": the RC link was what went last), or by "Radio Failsafe"
        while our heartbeats were reaching the vessel (then the GCS failsafe cannot have done it)."""
        link = v.link
        for r in reversed(link.failsafe_reports_since(v.confirmed_rx)):
            if r.kind in ("Battery", "EKF") or (r.kind != "GCS" and (r.cleared or not self._ours_possible(v, now))):
                if not link.armed:
                    did = "disarmed it"
                elif link.custom_mode == v.expected_mode:
                    did = f"left it in {link.mode_name}"
                else:
                    did = f"put it in {link.mode_name}"
                return f"{r.kind} failsafe {did}" + (f": {r.text}" if r.kind == "Battery" else "")
        return None

    def _failsafe_step(self, v: Vessel, now: float) -> None:
        """A vessel in its own failsafe mode: wait until the failsafe clears (our heartbeats reach it
        again), then ask for the mode we had it in, until the heartbeat confirms; any other mode
        change meanwhile is the operator's: hands-off."""
        link = v.link
        own = self._boat_failsafe(v, now)
        if own is not None:
            self.hands_off(v, now, own)
            return
        target = GUIDED if v.resume_phase == "active" else v.expected_mode
        if link.custom_mode == target and link.armed:
            v.phase = v.resume_phase
            v.confirmed_rx = link.heartbeat_rx
            v.lost_contact = False
            v.leaving_mode = None
            self.event(now, f"failsafe cleared: back in {MODE_NAMES[target]} (confirmed by heartbeat), rejoins", v.id)
            return
        if link.custom_mode != v.failsafe_mode or not link.armed:
            got = link.mode_name + ("" if link.armed else ", disarmed")
            self.hands_off(v, now, f"changed to {got} by another hand during its failsafe")
            return
        if link.gcs_failsafe or link.critical:
            return
        vt = link.vehicle_time_s(now)
        if vt >= v.next_mode_vt:
            link.set_mode(target, now)
            v.next_mode_vt = vt + MODE_RETRY_S

    def hands_off(self, v: Vessel, now: float, reason: str) -> None:
        v.phase = "hands-off"
        v.hands_off_reason = reason
        v.commanded = False  # never command it again, not even HOLD at shutdown
        v.link.cancel_commands()  # nor retry what was in flight (a GUIDED request over the operator's mode)
        self.event(now, f"hands-off: {reason}; never commanded again, now an obstacle", v.id)
        if self.bus is not None:
            self.bus.release_vessel(v.id)

    # ------------------------------------------------------------ frame

    def _ensure_frame(self, now: float, snap=None) -> bool:
        if self.frame is not None:
            return True
        lat = lon = None
        lv = self.leader
        if lv.own and lv.link.telemetry is not None and lv.link.has_gps_fix:
            lat, lon = lv.link.telemetry.lat_e7, lv.link.telemetry.lon_e7
        elif snap is not None and snap.formation is not None and snap.formation.origin_lat_deg is not None:
            lat, lon = snap.formation.origin_lat_deg * 1e7, snap.formation.origin_lon_deg * 1e7
        if lat is None:
            return False
        self.frame = LocalFrame(lat, lon)
        for v in self.own:
            v.link.relocalise(self.frame)
        self.event(now, f"local origin at the leader's first fix {lat * 1e-7:.7f}, {lon * 1e-7:.7f}")
        return True

    # ------------------------------------------------------------ start-up

    def _startup_step(self, v: Vessel, now: float) -> None:
        """Advance one vessel's start-up; never blocks."""
        link = v.link
        vt = link.vehicle_time_s(now)
        if v.phase == "waiting":
            if link.heartbeat is not None and not v.intervals_requested:
                link.request_telemetry(self.cfg.control_rate_hz, now)
                v.intervals_requested = True
            if self._missing(v):
                return
            v.phase = "arming"
        if v.phase == "arming":
            if link.armed or not self.cfg.startup.arm:
                v.phase = "to-guided"
            elif vt >= v.next_arm_vt:
                link.arm(force=self.cfg.startup.force_arm, now=now)
                v.next_arm_vt = vt + ARM_RETRY_S
                return
            else:
                return
        if v.phase == "to-guided":
            if link.in_guided and (link.armed or not self.cfg.startup.arm):
                v.phase = "active"
                v.confirmed_rx = link.heartbeat_rx  # failsafes before we had it are not ours to judge
                v.expected_mode = GUIDED
                v.commanded = True
                v.was_fresh = True
                self.event(now, "in GUIDED (confirmed by heartbeat)" + (", armed" if link.armed else ""), v.id)
            elif vt >= v.next_mode_vt:
                link.set_mode(GUIDED, now)
                v.commanded = True  # from here on it gets HOLD at shutdown
                v.next_mode_vt = vt + MODE_RETRY_S

    def _watch_stream(self, v: Vessel, now: float) -> None:
        """Ask again for the control-rate telemetry of a vessel that streams its positions slower than
        half of it (judged by its own time_boot_ms spacing, so a late or paused reader is no evidence):
        the request was lost with its retries, or the autopilot rebooted, which forgets message
        intervals; the planner would otherwise steer on second-old positions for good."""
        link = v.link
        vt = link.vehicle_time_s(now)
        if v.stream_check_vt is None or vt < v.stream_check_vt:  # the first look, or its clock started again
            v.stream_check_vt = vt
            link.take_shortest_position_gap_s()
            return
        if vt - v.stream_check_vt < STREAM_CHECK_S:
            return
        v.stream_check_vt = vt
        gap_s = link.take_shortest_position_gap_s()
        if math.isfinite(gap_s) and gap_s > 2.0 / self.cfg.control_rate_hz and not link.telemetry_request_pending():
            link.request_telemetry(self.cfg.control_rate_hz, now)
            self.event(now, f"positions every {gap_s:.1f} s, not {1.0 / self.cfg.control_rate_hz:g} s: "
                            f"telemetry rates asked for again", v.id)

    def _missing(self, v: Vessel) -> str:
        link = v.link
        if link.heartbeat is None:
            return "no heartbeat"
        if not link.has_gps_fix:
            return "no GPS fix"
        if link.telemetry is None or link.telemetry.x_m is None:
            return "no position"
        return ""

    def startup_report(self) -> str:
        parts = []
        for v in self.own:
            if v.phase == "waiting":
                what = self._missing(v) or "waiting"
            elif v.phase == "arming":
                last = next((t for t in reversed(v.link.statustexts) if "arm" in t.lower()), "")
                what = "not armed yet" + (f" ({last})" if last else "")
            elif v.phase == "to-guided":
                what = f"not in GUIDED yet (mode {v.link.mode_name})"
            else:
                what = "ready"
            parts.append(f"{v.id}: {what}")
        return "; ".join(parts)

    # ------------------------------------------------------------ the fleet picture

    def _row_inputs(self, now: float, snap) -> tuple[list, list]:
        """(rows, lost): rows are the vessels in this tick's planner step (leader first; own ones
        are commanded), lost are (vessel, why) pairs that become obstacles at their last position:
        hands-off, stale, or a peer that is gone or not steered by its process."""
        rows, lost = [], []
        for v in self.vessels:
            if v.own:
                link = v.link
                fresh = link.is_fresh(now)
                t = link.telemetry
                if t is not None and t.x_m is not None:
                    # as it is now; a stale vessel stays an obstacle where it last was
                    x, y, heading = link.pose_now(now, carry=fresh)
                    v.last_xy = (x, y)
                    v.last_speed = t.speed_mps
                    if heading is not None:
                        v.last_heading = heading
                if v.phase in ("active", "station") and fresh != v.was_fresh:
                    self.event(now, "telemetry fresh again: rejoins" if fresh else
                               f"telemetry stale ({link.telemetry_age_s(now):.1f} s): not commanded, an obstacle", v.id)
                v.was_fresh = fresh
                if not fresh and v.phase in ("active", "station"):
                    v.lost_contact = True
                if v.phase in ("active", "station") and fresh:
                    rows.append(v)
                elif v.last_xy is not None:
                    lost.append((v, v.phase if v.phase == "hands-off" else ("stale" if not fresh else v.phase)))
            else:
                p = snap.peers.get(v.id) if snap is not None else None
                if p is None or self.frame is None:
                    continue
                s = p.state
                x, y = self.frame.to_local(s.lat_deg * 1e7, s.lon_deg * 1e7)
                age = p.age_s(now) * self.speedup
                recent = age <= self.cfg.mavlink.telemetry_timeout_s
                steered = p.alive and recent and s.commanded and s.fresh
                if steered:  # carried forward to now, as our own vessels are (the peer ticks at its own phase)
                    x, y = carried_forward(x, y, s.ve_mps, s.vn_mps, age, self.cfg.mavlink.telemetry_timeout_s)
                v.last_xy = (x, y)
                v.last_heading = compass_to_enu_rad(math.radians(s.heading_deg))
                v.last_speed = s.speed_mps
                if steered:
                    rows.append(v)
                else:
                    lost.append((v, "peer-" + ("gone" if not p.alive else "stale" if not recent else "not-steered")))
        return rows, lost

    def _obstacles(self, now: float, snap, lost: list) -> Obstacles:
        if self._static is None:  # the config's obstacles in the local frame, once
            self._static = ([tuple(point_to_local(o, self.frame)) for o in self.cfg.obstacles],
                            [o.radius_m for o in self.cfg.obstacles])
        c, r = list(self._static[0]), list(self._static[1])
        vel = [(0.0, 0.0)] * len(c)
        if snap is not None:
            keys = {ao.key for ao in snap.obstacles}
            for ao in snap.obstacles:
                if ao.key not in self._bus_obstacles:
                    o = ao.obstacle
                    self.event(now, f"obstacle {o.source}/{o.id} from the bus: r {o.radius_m:g} m, ttl {o.ttl_s:g} s")
            for k in self._bus_obstacles - keys:
                self.event(now, f"obstacle {k[0]}/{k[1]} gone (expired or withdrawn)")
            self._bus_obstacles = keys
            for ao in snap.obstacles:
                x, y, rad, vx, vy = ao.to_local(self.frame, now)
                c.append((x, y))
                r.append(rad)
                vel.append((vx, vy))
        for v, _why in lost:
            c.append(v.last_xy)
            r.append(self.hull_radius)
            vel.append((0.0, 0.0))
        if not c:
            return Obstacles.empty()
        return Obstacles(np.array(c, float), np.array(r, float), np.array(vel, float))

    def goals(self) -> list[np.ndarray]:
        """The mission's goals in the local frame (converted once, when the frame is known)."""
        if self._goals is None:
            m = self.cfg.mission
            pts = (m.goal,) if m.goal is not None else m.waypoints
            self._goals = [point_to_local(p, self.frame) for p in pts]
        return self._goals

    # ------------------------------------------------------------ one control tick

    def tick(self, now: float, snap, trigger: str = "telemetry") -> None:
        """One control tick; ``trigger`` is "telemetry" (every steered vessel reported a new
        position) or "deadline" (1.5 periods passed without that)."""
        self.tick_i += 1
        self._trigger = trigger
        self.summary.ticks += 1
        goals = self.goals()
        rows, lost = self._row_inputs(now, snap)
        obstacles = self._obstacles(now, snap, lost)
        formation = snap.formation if snap is not None else None
        leader = self.leader
        commands: dict[str, list] = {}
        result = None
        if not leader.own and formation is not None and self.frame is not None:
            # the leader's process decides the goal and the planned formation heading
            self.goal_index = min(formation.goal_index, len(goals) - 1)
            self.formation_heading = compass_to_enu_rad(math.radians(formation.heading_deg))
            if formation.leader_at_goal and formation.goal_index >= len(goals) - 1 and not self.at_final_goal:
                self._arrive(now, goals[-1])
        goal = goals[self.goal_index]
        t_start = time.perf_counter()
        trigger_rx = max((v.link.telemetry.rx_monotonic for v in rows if v.own), default=None)

        if self.at_final_goal:
            far = []
            if self.cfg.mission.station_keeping == "position" and rows and rows[0] is leader:
                far = [v for v in rows if v.own and v.station_xy is not None and v.last_xy is not None
                       and math.dist(v.last_xy, v.station_xy) > STATION_NEAR_M]
            if far:  # still on its way to its station: the planner steers it round obstacles, to the station
                result = self._plan(now, rows, goal, obstacles,
                                    stations=np.array([v.station_xy if v.station_xy is not None else v.last_xy
                                                       for v in rows], float))
                for k, v in enumerate(rows):
                    if v in far:
                        self._steer(v, result, k, now, commands)
                        v.next_station_vt = -math.inf  # a position target as soon as it is near
            self._station_keep(now, [v for v in rows if v not in far], commands)
        elif not rows or rows[0] is not leader:
            if self.phase != "leader-lost":
                self.phase = "leader-lost"
                self.event(now, "leader lost: followers keep station where they are")
            for v in rows:
                if v.own and v.station_xy is None:
                    v.station_xy = v.last_xy
            self._station_keep(now, rows, commands, hold_here=True)
        else:
            if self.phase in ("starting", "leader-lost"):
                if self.phase == "leader-lost":
                    self.event(now, "leader back: formation resumes")
                    for v in rows:
                        v.station_xy = None
                self.phase = "underway"
            result = self._plan(now, rows, goal, obstacles)
            for k, v in enumerate(rows):
                if v.own:
                    self._steer(v, result, k, now, commands)
            if leader.own:
                d = float(np.hypot(*(leader.last_xy - goal)))
                if d <= self.cfg.mission.arrival_radius_m or result.leader_at_goal:
                    if self.goal_index < len(goals) - 1:
                        self.goal_index += 1
                        self.event(now, f"waypoint {self.goal_index} of {len(goals)} reached; next goal")
                    else:
                        self._arrive(now, goal)
        for v in self.vessels:
            v.was_row = v in rows
        sent = time.perf_counter()
        step_ms = (sent - t_start) * 1000
        self._tick_latency_ms = None
        if trigger == "deadline":
            self.summary.deadline_ticks += 1
        elif trigger_rx is not None and commands:  # the latency of commands a datagram caused
            done = time.monotonic()
            self._tick_latency_ms = round((done - trigger_rx) * 1000, 3)
            self.summary.latencies_ms.append(self._tick_latency_ms)
            for v in rows:
                if v.own:
                    self.summary.ages_ms.append((done - v.link.telemetry.rx_monotonic) * 1000)
        self.summary.step_ms.append(step_ms)
        self._publish(now)
        self._record(now, goal, rows, lost, obstacles, result, commands)

    def _planner_inputs(self, rows: list) -> tuple[FleetState, np.ndarray]:
        positions = np.array([v.last_xy for v in rows], float)
        # measured headings, not the planner's own from the last tick: a boat lags behind the course it
        # is given, and a planner turning from where it thinks the boat points weaves it from side to
        # side (and would check its next motion for contacts from the wrong heading)
        headings = np.array([v.last_heading for v in rows], float)
        speeds = np.array([v.last_speed for v in rows], float)
        theta = self.formation_heading if self.formation_heading is not None else float(headings[0])
        memory = self.state_memory if tuple(v.id for v in rows) == self.memory_rows else None
        slot_ids = np.array([v.index - 1 for v in rows[1:]], dtype=np.int64)
        return FleetState(positions, headings, speeds, theta, memory), slot_ids

    def _warm_up(self, now: float, snap) -> None:
        """One planner step on the fleet as it is, result thrown away (the planner is pure): the
        first real tick would otherwise pay for imports and cold caches (about 20 ms)."""
        rows, lost = self._row_inputs(now, snap)
        if rows:
            state, slot_ids = self._planner_inputs(rows)
            planner_pkg.step(self.cfg.planner, self.params, state, self.goals()[self.goal_index],
                             self._obstacles(now, snap, lost), slot_ids)

    def _plan(self, now: float, rows: list, goal: np.ndarray, obstacles: Obstacles, stations=None):
        state, slot_ids = self._planner_inputs(rows)
        self.formation_heading = state.formation_heading
        ids = tuple(v.id for v in rows)
        t0 = time.perf_counter()
        result = planner_pkg.step(self.cfg.planner, self.params, state, goal, obstacles, slot_ids, stations)
        self.summary.planner_ms.append((time.perf_counter() - t0) * 1000)
        if self.leader.own:
            self.formation_heading = float(result.state.formation_heading)
        self.state_memory = result.state.memory
        self.memory_rows = ids
        if result.stalled and self.phase != "stalled":
            self.event(now, f"planner reports the leader stalled: {result.stall_reason}")
        return result

    def _steer(self, v: Vessel, result, k: int, now: float, commands: dict) -> None:
        """Send row k's planned motion: a velocity target, or, where the planner holds the boat still
        (turning on the spot or stopped), a heading-only target, led so that the autopilot's heading
        controller turns the boat as far as planned (usvlink/steering.py); a zero velocity would turn
        it north."""
        vx, vy = (float(a) for a in result.velocities[k])
        speed = math.hypot(vx, vy)
        if speed >= MIN_VELOCITY_MPS:
            if self.params.rudder:
                # a rudder boat turns only under way, at its autopilot's pace: told the planned course it
                # turns a fraction of the planned turn (2 deg/s for 32 planned on SITL), so it is led too
                course = led_heading(v.last_heading, math.atan2(vy, vx), float(result.wanted_headings[k]),
                                     self.cfg.steering.atc_str_ang_p, self.params.dt_s)
                vx, vy = speed * math.cos(course), speed * math.sin(course)
            v.link.send_velocity(vx, vy, now)
            commands[v.id] = ["velocity", round(vx, 4), round(vy, 4)]
        elif self.params.rudder:
            # a rudder boat cannot turn without way on, and a zero speed does not hold it in wind: it holds
            # its position, where it stops straight ahead (the run-out the safety filter kept clear)
            x, y = v.last_xy
            run_out = v.last_speed ** 2 / (2.0 * (self.cfg.safety.brake_decel_mps2 or 1.0))
            px, py = x + run_out * math.cos(v.last_heading), y + run_out * math.sin(v.last_heading)
            v.link.send_position(px, py, now)
            commands[v.id] = ["position", round(px, 3), round(py, 3)]
        else:
            heading = led_heading(v.last_heading, float(result.state.headings[k]),
                                  float(result.wanted_headings[k]), self.cfg.steering.atc_str_ang_p, self.params.dt_s)
            v.link.send_heading(heading, now)
            commands[v.id] = ["heading", round(heading, 4)]
        v.commanded = True

    def _arrive(self, now: float, goal: np.ndarray) -> None:
        self.at_final_goal = True
        self.at_goal_vs = self.vs(now)
        self.phase = "at-goal"
        heading = self.formation_heading or 0.0
        slots = world_slots(goal, heading, self.params.slot_offsets)
        for v in self.vessels:
            v.station_xy = tuple(goal) if v.index == 0 else tuple(slots[v.index - 1])
        self.event(now, f"leader at the goal: station keeping ({self.cfg.mission.station_keeping})")

    def _station_keep(self, now: float, rows: list, commands: dict, hold_here: bool = False) -> None:
        mode = "position" if hold_here else self.cfg.mission.station_keeping
        for v in rows:
            if not v.own or v.station_xy is None:
                continue
            vt = v.link.vehicle_time_s(now)
            if mode == "position":
                if vt >= v.next_station_vt:
                    v.link.send_position(*v.station_xy, now)
                    v.next_station_vt = vt + STATION_RESEND_S
                    commands[v.id] = ["position", round(v.station_xy[0], 3), round(v.station_xy[1], 3)]
            elif v.phase == "active":
                target = LOITER if mode == "loiter" else HOLD
                v.link.set_mode(target, now)
                v.leaving_mode = v.expected_mode
                v.expected_mode = target
                v.phase = "station"
                commands[v.id] = ["mode", MODE_NAMES[target]]

    def station_settled(self, now: float) -> bool:
        if not self.at_final_goal:
            return False
        waited = self.vs(now) - (self.at_goal_vs or 0.0)
        if waited > 60.0:
            return True
        if self.cfg.mission.station_keeping != "position":
            return waited > 2.0
        for v in self.own:
            if v.phase != "active" or v.station_xy is None or v.last_xy is None:
                continue
            if math.dist(v.last_xy, v.station_xy) > self.cfg.mission.arrival_radius_m \
                    or abs(v.last_speed) > STATION_SETTLED_MPS:  # passing through its station is not there yet
                return False
        return waited > 3.0

    # ------------------------------------------------------------ bus

    def _publish(self, now: float) -> None:
        if self.bus is None or self.frame is None:
            return
        from usvlink.bus import Formation, VesselState

        for v in self.own:  # hands-off vessels too (commanded: false): they stay in everyone's picture
            if v.last_xy is None:
                continue
            t = v.link.telemetry
            lat, lon = self.frame.to_global(*v.last_xy)
            heading = v.last_heading
            self.bus.publish_state(VesselState(
                id=v.id, lat_deg=lat * 1e-7, lon_deg=lon * 1e-7,
                heading_deg=math.degrees(enu_to_compass_rad(heading)) % 360.0,
                speed_mps=min(v.last_speed, 100.0), vn_mps=max(-100.0, min(100.0, t.vy_mps)) if t else 0.0,
                ve_mps=max(-100.0, min(100.0, t.vx_mps)) if t else 0.0, mode=v.link.mode_name[:32],
                commanded=v.phase in ("active", "station") and v.was_row,
                fresh=v.link.is_fresh(now), stamp_unix=time.time()))
        if self.leader.own and self.formation_heading is not None:
            goals = self.goals()
            g = self.frame.to_global(*goals[self.goal_index])
            self.bus.publish_formation(Formation(
                leader_id=self.leader.id, heading_deg=math.degrees(enu_to_compass_rad(self.formation_heading)) % 360.0,
                goal_index=self.goal_index, goal_lat_deg=g[0] * 1e-7, goal_lon_deg=g[1] * 1e-7,
                origin_lat_deg=self.frame.origin_lat_e7 * 1e-7, origin_lon_deg=self.frame.origin_lon_e7 * 1e-7,
                leader_at_goal=self.at_final_goal, phase=self.phase[:32],
                slots={v.id: v.index - 1 for v in self.vessels[1:]}, stamp_unix=time.time()))

    # ------------------------------------------------------------ recording

    def _open_log(self) -> None:
        goals = self.goals()
        obstacles = self._obstacles(time.monotonic(), None, [])
        header = make_header(
            planner=self.cfg.planner, dt_s=self.period_vs, n_boats=len(self.vessels),
            boat_length_m=self.cfg.boat.length_m, boat_width_m=self.cfg.boat.width_m,
            goal=goals[-1], obstacles=obstacles_rows(obstacles.centres, obstacles.radii, obstacles.velocities),
            source="usvlink fleet", vessels=[v.id for v in self.vessels],
            own_vessels=[v.id for v in self.own], waypoints=[g.tolist() for g in goals],
            origin=[self.frame.origin_lat_e7 * 1e-7, self.frame.origin_lon_e7 * 1e-7],
            control_rate_hz=self.cfg.control_rate_hz, speedup=self.speedup, fleet=self.cfg.fleet)
        self.log = RunLogWriter(self.out / LOG_NAME, header)

    def _record(self, now: float, goal, rows: list, lost: list, obstacles: Obstacles, result, commands) -> None:
        if self.log is None:
            return
        n = len(self.vessels)
        nan2 = np.full((n, 2), np.nan)
        positions, slots = nan2.copy(), nan2.copy()
        headings, speeds = np.full(n, np.nan), np.full(n, np.nan)
        forces = {k: nan2.copy() for k in ("attraction", "repulsion", "total")}
        reference = ["none"] * n
        repelled = [False] * n
        in_slot = [False] * n
        for v in self.vessels:
            if v.last_xy is not None:
                positions[v.index] = v.last_xy
                headings[v.index] = v.last_heading
                speeds[v.index] = v.last_speed
            if v.station_xy is not None and self.at_final_goal:
                slots[v.index] = v.station_xy
        leader_at_goal = self.at_final_goal
        if result is not None:
            for k, v in enumerate(rows):
                slots[v.index] = result.slots[k]
                for name in forces:
                    forces[name][v.index] = result.forces[name][k]
                reference[v.index] = str(result.reference[k])
                repelled[v.index] = bool(result.repelled[k])
                in_slot[v.index] = bool(result.in_slot[k])
            leader_at_goal = leader_at_goal or bool(result.leader_at_goal)
        # the log repeats the obstacle list only when it changes: compare the raw arrays, cheaply
        prev, self._recorded_obstacles = self._recorded_obstacles, obstacles
        changed = prev is None or not all(np.array_equal(a, b) for a, b in (
            (prev.centres, obstacles.centres), (prev.radii, obstacles.radii), (prev.velocities, obstacles.velocities)))
        rows_now = obstacles_rows(obstacles.centres, obstacles.radii, obstacles.velocities) if changed else None
        status = {v.id: ("row" if v in rows else next((w for lv, w in lost if lv is v), "unknown"))
                  for v in self.vessels}
        modes = {v.id: v.link.mode_name for v in self.own}
        rec = make_step(
            i=self.tick_i, t_s=self.vs(now), positions=positions, headings=headings, speeds=speeds,
            slots=slots, forces=forces, reference=reference, repelled=repelled, in_slot=in_slot,
            leader_at_goal=leader_at_goal, stalled=bool(result.stalled) if result is not None else False,
            stall_reason=result.stall_reason if result is not None else None,
            obstacles=rows_now,
            goal=[round(float(goal[0]), 3), round(float(goal[1]), 3)], goal_index=self.goal_index,
            phase=self.phase, commands=commands, status=status, modes=modes, wall_unix=round(time.time(), 4),
            trigger=self._trigger, latency_ms=self._tick_latency_ms,
            step_ms=round(self.summary.step_ms[-1], 3) if result else None,
            events=self._pending_events)
        self._pending_events = []
        self.log.write(rec)

    def write_summary(self) -> dict:
        def pct(xs, q):
            return round(float(np.percentile(xs, q)), 3) if xs else None

        ru = resource.getrusage(resource.RUSAGE_SELF)
        wall = time.monotonic() - self.t0
        s = self.summary
        out = {
            "fleet": self.cfg.fleet, "vessels": [v.id for v in self.own], "speedup": self.speedup,
            "ticks": s.ticks, "deadline_ticks": s.deadline_ticks, "wall_s": round(wall, 3),
            "vessel_s": round(self.vs(time.monotonic()), 3),
            "cpu_s": round(ru.ru_utime + ru.ru_stime, 3),
            "latency_ms": {"p50": pct(s.latencies_ms, 50), "p99": pct(s.latencies_ms, 99),
                           "max": pct(s.latencies_ms, 100), "n": len(s.latencies_ms)},
            "telemetry_age_ms": {"p50": pct(s.ages_ms, 50), "p99": pct(s.ages_ms, 99)},
            "step_ms": {"p50": pct(s.step_ms, 50), "p99": pct(s.step_ms, 99)},
            "planner_ms": {"p50": pct(s.planner_ms, 50), "p99": pct(s.planner_ms, 99)},
            "gc_pauses": {"n": len(s.gc_ms), "max_ms": pct(s.gc_ms, 100)},
            "at_goal": self.at_final_goal, "phase": self.phase, "stop_reason": self.stop_reason,
            "links": {v.id: {**v.link.counters.__dict__, "bad_frames": v.link.bad_frames,
                             "phase": v.phase, "hands_off_reason": v.hands_off_reason,
                             "mode": v.link.mode_name} for v in self.own},
            "bus": dict(self.bus.counters) if self.bus is not None else None,
            "events": s.events,
        }
        (self.out / "summary.json").write_text(json.dumps(out, indent=1))
        return out

    def _status(self, now: float, state: str | None = None) -> None:
        """The health file for Docker's HEALTHCHECK (usvlink.health), when asked for."""
        from usvlink.health import ENV_VAR, write_status

        path = self.status_file or os.environ.get(ENV_VAR)
        if not path:
            return
        if state is None:
            state = "starting" if self.log is None else "running"
        try:
            dist = None
            if self.leader.last_xy is not None and self.frame is not None:
                dist = round(math.dist(self.leader.last_xy, self.goals()[self.goal_index]), 2)
            write_status(path, {
                "time_unix": time.time(), "state": state, "phase": self.phase, "ticks": self.summary.ticks,
                "vessel_s": round(self.vs(now), 2), "leader_to_goal_m": dist, "goal_index": self.goal_index,
                "vessels": {v.id: {"phase": v.phase, "fresh": v.link.is_fresh(now), "mode": v.link.mode_name}
                            for v in self.own}})
        except OSError:
            pass  # a full or read-only disk must not stop the boats being steered

    def _progress(self, now: float, force: bool = False) -> None:
        if not force and now - self._last_progress < PROGRESS_EVERY_S:
            return
        self._last_progress = now
        self._status(now, "stopping" if self.phase == "stopping" else None)
        if self.quiet:
            return
        if self.phase == "starting" and self.log is None:
            line = f"usvlink fleet: waiting for vessels: {self.startup_report()}"
        else:
            active = sum(1 for v in self.own if v.was_row)
            dist = ""
            if self.leader.last_xy is not None and self.frame is not None:
                g = self.goals()[self.goal_index]
                dist = f"  leader {math.dist(self.leader.last_xy, g):6.1f} m to goal {self.goal_index + 1}"
            line = (f"usvlink fleet: t={self.vs(now):7.1f} s  {self.phase:<11} steering {active}/{len(self.own)}"
                    f"{dist}  ticks {self.summary.ticks}")
        if sys.stderr.isatty():
            print("\r\033[K" + line, end="", file=sys.stderr, flush=True)
        else:
            print(line, file=sys.stderr, flush=True)

    # ------------------------------------------------------------ main loop

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def run(self) -> int:
        started_wall = time.monotonic()
        ready = False
        snap = None
        while self.stop_reason is None:
            now = time.monotonic()
            if self.bus is not None and not ready:
                snap = self.bus.poll(now)
            for v in self.own:
                if now >= v.next_poll:  # heartbeat, retries: only when due (cheap loop turns)
                    v.link.poll(now)
                    self._watch_socket(v)
                    v.next_poll = min(v.link.next_deadline(now), now + 0.05)
                    if v.intervals_requested and v.phase != "hands-off":  # never commanded again, not even this
                        self._watch_stream(v, now)
                if not ready or v.phase in ("waiting", "arming", "to-guided"):
                    self._startup_step(v, now)
            if not ready:
                self._ensure_frame(now, snap)
                if all(v.phase == "active" for v in self.own) and self.frame is not None:
                    ready = True
                    self.event(now, "all vessels ready: formation control starts")
                    self._warm_up(now, snap)
                    self._freeze_heap()
                    self._open_log()
                    # the first tick waits for telemetry newer than all that (tens of ms): steering on
                    # positions that sat unread meanwhile would start the run late and stale
                    self.last_tick = time.monotonic()
                    self._await_reports(self.last_tick)
                elif now - started_wall > self.cfg.startup.wait_timeout_s:
                    self.event(now, f"start-up timed out after {self.cfg.startup.wait_timeout_s:g} s: "
                                    f"{self.startup_report()}")
                    self.exit_status = 1
                    self.stop_reason = "start-up timeout"
                    break
            else:
                # telemetry drives the tick (it is requested at the control rate); the period
                # and a half is only the fallback, so the phase locks onto the datagrams
                due = self.last_tick + 1.5 * self.period_vs / self.speedup
                if self._arrivals:  # has the set completed? only a new position can complete it
                    self._arrivals = False
                    self._all_new = self._steered_at_tick > 0 and not self._awaited
                all_new = self._all_new
                early = all_new and now >= self.last_tick + MIN_TICK_SPACING * self.period_vs / self.speedup
                if early or now >= due:
                    self.last_tick = now
                    self._all_new = False
                    self._await_reports(now)
                    if self.bus is not None:  # obstacles and peers as of now: they reach this very tick
                        snap = self.bus.poll(now)
                    self.tick(now, snap, "telemetry" if all_new else "deadline")
                    if self.exit_at_goal and self.station_settled(now):
                        self.stop_reason = "at goal"
                        break
            if self.max_duration_s is not None and self.vs(now) > self.max_duration_s:
                self.stop_reason = "max duration"
                break
            self._progress(now)
            until = now + 0.05
            for v in self.own:
                until = min(until, v.next_poll)
            if ready:
                until = min(until, self.last_tick + 1.5 * self.period_vs / self.speedup)
                if self._all_new:  # complete but too soon after the last tick: wake when it may run
                    until = min(until, self.last_tick + MIN_TICK_SPACING * self.period_vs / self.speedup)
            self._wait_and_read(until)
        return self.exit_status

    def _freeze_heap(self) -> None:
        """Move everything alive now (modules, config, links: ~50k objects) out of the collector's
        reach: a full collection over them takes ~10 ms, which would land in some tick's latency."""
        gc.collect()
        gc.freeze()
        started = {}

        def timing(phase, info):
            if phase == "start":
                started["t"] = time.perf_counter()
            elif "t" in started:
                self.summary.gc_ms.append((time.perf_counter() - started.pop("t")) * 1000)

        gc.callbacks.append(timing)
        self._gc_callback = timing

    def shutdown(self) -> None:
        """Every commanded vessel to HOLD (acknowledged or confirmed, or a deadline), then close all."""
        cb = getattr(self, "_gc_callback", None)
        if cb in gc.callbacks:
            gc.callbacks.remove(cb)
        now = time.monotonic()
        to_hold = [v for v in self.own if v.commanded and v.phase != "hands-off"]
        self.phase = "stopping"
        if to_hold:
            self.event(now, f"stopping ({self.stop_reason}): HOLD to {', '.join(v.id for v in to_hold)}")
        pending = {v.id: v.link.set_mode(HOLD, now) for v in to_hold}
        for v in self.own:  # (whatever state the loop left the select list in)
            self._watch_socket(v)
        deadline = now + STOP_DEADLINE_S
        while pending and time.monotonic() < deadline:
            self._wait_and_read(min(deadline, time.monotonic() + 0.05))
            now = time.monotonic()
            for v in to_hold:
                if v.id not in pending:
                    continue
                pc = pending[v.id]
                v.link.poll(now)
                self._watch_socket(v)
                if v.link.custom_mode == HOLD or pc.result == "accepted":
                    del pending[v.id]
                elif pc.done and pc.result != "accepted":  # refused or timed out: ask again until the deadline
                    pending[v.id] = v.link.set_mode(HOLD, now)
        for vid in pending:
            self.event(time.monotonic(), "HOLD not confirmed before the deadline", vid)
        if self.log is not None:
            # the last line keeps the obstacles as they were (the figures draw the scene of the last step)
            self._record(time.monotonic(), self.goals()[self.goal_index], [], [],
                         Obstacles.empty() if self._recorded_obstacles is None else self._recorded_obstacles, None, {})
            self.log.close({"wall_time_s": round(time.monotonic() - self.t0, 3), "stop_reason": self.stop_reason,
                            "at_goal": self.at_final_goal, "events": self.summary.events})
            self.log = None
        self.write_summary()
        for v in self.own:
            v.link.close()
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        self._progress(time.monotonic(), force=True)
        if not self.quiet and sys.stderr.isatty():
            print(file=sys.stderr)


def own_vessel_ids(cfg: FleetConfig, arg: str | None) -> list[str]:
    if not arg:
        return [v.id for v in cfg.vessels]
    ids = [s.strip() for s in arg.split(",") if s.strip()]
    known = {v.id for v in cfg.vessels}
    for i in ids:
        if i not in known:
            raise ConfigError("--vessels", f"{i!r} is not a vessel in the config (known: {', '.join(sorted(known))})")
    if not ids:
        raise ConfigError("--vessels", "names no vessel")
    return ids


def main(args) -> int:
    cfg = load_fleet(args.config)
    own = own_vessel_ids(cfg, getattr(args, "vessels", None))
    speedup = float(getattr(args, "speedup", 1.0) or 1.0)
    if speedup <= 0 or not math.isfinite(speedup):
        raise ConfigError("--speedup", "must be > 0")
    out = Path(args.out) if getattr(args, "out", None) else Path("runs") / time.strftime("fleet-%Y%m%d-%H%M%S")
    svc = FleetService(cfg, own_ids=own, speedup=speedup, out_dir=out, quiet=getattr(args, "quiet", False),
                       exit_at_goal=getattr(args, "exit_at_goal", False),
                       max_duration_s=getattr(args, "max_duration_s", None),
                       status_file=getattr(args, "status_file", None))
    old_handlers = {sig: signal.signal(sig, lambda s, f: svc.request_stop(signal.Signals(s).name))
                    for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _serve(svc, cfg, own, args, out)
    finally:
        for sig, h in old_handlers.items():
            signal.signal(sig, h)


def _serve(svc: FleetService, cfg: FleetConfig, own: list[str], args, out: Path) -> int:
    try:
        if cfg.zenoh.enabled:
            from usvlink.bus import FleetBus

            svc.bus = FleetBus(cfg.zenoh, cfg.fleet, own_ids=own, listen=getattr(args, "zenoh_listen", None),
                               connect=getattr(args, "zenoh_connect", None))
            svc.bus.open()
        rc = svc.run()
    except BaseException as e:  # a fatal error still puts every commanded vessel in HOLD
        svc.stop_reason = svc.stop_reason or f"fatal error: {type(e).__name__}: {e}"
        rc = 1
        if isinstance(e, ConfigError):
            svc.shutdown()
            raise
        import traceback

        traceback.print_exc()
    else:
        svc.stop_reason = svc.stop_reason or "done"
    try:
        svc.shutdown()
    except Exception:  # closing must not mask the exit status
        import traceback

        traceback.print_exc()
        rc = rc or 1
    if not svc.quiet:
        print(f"usvlink fleet: stopped ({svc.stop_reason}); run folder {out}", file=sys.stderr)
    return rc
