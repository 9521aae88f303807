"""What a `usvlink fleet` run leaves and says: events, the run log, the summary, the status file
and the progress line. Given records, it writes them; it knows nothing of the rules.

The run log is usvlink.record's format; the service's step lines add ``goal_index``,
``phase``, ``commands`` ({vessel: [kind, ...]}, rounded), ``status`` ({vessel: "row" or
why it is an obstacle}), ``modes``, ``phases`` and ``vessel_t_s`` (each own vessel's
rules phase and clock at the tick: with the positions, headings, speeds and obstacles,
what the tick was computed from, see usvlink/tick.py), ``wall_unix``, ``trigger``,
``latency_ms``, ``step_ms``, ``events``, ``overrun`` (true: the planner step overran its budget, the
commands were not sent, the boats were held meanwhile) and, where a vessel is lost or uncertain, ``reach`` ({vessel:
[[x, y, radius], ...]}: the circles where it may be, usvlink/reach.py).
"""
from __future__ import annotations

import json
import logging
import os
import resource
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

from usvlink import logs
from usvlink.planner.model import Obstacles
from usvlink.record import LOG_NAME, RunLogWriter, make_step, obstacles_rows
from usvlink.tick import member_slots

log = logging.getLogger("usvlink.fleet")

COMMAND_DIGITS = {"velocity": 4, "heading": 4, "position": 3}  # as the run log records each kind


@dataclass
class Summary:
    ticks: int = 0
    latencies_ms: list = field(default_factory=list)  # trigger datagram arrival -> last command sent
    ages_ms: list = field(default_factory=list)       # every commanded vessel's telemetry age at command time
    step_ms: list = field(default_factory=list)      # planning and sending the commands, per tick
    planner_ms: list = field(default_factory=list)   # the planner step alone
    deadline_ticks: int = 0  # ticks not caused by fresh telemetry (a late or silent vessel)
    tick_intervals_ms: list = field(default_factory=list)  # between tick starts, vessel ms
    late_ticks: int = 0  # intervals beyond the tick trigger's deadline (usvlink/tick_rate.py)
    planner_overruns: int = 0  # ticks whose planner step overran its budget (boats held, commands not sent)
    gc_ms: list = field(default_factory=list)  # garbage-collector pauses during formation control
    events: list = field(default_factory=list)


def logged_command(cmd: tuple) -> list:
    """A command as the run log records it: [kind, numbers rounded...] or [kind, name]."""
    digits = COMMAND_DIGITS.get(cmd[0])
    if digits is None:
        return list(cmd)
    return [cmd[0]] + [round(x, digits) for x in cmd[1:]]


def _pct(xs, q):
    return round(float(np.percentile(xs, q)), 3) if xs else None


