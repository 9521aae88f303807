"""`usvlink fleet`: drive a fleet of ArduRover boats in formation.

The imperative shell: one thread, one event loop (``select`` over the vessel links and a
wake-up pipe for signals) that reads the links and the bus, keeps the clocks, and calls
three pure parts, then sends what they decided:

- usvlink/vessel_rules.py: each vessel's start-up, the operator's rules and the reading of
  its failsafes (observations in, decisions and events out);
- usvlink/mission.py: goals and waypoints, who leads, leader lost, arrival, station
  keeping, a stall, the end;
- usvlink/tick.py: one control tick, the fleet's rows, the planner's step and each
  vessel's command, from inputs alone (a recorded run replays through it).

A tick runs as soon as every steered vessel has reported a new position (telemetry is
requested at the control rate), or when 1.5 periods are over. Records go to
usvlink/recorder.py (run log, summary, status file, progress line, events); the bus to
usvlink/bus_bridge.py. SIGINT/SIGTERM or a fatal error: HOLD to every commanded vessel.

Time: the vessels' clock runs ``--speedup`` times the wall clock; the control rate,
station keeping and freshness are in vessel seconds.
"""
from __future__ import annotations

import gc
import math
import os
import select
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from usvlink import bus_bridge
from usvlink.config import ConfigError, FleetConfig, GeoPointConfig, load_fleet
from usvlink.geo import LocalFrame, compass_to_enu_rad
from usvlink.hull import hull_circumradius
from usvlink.mavlink.link import HOLD, ROVER_MODES, VesselLink
from usvlink.mavlink.wire import read_signing_key
from usvlink.mission import Mission
from usvlink.planner.params import params_from_fleet
from usvlink.recorder import Recorder, progress_line
from usvlink.record import make_header, obstacles_rows
from usvlink.tick import ROW, UNKNOWN, FleetMember, PlannerMemory, TickSetup, control_tick, rounded_pose, warm_up
from usvlink.vessel_rules import STARTING_PHASES, Observation, VesselRules

STREAM_CHECK_S = 5.0      # vessel seconds between checks that positions come at the rate asked for
STOP_DEADLINE_S = 1.2     # wall seconds to wait for HOLD acknowledgements at shutdown
PROGRESS_EVERY_S = 1.0    # wall seconds between progress lines
MIN_TICK_SPACING = 0.25   # periods: a late telemetry burst followed by an on-time one does not wait long


def fleet_params(cfg: FleetConfig):
    return params_from_fleet(cfg, 1.0 / cfg.control_rate_hz)


def point_to_local(p: GeoPointConfig, frame: LocalFrame) -> np.ndarray:
    if p.x_m is not None:
        return np.array([p.x_m, p.y_m], float)
    return np.array(frame.to_local(p.lat_deg * 1e7, p.lon_deg * 1e7), float)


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
    """The rules' observation of a vessel, from its link."""
    link = v.link
    t = link.telemetry
    return Observation(
        vehicle_time_s=link.vehicle_time_s(now), heartbeat_rx=link.heartbeat_rx, custom_mode=link.custom_mode,
        armed=link.armed, critical=link.critical, gcs_failsafe=link.gcs_failsafe, failsafe_rx=link.failsafe_rx,
        failsafe_cleared_rx=link.failsafe_cleared_rx, failsafe_reports=tuple(link.failsafe_reports),
        heartbeat_gap_s=link.heartbeat_gap_s(v.rules.confirmed_rx, now), has_gps_fix=link.has_gps_fix,
        has_position=t is not None and t.x_m is not None,
        arm_text=next((s for s in reversed(link.statustexts) if "arm" in s.lower()), "") if arm_text else "")


