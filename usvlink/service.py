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

Around them: usvlink/links.py (our vessels, their links, the select set),
usvlink/fleet_picture.py (the tick's inputs from the links, the rules and the bus),
usvlink/tick_trigger.py (a tick as soon as every steered vessel has reported a new
position, at the latest after 1.5 periods), usvlink/bus_bridge.py (publishing) and
usvlink/recorder.py (run log, summary, status file, progress line, events), which knows
nothing of the rules. SIGINT/SIGTERM or a fatal error: HOLD to every commanded vessel.

Time: the vessels' clock runs ``--speedup`` times the wall clock; the control rate,
station keeping and freshness are in vessel seconds.
"""
from __future__ import annotations

import copy
import gc
import logging
import math
import signal
import time
from pathlib import Path
from typing import Optional

import numpy as np

from usvlink import autopilot, bus_bridge
from usvlink.config import ConfigError, FleetConfig, load_fleet
from usvlink.fleet_picture import FleetPicture
from usvlink.geo import LocalFrame
from usvlink.links import (LinkSet, Vessel, observe, open_vessels, send_command, stream_too_slow,
                           unsigned_exposed_links)
from usvlink.mavlink.link import HOLD
from usvlink.mission import Mission
from usvlink.rate_limit import RepeatLimiter
from usvlink.recorder import Recorder, progress_line
from usvlink.record import fresh_run_dir, make_header, obstacles_rows
from usvlink.step_watchdog import StepWatchdog
from usvlink.tick import (ROW, UNCERTAIN, FleetMember, PlannerMemory, TickSetup, control_tick, hold_command,
                          member_slots, warm_up)
from usvlink.tick_rate import TickRate
from usvlink.tick_trigger import TickTrigger
from usvlink.vessel_rules import STARTING_PHASES

log = logging.getLogger("usvlink.fleet")

STOP_DEADLINE_S = 1.2     # wall seconds to wait for HOLD acknowledgements at shutdown
PROGRESS_EVERY_S = 1.0    # wall seconds between progress lines
REPEAT_EVERY_S = 10.0     # wall seconds between two of the same event (or bus drop reason) in a row
PICTURE_EVERY_S = 0.5     # wall seconds between the operator's picture samples on the bus (`usvlink view`)


class FleetService:
    """One `usvlink fleet` process: its vessels, the mission, and the loop that drives them."""

    def __init__(self, cfg: FleetConfig, *, own_ids: list[str], speedup: float = 1.0,
                 out_dir: Path, quiet: bool = False, exit_at_goal: bool = False,
                 max_duration_s: float | None = None, status_file: str | None = None):
        self.cfg = cfg
        self.speedup = speedup
        self.exit_at_goal = exit_at_goal
        self.max_duration_s = max_duration_s
        self.period_vs = 1.0 / cfg.control_rate_hz
        self.setup = TickSetup.from_config(cfg)
        frame = LocalFrame.from_degrees(cfg.origin.lat_deg, cfg.origin.lon_deg) if cfg.origin is not None else None
        self.members = [FleetMember(i, v.id, v.id in own_ids) for i, v in enumerate(cfg.vessels)]
        self.mission = Mission.for_fleet(cfg, [], self.setup.params.slot_offsets, own_ids=set(own_ids))
        self._formation_seq = 0  # formation references we published
        self.memory = PlannerMemory()
        self.recorder = Recorder(out_dir, quiet=quiet, status_file=status_file)
        self.stop_reason: Optional[str] = None
        self.exit_status = 0
        self.tick_i = 0
        self.trigger = TickTrigger(self.period_vs / speedup)
        self.tick_rate = TickRate(cfg.control_rate_hz)
        self.recorder.summary.tick_intervals_ms = self.tick_rate.intervals_ms
        self.watchdog: Optional[StepWatchdog] = None  # from the start of formation control
        self._overrun_holds: dict = {}  # vessel -> the hold command the watchdog sends it, this overrun
        self.t0 = time.monotonic()
        self.bus = None
        self._last_progress = 0.0
        self._repeats = RepeatLimiter(REPEAT_EVERY_S)  # the same event again and again: once in a while
        self._last_event: dict = {}  # vessel (None: the fleet) -> its newest event text
        self._drops = RepeatLimiter(REPEAT_EVERY_S)    # bus drops, per reason
        self._last_picture = -math.inf
        self._tick_latency_ms: Optional[float] = None
        self._trigger = "none"
        self.own: list[Vessel] = open_vessels(cfg, [m for m in self.members if m.own], speedup, frame,
                                              self.recorder.tlog_path)
        self.links = LinkSet(self.own)
        self.picture = FleetPicture(cfg, self.members, self.own, self.mission, speedup, self.event, frame)

    @property
    def frame(self) -> Optional[LocalFrame]:
        return self.picture.frame

    @property
    def leader(self):
        """The member that leads now (usvlink.leadership)."""
        return self.mission.leader_of(self.members)

    # ------------------------------------------------------------ clocks and events

    def vs(self, now: float) -> float:
        """Mission time in vessel seconds since the service started."""
        return (now - self.t0) * self.speedup

    def event(self, now: float, text: str, vessel: str | None = None, **extra) -> None:
        """Record an event; the same one for the same vessel again and again is said at most every
        REPEAT_EVERY_S with how often it came meanwhile (and how often since, when something else is said)."""
        prev = self._last_event.get(vessel)
        if prev is not None and prev != text:
            held = self._repeats.end((vessel, prev))
            if held:
                self.recorder.event(self.vs(now), f"{prev} (said {held} more times)", vessel)
        self._last_event[vessel] = text
        held = self._repeats.admit((vessel, text), now)
        if held is None:
            return
        self.recorder.event(self.vs(now), text + (f" (and {held} more times since)" if held else ""), vessel,
                            **extra)

    def _bus_poll(self, now: float):
        """The bus as of now; its drops logged (per reason at most every REPEAT_EVERY_S, with a count) and
        the refused obstacles' publishers answered."""
        snap = self.bus.poll(now)
        for reason, what in self.bus.take_notices():
            held = self._drops.admit(reason, now)
            if held is not None:
                self.recorder.event(self.vs(now), f"bus: {what or reason}" +
                                    (f" (and {held} more dropped as {reason} since)" if held else ""), None)
        self.bus.answer_refusals()
        return snap

    def _carry_out(self, v: Vessel, decisions, now: float) -> None:
        """Do what a vessel's rules decided."""
        for d in decisions:
            if d.kind == "event":
                self.event(now, d.value, v.id, **({"reason": d.reason} if d.reason else {}))
            elif d.kind == "mode":
                v.link.set_mode(d.value, now)
            elif d.kind == "arm":
                v.link.arm(force=d.value, now=now)
            elif d.kind == "telemetry":
                v.link.request_telemetry(self.cfg.control_rate_hz, now)
            elif d.kind == "clock":
                v.link.request_clock(now)
            elif d.kind == "release":
                v.link.cancel_commands()
                if self.bus is not None:
                    self.bus.release_vessel(v.id)

    # ------------------------------------------------------------ I/O

    def _steered_now(self, now: float) -> set:
        """The vessels steered now, whose new positions complete the next tick's set."""
        return {v for v in self.own if v.rules.steered and v.link.is_fresh(now)}

    def _on_read(self, v: Vessel, now: float) -> None:
        """A link was read: a new position for the tick trigger, a new heartbeat for the rules."""
        t = v.link.telemetry
        if t is not None and t.rx_monotonic == now:
            self.trigger.arrived(v)
        if v.link.reboots != v.rules.reboots_seen:
            self._carry_out(v, v.rules.on_reboot(observe(v, now)), now)
        if v.link.heartbeat_rx != v.mode_checked_rx or v.rules.wants_heartbeats():  # a new heartbeat
            v.mode_checked_rx = v.link.heartbeat_rx
            if self.mission.phase != "stopping":  # the HOLD we send at shutdown is our own hand
                self._carry_out(v, v.rules.on_heartbeat(observe(v, now)), now)

    def _watch_stream(self, v: Vessel, now: float) -> None:
        """Ask again for the control-rate telemetry of a vessel that streams its positions too slowly:
        the planner would otherwise steer on second-old positions for good."""
        gap_s = stream_too_slow(v, now, self.cfg.control_rate_hz)
        if gap_s is not None:
            v.link.request_telemetry(self.cfg.control_rate_hz, now)
            self.event(now, f"positions every {gap_s:.1f} s, not {1.0 / self.cfg.control_rate_hz:g} s: "
                            f"telemetry rates asked for again", v.id)

    def startup_report(self, now: float) -> str:
        return "; ".join(f"{v.id}: {v.rules.startup_report(observe(v, now, arm_text=True))}" for v in self.own)

    # ------------------------------------------------------------ one control tick

    def tick(self, now: float, snap, trigger: str = "telemetry") -> None:
        """One control tick; ``trigger`` is "telemetry" (every steered vessel reported a new
        position) or "deadline" (1.5 periods passed without that)."""
        self.tick_i += 1
        self._trigger = trigger
        summary = self.recorder.summary
        summary.ticks += 1
        text = self.tick_rate.tick(self.vs(now))
        summary.late_ticks = self.tick_rate.late
        if text is not None:
            self.event(now, text)
        self.picture.observe(now, snap, loop_behind=self.tick_rate.behind)
        external = self.picture.external_obstacles(now, snap)
        references, claims = self.picture.references(now, snap)
        t_start = time.perf_counter()
        steered = [v for v in self.own if v.member.status == ROW]
        trigger_rx = max((v.link.telemetry.rx_monotonic for v in steered), default=None)
        self.watchdog.step_started()
        tr = control_tick(self.setup, self.mission, self.memory, self.members, external, self.vs(now),
                          None, time.perf_counter, references, claims)
        overran = self.watchdog.step_ended()
        if overran:  # the boats were held meanwhile; commands planned from positions that old are not sent
            summary.planner_overruns += 1
            self._overrun_holds = {}
            self.event(now, f"planner step over its budget of {self.watchdog.budget_s * 1000:.0f} ms (wall): "
                            f"boats held meanwhile, its commands not sent")
        else:
            for v in self.own:
                cmd = tr.commands.get(v.id)
                if cmd is not None:
                    send_command(v, cmd, now)
        step_ms = (time.perf_counter() - t_start) * 1000
        self._tick_latency_ms = None
        if trigger == "deadline":
            summary.deadline_ticks += 1
        elif trigger_rx is not None and tr.commands and not overran:  # the latency of commands a datagram caused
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
            if bus_bridge.publish(self.bus, self.frame, self.own, self.mission, self.members, now,
                                  self._formation_seq):
                self._formation_seq += 1
        self._record(now, tr.goal, tr.obstacles, tr.result, tr.commands, tr.formation,
                     step_ms=round(step_ms, 3) if tr.result is not None else None, planned=tr.planned,
                     overrun=overran)
        self._publish_picture(now, tr)

    def _publish_picture(self, now: float, tr=None) -> None:
        """The operator's picture on the bus, at most every PICTURE_EVERY_S: after a tick's commands
        are out (the next set of positions is a period away), or during start-up."""
        if self.bus is None or now - self._last_picture < PICTURE_EVERY_S:
            return
        self._last_picture = now
        planned, result = (tr.planned, tr.result) if tr is not None else ([], None)
        slots = {m.id: xy for m, xy in member_slots(self.members, planned, result, self.mission.at_final_goal)}
        bus_bridge.publish_picture(self.bus, self.frame, self.own, slots, self.recorder.summary.events, now)

    def _hold_steered(self) -> None:
        """The watchdog's hold (in its thread, while a planner step overruns): the safe command of its
        kind to every vessel steered at this tick, from where the tick saw it (worked out on a copy: the
        tick owns its members)."""
        now = time.monotonic()
        for v in self.own:
            m = v.member
            if m.status not in (ROW, UNCERTAIN) or m.xy is None:
                continue
            cmd = self._overrun_holds.get(v)
            if cmd is None:
                cmd = self._overrun_holds[v] = hold_command(self.setup, copy.copy(m))
            send_command(v, cmd, now)

    # ------------------------------------------------------------ recording

    def _open_log(self) -> None:
        c, r = self.picture.static
        header = make_header(
            planner=self.cfg.planner, dt_s=self.period_vs, n_boats=len(self.members),
            boat_length_m=self.cfg.boat.length_m, boat_width_m=self.cfg.boat.width_m,
            goal=self.mission.goals[-1],
            obstacles=obstacles_rows(np.array(c, float).reshape(-1, 2), np.array(r, float)),
            source="usvlink fleet", vessels=[m.id for m in self.members],
            own_vessels=[v.id for v in self.own], waypoints=[g.tolist() for g in self.mission.goals],
            origin=[self.frame.origin_lat_e7 * 1e-7, self.frame.origin_lon_e7 * 1e-7],
            control_rate_hz=self.cfg.control_rate_hz, speedup=self.speedup, fleet=self.cfg.fleet,
            margin_m=self.cfg.safety.margin_m if self.cfg.planner == "safe" else 0.0)
        self.recorder.open_log(header)

    def _record(self, now: float, goal, obstacles, result, commands: dict, formation=None, step_ms=None,
                final: bool = False, planned: Optional[list] = None, overrun: bool = False) -> None:
        self.recorder.step(i=self.tick_i, t_s=self.vs(now), members=self.members, mission=self.mission, goal=goal,
                           obstacles=obstacles, result=result, commands=commands,
                           modes={v.id: v.link.mode_name for v in self.own}, wall_unix=time.time(),
                           trigger=self._trigger, latency_ms=self._tick_latency_ms, step_ms=step_ms, final=final,
                           formation=formation, planned=planned, overrun=overrun)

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
            "goal_index": self.mission.goal_index, "control_rate_hz": self.tick_rate.rate_now_hz,
            "control_rate_low": self.tick_rate.low, "late_ticks": self.tick_rate.late,
            "planner_overruns": self.recorder.summary.planner_overruns,
            "vessels": {v.id: {"phase": v.rules.phase, "fresh": v.link.is_fresh(now), "mode": v.link.mode_name,
                               "foreign": v.link.counters.foreign_messages + v.link.counters.foreign_datagrams}
                        for v in self.own}})
        if self.recorder.quiet:
            return
        if phase == "starting" and self.recorder.log is None:
            self.recorder.progress(f"waiting for vessels: {self.startup_report(now)}")
        else:
            self.recorder.progress(progress_line(
                t_s=self.vs(now), phase=phase, steering=sum(1 for v in self.own if v.member.was_row),
                own=len(self.own), leader_to_goal_m=dist, goal_number=self.mission.goal_index + 1,
                ticks=self.recorder.summary.ticks))

    # ------------------------------------------------------------ main loop

    def request_stop(self, reason: str) -> None:
        if self.stop_reason is None:
            self.stop_reason = reason
        self.links.wake()

    def _start(self, now: float, snap) -> None:
        """Every vessel active and the frame known: formation control starts."""
        for v in self.own:  # the autopilot's own word on the boat, where it differs from the config's
            params = v.link.autopilot_params
            peer = getattr(v.link.transport, "peer", None)  # a udpin link: the endpoint it locked onto
            where = v.link.vessel.link + (f" from {peer[0]}:{peer[1]}" if isinstance(peer, tuple) else "")
            self.event(now, f"autopilot: sysid {v.link.sysid}, firmware {v.link.firmware or 'not told'}, "
                            f"on {where}; {autopilot.summary(params)}", v.id)
            for text in autopilot.disagreements(self.cfg, params):
                self.event(now, f"autopilot and config disagree: {text}", v.id)
        self.event(now, "all vessels ready: formation control starts")
        self.watchdog = StepWatchdog(self.cfg.planner_budget_periods * self.period_vs / self.speedup,
                                     self.period_vs / self.speedup, self._hold_steered)
        self.picture.observe(now, snap)  # one planner step thrown away: the first real tick would otherwise
        warm_up(self.setup, self.mission, self.memory, self.members,  # pay for imports, cold caches (20 ms)
                self.picture.external_obstacles(now, snap))
        self._freeze_heap()
        self._open_log()
        # the first tick waits for telemetry newer than all that (tens of ms): steering on
        # positions that sat unread meanwhile would start the run late and stale
        t = time.monotonic()
        self.trigger.start(t, self._steered_now(t))

    def run(self) -> int:
        started_wall = time.monotonic()
        exposed = unsigned_exposed_links(self.cfg, self.own)
        if exposed:
            self.event(started_wall, f"warning: unsigned MAVLink on links beyond this computer ({', '.join(exposed)}): "
                                     f"anyone on that network can command these boats (mavlink.signing_key_file; "
                                     f"`usvlink keygen FILE` writes a key)")
        ready = False
        snap = None
        while self.stop_reason is None:
            now = time.monotonic()
            if self.bus is not None and not ready:
                snap = self._bus_poll(now)
            for v in self.own:
                if now >= v.next_poll:  # heartbeat, retries: only when due (cheap loop turns)
                    self.links.poll(v, now)
                    if v.rules.intervals_requested and v.rules.phase != "hands-off":  # never commanded again
                        self._watch_stream(v, now)
                if not ready or v.rules.phase in STARTING_PHASES:
                    self._carry_out(v, v.rules.startup(observe(v, now)), now)
            if not ready:
                self._publish_picture(now)
                self.picture.ensure_frame(now, snap)
                phases = [v.rules.phase for v in self.own]
                if all(p == "hands-off" for p in phases):  # found in someone else's hands
                    self.event(now, f"no vessel to drive: {self.startup_report(now)}")
                    self.exit_status = 1
                    self.stop_reason = "every vessel hands-off"
                    break
                if all(p in ("active", "hands-off") for p in phases) and self.frame is not None:
                    ready = True
                    self._start(now, snap)
                elif now - started_wall > self.cfg.startup.wait_timeout_s:
                    self.event(now, f"start-up timed out after {self.cfg.startup.wait_timeout_s:g} s: "
                                    f"{self.startup_report(now)}", reason="start-up timeout")
                    self.exit_status = 1
                    self.stop_reason = "start-up timeout"
                    break
            else:
                kind = self.trigger.due(now)
                if kind is not None:
                    self.trigger.start(now, self._steered_now(now))
                    if self.bus is not None:  # obstacles and peers as of now: they reach this very tick
                        snap = self._bus_poll(now)
                    self.tick(now, snap, kind)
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
                until = self.trigger.wake_by(until)
            self.links.wait(until, self._on_read)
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
        if self.watchdog is not None:
            self.watchdog.close()
        now = time.monotonic()
        for (vessel, text) in list(self._repeats.held()):  # the last word on each repeated event, said once
            self.recorder.event(self.vs(now), f"{text} (said {self._repeats.end((vessel, text))} more times)", vessel)
        for reason, held in self._drops.held().items():
            self.recorder.event(self.vs(now), f"bus: {held} more samples dropped as {reason}", None)
        to_hold = [v for v in self.own if v.rules.stopping()]
        self.mission.phase = "stopping"
        if to_hold:
            self.event(now, f"stopping ({self.stop_reason}): HOLD to {', '.join(v.id for v in to_hold)}",
                       reason=self.stop_reason)
        unconfirmed = self.links.hold(to_hold, HOLD, now + STOP_DEADLINE_S, self._on_read)
        for vid in unconfirmed:
            self.event(time.monotonic(), "HOLD not confirmed before the deadline", vid)
        if self.recorder.log is not None:
            # the last line keeps the obstacles as they were (the figures draw the scene of the last step)
            self._record(time.monotonic(), self.mission.goal, self.recorder.recorded_obstacles, None, {}, final=True)
            self.recorder.close_log({"wall_time_s": round(time.monotonic() - self.t0, 3),
                                     "stop_reason": self.stop_reason, "at_goal": self.mission.at_final_goal})
        self.write_summary()
        self.links.close()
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
    if cfg.zenoh.enabled and cfg.zenoh.tls is not None and len(own) != 1:
        raise ConfigError("--vessels", f"a secured bus (zenoh.tls) gives each process one vessel's certificate: "
                                       f"run one process per vessel (--vessels {own[0]}), not {', '.join(own)}")
    speedup = float(getattr(args, "speedup", 1.0) or 1.0)
    if speedup <= 0 or not math.isfinite(speedup):
        raise ConfigError("--speedup", "must be > 0")
    asked = Path(args.out) if getattr(args, "out", None) else Path("runs") / time.strftime("fleet-%Y%m%d-%H%M%S")
    out = fresh_run_dir(asked)  # a restart onto the same --out never overwrites the run before it
    if out != asked and not getattr(args, "quiet", False):
        log.info(f"{asked} holds an earlier run; this run's folder is {out}")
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
            from usvlink.bus.access import access_for

            svc.bus = FleetBus(cfg.zenoh, cfg.fleet, own_ids=own, listen=getattr(args, "zenoh_listen", None),
                               connect=getattr(args, "zenoh_connect", None),
                               max_obstacle_radius_m=cfg.bus.max_obstacle_radius_m,
                               access=access_for(cfg, own[0]))
            svc.bus.view.judge = lambda o: bus_bridge.judge_obstacle(o, svc.frame, svc.members, svc.mission,
                                                                     cfg.boat)
            svc.bus.open()
        rc = svc.run()
    except BaseException as e:  # a fatal error still puts every commanded vessel in HOLD
        svc.stop_reason = svc.stop_reason or f"fatal error: {type(e).__name__}: {e}"
        rc = 1
        if isinstance(e, ConfigError):
            svc.shutdown()
            raise
        log.critical("fatal error: every commanded vessel to HOLD", exc_info=True, extra={"reason": svc.stop_reason})
    else:
        svc.stop_reason = svc.stop_reason or "done"
    try:
        svc.shutdown()
    except Exception:  # closing must not mask the exit status
        log.error("shutdown failed", exc_info=True)
        rc = rc or 1
    log.info(f"stopped ({svc.stop_reason}); run folder {out}", extra={"reason": svc.stop_reason})
    return rc