class Recorder:
    def __init__(self, out_dir: Path, *, quiet: bool = False, status_file: Optional[str] = None):
        self.out = out_dir
        self.quiet = quiet or not log.isEnabledFor(logging.INFO)  # no progress line to make
        self.status_file = status_file
        self.summary = Summary()
        self.log: Optional[RunLogWriter] = None
        self._pending_events: list = []
        self._recorded_obstacles: Optional[Obstacles] = None  # the last obstacles the run log was given
        self.out.mkdir(parents=True, exist_ok=True)
        (self.out / "tlogs").mkdir(exist_ok=True)

    def tlog_path(self, vessel_id: str) -> Path:
        return self.out / "tlogs" / f"{vessel_id}.tlog"

    # ------------------------------------------------------------ events

    def event(self, t_s: float, text: str, vessel: str | None = None, **extra) -> None:
        e = {"t_s": round(t_s, 3), "event": text, **({"vessel": vessel} if vessel else {}), **extra}
        self.summary.events.append(e)
        self._pending_events.append(e)
        log.info(text, extra={"kind": "event", "t_s": e["t_s"], "vessel": vessel,
                              **{k: v for k, v in extra.items() if k in logs.FIELDS}})

    # ------------------------------------------------------------ the run log

    def open_log(self, header: dict) -> None:
        self.log = RunLogWriter(self.out / LOG_NAME, header)

    @property
    def recorded_obstacles(self) -> Obstacles:
        return Obstacles.empty() if self._recorded_obstacles is None else self._recorded_obstacles

    def step(self, *, i: int, t_s: float, members: list, mission, goal, obstacles: Obstacles, result, commands: dict,
             modes: dict, wall_unix: float, trigger: str, latency_ms, step_ms, final: bool = False,
             formation: Optional[tuple] = None, planned: Optional[list] = None, overrun: bool = False) -> None:
        """One step line; ``final``: the shutdown's (no vessel steered or lost any more); ``planned``: the
        members the planner's ``result`` has rows for, in order; ``overrun``: its planner step overran its
        budget, so its commands were not sent (the boats were held)."""
        if self.log is None:
            return
        n = len(members)
        nan2 = np.full((n, 2), np.nan)
        positions, slots = nan2.copy(), nan2.copy()
        headings, speeds = np.full(n, np.nan), np.full(n, np.nan)
        forces = {k: nan2.copy() for k in ("attraction", "repulsion", "total")}
        reference = ["none"] * n
        repelled = [False] * n
        in_slot = [False] * n
        at_goal = mission.at_final_goal
        for m in members:
            if m.xy is not None:
                positions[m.index] = m.xy
                headings[m.index] = m.heading
                speeds[m.index] = m.speed
        leader_at_goal = at_goal
        rows = planned if planned is not None else [m for m in members if m.status == "row"]
        if result is not None:
            for k, m in enumerate(rows):
                for name in forces:
                    forces[name][m.index] = result.forces[name][k]
                reference[m.index] = str(result.reference[k])
                repelled[m.index] = bool(result.repelled[k])
                in_slot[m.index] = bool(result.in_slot[k])
            leader_at_goal = leader_at_goal or bool(result.leader_at_goal)
        for m, xy in member_slots(members, rows, result, at_goal):
            slots[m.index] = xy
        # the log repeats the obstacle list only when it changes: compare the raw arrays, cheaply
        prev, self._recorded_obstacles = self._recorded_obstacles, obstacles
        changed = prev is None or not all(np.array_equal(a, b) for a, b in (
            (prev.centres, obstacles.centres), (prev.radii, obstacles.radii), (prev.velocities, obstacles.velocities)))
        rows_now = obstacles_rows(obstacles.centres, obstacles.radii, obstacles.velocities) if changed else None
        rec = make_step(
            i=i, t_s=t_s, positions=positions, headings=headings, speeds=speeds,
            slots=slots, forces=forces, reference=reference, repelled=repelled, in_slot=in_slot,
            leader_at_goal=leader_at_goal, stalled=bool(result.stalled) if result is not None else False,
            stall_reason=result.stall_reason if result is not None else None,
            obstacles=rows_now,
            goal=[round(float(goal[0]), 3), round(float(goal[1]), 3)], goal_index=mission.goal_index,
            phase=mission.phase, commands={k: logged_command(c) for k, c in commands.items()},
            status={m.id: ("unknown" if final else m.status) for m in members}, modes=modes,
            phases={m.id: m.phase for m in members if m.own},
            vessel_t_s={m.id: m.vessel_t_s for m in members if m.own},
            wall_unix=round(wall_unix, 4), trigger=trigger, latency_ms=latency_ms, step_ms=step_ms,
            events=self._pending_events)
        reach = {m.id: [list(c) for c in m.reach] for m in members if m.reach is not None and not final}
        if reach:  # the circles the tick put where lost or uncertain vessels may be
            rec["reach"] = reach
        if formation is not None:
            rec["formation"] = list(formation)
        if overrun:
            rec["overrun"] = True
        self._pending_events = []
        self.log.write(rec)

    def close_log(self, end: dict) -> None:
        if self.log is not None:
            self.log.close({**end, "events": self.summary.events})
            self.log = None

    # ------------------------------------------------------------ the summary, status and progress

    def write_summary(self, run: dict) -> dict:
        """summary.json: ``run`` (who, how long, the outcome, links, bus) with the timing figures."""
        ru = resource.getrusage(resource.RUSAGE_SELF)
        s = self.summary
        out = {
            "ticks": s.ticks, "deadline_ticks": s.deadline_ticks, "planner_overruns": s.planner_overruns,
            "cpu_s": round(ru.ru_utime + ru.ru_stime, 3),
            "latency_ms": {"p50": _pct(s.latencies_ms, 50), "p99": _pct(s.latencies_ms, 99),
                           "max": _pct(s.latencies_ms, 100), "n": len(s.latencies_ms)},
            "tick_interval_ms": {"p50": _pct(s.tick_intervals_ms, 50), "p90": _pct(s.tick_intervals_ms, 90),
                                 "p99": _pct(s.tick_intervals_ms, 99), "max": _pct(s.tick_intervals_ms, 100),
                                 "n": len(s.tick_intervals_ms), "late": s.late_ticks},
            "telemetry_age_ms": {"p50": _pct(s.ages_ms, 50), "p99": _pct(s.ages_ms, 99)},
            "step_ms": {"p50": _pct(s.step_ms, 50), "p99": _pct(s.step_ms, 99)},
            "planner_ms": {"p50": _pct(s.planner_ms, 50), "p99": _pct(s.planner_ms, 99)},
            "gc_pauses": {"n": len(s.gc_ms), "max_ms": _pct(s.gc_ms, 100)},
            **run, "events": s.events,
        }
        (self.out / "summary.json").write_text(json.dumps(out, indent=1))
        return out

    def status(self, payload: dict) -> None:
        """The health file for Docker's HEALTHCHECK (usvlink.health), when asked for."""
        from usvlink.health import ENV_VAR, write_status

        path = self.status_file or os.environ.get(ENV_VAR)
        if not path:
            return
        try:
            write_status(path, payload)
        except OSError:
            pass  # a full or read-only disk must not stop the boats being steered

    def progress(self, line: str, **fields) -> None:
        if not self.quiet:
            log.info(line, extra=logs.progress_extra(**fields))

    def end_progress(self) -> None:
        logs.end_status()


def progress_line(*, t_s: float, phase: str, steering: int, own: int, leader_to_goal_m: Optional[float],
                  goal_number: int, ticks: int) -> str:
    dist = "" if leader_to_goal_m is None else f"  leader {leader_to_goal_m:6.1f} m to goal {goal_number}"
    return f"t={t_s:7.1f} s  {phase:<11} steering {steering}/{own}{dist}  ticks {ticks}"