def open_links(cfg: FleetConfig, vessels: list, speedup: float, frame, recorder: Recorder) -> list:
    """A VesselLink to each of ``vessels`` (members), its tlog in the run folder."""
    key = None
    if cfg.mavlink.signing_key_file:
        try:
            key = read_signing_key(cfg.mavlink.signing_key_file)
        except (OSError, ValueError) as e:
            raise ConfigError("mavlink.signing_key_file", str(e)) from None
    links = []
    for m in vessels:
        vc = cfg.vessels[m.index]
        try:
            links.append(VesselLink(vc, cfg.mavlink, speedup=speedup, frame=frame,
                                    tlog_path=recorder.tlog_path(m.id), signing_key=key))
        except OSError as e:  # an unknown host, a port in use: the config's fault, before anything moved
            for link in links:
                link.close()
            raise ConfigError(f"vessels[{m.index}].link", f"cannot open {vc.link}: {e.strerror or e}") from None
    return links


class FleetService:
    def __init__(self, cfg: FleetConfig, *, own_ids: list[str], speedup: float = 1.0,
                 out_dir: Path, quiet: bool = False, exit_at_goal: bool = False,
                 max_duration_s: float | None = None, status_file: str | None = None):
        self.cfg = cfg
        self.speedup = speedup
        self.exit_at_goal = exit_at_goal
        self.max_duration_s = max_duration_s
        self.period_vs = 1.0 / cfg.control_rate_hz
        params = fleet_params(cfg)
        self.setup = TickSetup(cfg.planner, params, hull_circumradius(cfg.boat.length_m, cfg.boat.width_m),
                               cfg.steering.atc_str_ang_p, cfg.mission.station_keeping)
        self.frame: Optional[LocalFrame] = (LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg)
                                            if cfg.origin is not None else None)
        self.members = [FleetMember(i, v.id, v.id in own_ids) for i, v in enumerate(cfg.vessels)]
        self.leader = self.members[0]
        self.mission = Mission([], arrival_radius_m=cfg.mission.arrival_radius_m,
                               station_keeping=cfg.mission.station_keeping, slot_offsets=params.slot_offsets,
                               leader_own=self.leader.own)
        self.memory = PlannerMemory()
        self.recorder = Recorder(out_dir, quiet=quiet, status_file=status_file)
        self.stop_reason: Optional[str] = None
        self.exit_status = 0
        self.tick_i = 0
        self.last_tick = -math.inf
        self.t0 = time.monotonic()
        self.bus = None
        self._last_progress = 0.0
        self._bus_obstacles: set = set()
        self._static: Optional[tuple] = None
        self._tick_latency_ms: Optional[float] = None
        self._trigger = "none"
        self._arrivals = False  # a position report arrived since the loop last looked
        self._all_new = False  # every steered vessel has reported since the last tick
        self._awaited: set = set()  # steered vessels (as of the last tick) yet to report a new position
        self._steered_at_tick = 0
        self._fd_vessel: dict[int, Vessel] = {}  # the links' sockets (they change only when polled or read)
        self._rlist: list[int] = []
        self._wake_r, self._wake_w = os.pipe()  # a signal handler wakes the select loop through it
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        mine = [m for m in self.members if m.own]
        links = open_links(cfg, mine, speedup, self.frame, self.recorder)
        self.own = [Vessel(m, VesselRules(m.id, cfg.startup.arm, cfg.startup.force_arm), link)
                    for m, link in zip(mine, links)]
        if self.frame is not None:
            self._frame_known()

    # ------------------------------------------------------------ clocks and events

    def vs(self, now: float) -> float:
        """Mission time in vessel seconds since the service started."""
        return (now - self.t0) * self.speedup

    def event(self, now: float, text: str, vessel: str | None = None, **extra) -> None:
        self.recorder.event(self.vs(now), text, vessel, **extra)

    def _carry_out(self, v: Vessel, decisions, now: float) -> None:
        """Do what a vessel's rules decided."""
        for d in decisions:
            if d.kind == "event":
                self.event(now, d.value, v.id)
            elif d.kind == "mode":
                v.link.set_mode(d.value, now)
            elif d.kind == "arm":
                v.link.arm(force=d.value, now=now)
            elif d.kind == "telemetry":
                v.link.request_telemetry(self.cfg.control_rate_hz, now)
            elif d.kind == "release":
                v.link.cancel_commands()
                if self.bus is not None:
                    self.bus.release_vessel(v.id)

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
        self._awaited = {v for v in self.own if v.rules.steered and v.link.is_fresh(now)}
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
            if v.link.heartbeat_rx != v.mode_checked_rx or v.rules.wants_heartbeats():  # a new heartbeat
                v.mode_checked_rx = v.link.heartbeat_rx
                if self.mission.phase != "stopping":  # the HOLD we send at shutdown is our own hand
                    self._carry_out(v, v.rules.on_heartbeat(observe(v, now)), now)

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

    # ------------------------------------------------------------ frame and start-up

    def _frame_known(self) -> None:
        m = self.cfg.mission
        self.mission.goals = [point_to_local(p, self.frame) for p in ((m.goal,) if m.goal is not None else m.waypoints)]
        self._static = ([tuple(point_to_local(o, self.frame)) for o in self.cfg.obstacles],
                        [o.radius_m for o in self.cfg.obstacles])

    def _ensure_frame(self, now: float, snap=None) -> bool:
        if self.frame is not None:
            return True
        lat = lon = None
        lv = self.own[0] if self.leader.own else None
        if lv is not None and lv.link.telemetry is not None and lv.link.has_gps_fix:
            lat, lon = lv.link.telemetry.lat_e7, lv.link.telemetry.lon_e7
        elif snap is not None and snap.formation is not None and snap.formation.origin_lat_deg is not None:
            lat, lon = snap.formation.origin_lat_deg * 1e7, snap.formation.origin_lon_deg * 1e7
        if lat is None:
            return False
        self.frame = LocalFrame(lat, lon)
        for v in self.own:
            v.link.relocalise(self.frame)
        self._frame_known()
        self.event(now, f"local origin at the leader's first fix {lat * 1e-7:.7f}, {lon * 1e-7:.7f}")
        return True

    def startup_report(self, now: float) -> str:
        return "; ".join(f"{v.id}: {v.rules.startup_report(observe(v, now, arm_text=True))}" for v in self.own)

    # ------------------------------------------------------------ one control tick

    def _observe_fleet(self, now: float, snap) -> None:
        """Every member as of now: our vessels from their links and rules, peers from the bus."""
        timeout_s = self.cfg.mavlink.telemetry_timeout_s
        for v in self.own:
            link, m, rules = v.link, v.member, v.rules
            fresh = link.is_fresh(now)
            t = link.telemetry
            if t is not None and t.x_m is not None:
                # as it is now; a stale vessel stays an obstacle where it last was
                x, y, heading = link.pose_now(now, carry=fresh)
                xy, heading, speed = rounded_pose(x, y, heading, t.speed_mps)
                m.xy, m.speed = xy, speed
                if heading is not None:
                    m.heading = heading
            text = rules.on_tick(fresh, link.telemetry_age_s(now))
            if text is not None:
                self.event(now, text, v.id)
            status = rules.status(fresh)
            m.status = status if status == ROW or m.xy is not None else UNKNOWN
            m.phase = rules.phase
            m.vessel_t_s = link.vehicle_time_s(now)
        for m in self.members:
            if not m.own:
                bus_bridge.peer_member(m, snap, self.frame, now, self.speedup, timeout_s)

    def _external_obstacles(self, now: float, snap) -> tuple:
        """The config's obstacles and the bus's, as (centres, radii, velocities) lists."""
        c, r = list(self._static[0]), list(self._static[1])
        vel = [(0.0, 0.0)] * len(c)
        if snap is not None:
            news, self._bus_obstacles = bus_bridge.add_bus_obstacles(snap, self.frame, now, self._bus_obstacles,
                                                                     c, r, vel)
            for text in news:
                self.event(now, text)
        return c, r, vel

    def _formation(self, snap) -> Optional[tuple]:
        """The leader's process's goal and formation heading, when another process drives the leader."""
        f = snap.formation if snap is not None else None
        if self.leader.own or f is None or self.frame is None:
            return None
        return f.goal_index, compass_to_enu_rad(math.radians(f.heading_deg)), f.leader_at_goal

    def tick(self, now: float, snap, trigger: str = "telemetry") -> None:
        """One control tick; ``trigger`` is "telemetry" (every steered vessel reported a new
        position) or "deadline" (1.5 periods passed without that)."""
        self.tick_i += 1
        self._trigger = trigger
        summary = self.recorder.summary
        summary.ticks += 1
        self._observe_fleet(now, snap)
        external = self._external_obstacles(now, snap)
        formation = self._formation(snap)
        t_start = time.perf_counter()
        steered = [v for v in self.own if v.member.status == ROW]
        trigger_rx = max((v.link.telemetry.rx_monotonic for v in steered), default=None)
        tr = control_tick(self.setup, self.mission, self.memory, self.members, external, self.vs(now),
                          formation, time.perf_counter)
        for v in self.own:
            cmd = tr.commands.get(v.id)
            if cmd is not None:
                self._send(v, cmd, now)
        step_ms = (time.perf_counter() - t_start) * 1000
        self._tick_latency_ms = None
        if trigger == "deadline":
            summary.deadline_ticks += 1
        elif trigger_rx is not None and tr.commands:  # the latency of commands a datagram caused
            done = time.monotonic()
            self._tick_latency_ms = round((done - trigger_rx) * 1000, 3)
            summary.latencies_ms.append(self._tick_latency_ms)
            for v in steered:
                summary.ages_ms.append((done - v.link.telemetry.rx_monotonic) * 1000)
        summary.step_ms.append(step_ms)
        if tr.planner_ms is not None:
            summary.planner_ms.append(tr.planner_ms)
        for text in tr.events:
            self.event(now, text)
        if self.bus is not None and self.frame is not None:
            bus_bridge.publish(self.bus, self.frame, self.own, self.mission, self.leader, self.members, now)
        self._record(now, tr.obstacles, tr.result, tr.commands, formation,
                     step_ms=round(step_ms, 3) if tr.result is not None else None)

    def _send(self, v: Vessel, cmd: tuple, now: float) -> None:
        kind = cmd[0]
        if kind == "velocity":
            v.link.send_velocity(cmd[1], cmd[2], now)
        elif kind == "heading":
            v.link.send_heading(cmd[1], now)
        elif kind == "position":
            v.link.send_position(cmd[1], cmd[2], now)
        elif kind == "mode":  # a station mode at the goal: our own hand
            mode = ROVER_MODES[cmd[1]]
            v.link.set_mode(mode, now)
            v.rules.to_station_mode(mode)

    # ------------------------------------------------------------ recording

    def _open_log(self) -> None:
        c, r = self._static
        header = make_header(
            planner=self.cfg.planner, dt_s=self.period_vs, n_boats=len(self.members),
            boat_length_m=self.cfg.boat.length_m, boat_width_m=self.cfg.boat.width_m,
            goal=self.mission.goals[-1], obstacles=obstacles_rows(np.array(c, float).reshape(-1, 2), np.array(r, float)),
            source="usvlink fleet", vessels=[m.id for m in self.members],
            own_vessels=[v.id for v in self.own], waypoints=[g.tolist() for g in self.mission.goals],
            origin=[self.frame.origin_lat_e7 * 1e-7, self.frame.origin_lon_e7 * 1e-7],
            control_rate_hz=self.cfg.control_rate_hz, speedup=self.speedup, fleet=self.cfg.fleet)
        self.recorder.open_log(header)

    def _record(self, now: float, obstacles, result, commands: dict, formation=None, step_ms=None,
                final: bool = False) -> None:
        self.recorder.step(i=self.tick_i, t_s=self.vs(now), members=self.members, mission=self.mission,
                           obstacles=obstacles, result=result, commands=commands,
                           modes={v.id: v.link.mode_name for v in self.own}, wall_unix=time.time(),
                           trigger=self._trigger, latency_ms=self._tick_latency_ms, step_ms=step_ms, final=final,
                           formation=formation)

    def _progress(self, now: float, force: bool = False) -> None:
        if not force and now - self._last_progress < PROGRESS_EVERY_S:
            return
        self._last_progress = now
        phase = self.mission.phase
        dist = None
        if self.leader.xy is not None and self.frame is not None:
            dist = math.dist(self.leader.xy, self.mission.goal)
        state = "stopping" if phase == "stopping" else "starting" if self.recorder.log is None else "running"
        self.recorder.status({
            "time_unix": time.time(), "state": state, "phase": phase, "ticks": self.recorder.summary.ticks,
            "vessel_s": round(self.vs(now), 2), "leader_to_goal_m": None if dist is None else round(dist, 2),
            "goal_index": self.mission.goal_index,
            "vessels": {v.id: {"phase": v.rules.phase, "fresh": v.link.is_fresh(now), "mode": v.link.mode_name}
                        for v in self.own}})
        if self.recorder.quiet:
            return
        if phase == "starting" and self.recorder.log is None:
            self.recorder.progress(f"usvlink fleet: waiting for vessels: {self.startup_report(now)}")
        else:
            self.recorder.progress(progress_line(
                t_s=self.vs(now), phase=phase, steering=sum(1 for v in self.own if v.member.was_row),
                own=len(self.own), leader_to_goal_m=dist, goal_number=self.mission.goal_index + 1,
                ticks=self.recorder.summary.ticks))

    # ------------------------------------------------------------ main loop

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        try:
            os.write(self._wake_w, b"x")
        except OSError:
            pass

    def _start(self, now: float, snap) -> None:
        """Every vessel active and the frame known: formation control starts."""
        self.event(now, "all vessels ready: formation control starts")
        self._observe_fleet(now, snap)  # one planner step thrown away: the first real tick would otherwise
        warm_up(self.setup, self.mission, self.memory, self.members,  # pay for imports, cold caches (20 ms)
                self._external_obstacles(now, snap))
        self._freeze_heap()
        self._open_log()
        # the first tick waits for telemetry newer than all that (tens of ms): steering on
        # positions that sat unread meanwhile would start the run late and stale
        self.last_tick = time.monotonic()
        self._await_reports(self.last_tick)

    def run(self) -> int:
        started_wall = time.monotonic()
        ready = False
        snap = None
        period_wall = self.period_vs / self.speedup
        while self.stop_reason is None:
            now = time.monotonic()
            if self.bus is not None and not ready:
                snap = self.bus.poll(now)
            for v in self.own:
                if now >= v.next_poll:  # heartbeat, retries: only when due (cheap loop turns)
                    v.link.poll(now)
                    self._watch_socket(v)
                    v.next_poll = min(v.link.next_deadline(now), now + 0.05)
                    if v.rules.intervals_requested and v.rules.phase != "hands-off":  # never commanded again
                        self._watch_stream(v, now)
                if not ready or v.rules.phase in STARTING_PHASES:
                    self._carry_out(v, v.rules.startup(observe(v, now)), now)
            if not ready:
                self._ensure_frame(now, snap)
                if all(v.rules.phase == "active" for v in self.own) and self.frame is not None:
                    ready = True
                    self._start(now, snap)
                elif now - started_wall > self.cfg.startup.wait_timeout_s:
                    self.event(now, f"start-up timed out after {self.cfg.startup.wait_timeout_s:g} s: "
                                    f"{self.startup_report(now)}")
                    self.exit_status = 1
                    self.stop_reason = "start-up timeout"
                    break
            else:
                # telemetry drives the tick (it is requested at the control rate); the period
                # and a half is only the fallback, so the phase locks onto the datagrams
                due = self.last_tick + 1.5 * period_wall
                if self._arrivals:  # has the set completed? only a new position can complete it
                    self._arrivals = False
                    self._all_new = self._steered_at_tick > 0 and not self._awaited
                all_new = self._all_new
                early = all_new and now >= self.last_tick + MIN_TICK_SPACING * period_wall
                if early or now >= due:
                    self.last_tick = now
                    self._all_new = False
                    self._await_reports(now)
                    if self.bus is not None:  # obstacles and peers as of now: they reach this very tick
                        snap = self.bus.poll(now)
                    self.tick(now, snap, "telemetry" if all_new else "deadline")
                    if self.mission.stop_reason is not None:  # the planner gave up
                        self.stop_reason = self.mission.stop_reason
                        self.exit_status = self.mission.exit_status
                        break
                    if self.exit_at_goal and self.mission.settled(self.members, self.vs(now)):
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
                until = min(until, self.last_tick + 1.5 * period_wall)
                if self._all_new:  # complete but too soon after the last tick: wake when it may run
                    until = min(until, self.last_tick + MIN_TICK_SPACING * period_wall)
            self._wait_and_read(until)
        return self.exit_status

    def _freeze_heap(self) -> None:
        """Move everything alive now (modules, config, links: ~50k objects) out of the collector's
        reach: a full collection over them takes ~10 ms, which would land in some tick's latency."""
        gc.collect()
        gc.freeze()
        started = {}
        pauses = self.recorder.summary.gc_ms

        def timing(phase, info):
            if phase == "start":
                started["t"] = time.perf_counter()
            elif "t" in started:
                pauses.append((time.perf_counter() - started.pop("t")) * 1000)

        gc.callbacks.append(timing)
        self._gc_callback = timing

    def shutdown(self) -> None:
        """Every commanded vessel to HOLD (acknowledged or confirmed, or a deadline), then close all."""
        cb = getattr(self, "_gc_callback", None)
        if cb in gc.callbacks:
            gc.callbacks.remove(cb)
        now = time.monotonic()
        to_hold = [v for v in self.own if v.rules.stopping()]
        self.mission.phase = "stopping"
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
        if self.recorder.log is not None:
            # the last line keeps the obstacles as they were (the figures draw the scene of the last step)
            self._record(time.monotonic(), self.recorder.recorded_obstacles, None, {}, final=True)
            self.recorder.close_log({"wall_time_s": round(time.monotonic() - self.t0, 3),
                                     "stop_reason": self.stop_reason, "at_goal": self.mission.at_final_goal})
        self.write_summary()
        for v in self.own:
            v.link.close()
        if self.bus is not None:
            self.bus.close()
            self.bus = None
        self._progress(time.monotonic(), force=True)
        self.recorder.end_progress()

    def write_summary(self) -> dict:
        now = time.monotonic()
        return self.recorder.write_summary({
            "fleet": self.cfg.fleet, "vessels": [v.id for v in self.own], "speedup": self.speedup,
            "wall_s": round(now - self.t0, 3), "vessel_s": round(self.vs(now), 3),
            "at_goal": self.mission.at_final_goal, "phase": self.mission.phase, "stop_reason": self.stop_reason,
            "links": {v.id: {**v.link.counters.__dict__, "bad_frames": v.link.bad_frames,
                             "phase": v.rules.phase, "hands_off_reason": v.rules.hands_off_reason,
                             "mode": v.link.mode_name} for v in self.own},
            "bus": dict(self.bus.counters) if self.bus is not None else None})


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
    if not svc.recorder.quiet:
        print(f"usvlink fleet: stopped ({svc.stop_reason}); run folder {out}", file=sys.stderr)
    return rc
