"""The emulator process: every boat in one event loop on one sim clock.

Sim time advances by speed-up x the wall time of each loop iteration, but by
at most MAX_SIM_STEP_S per iteration: like SITL's --speedup, the factor is a
ceiling, and a loop that wakes late (a busy host) slows the sim clock instead
of skipping telemetry or stretching timeouts. The slip is counted. Every
boat's timeouts, telemetry rates and time_boot_ms run on this clock; the
speed-up can change at runtime. Each boat sends its telemetry on the ticks of
its own main loop (sim/streams.py), out of phase with the others: an iteration
wakes for the next boat due and runs only the boats due (or sent datagrams),
and every boat at a contact check. The config's obstacles
are ground truth: hull contacts with obstacles and between boats are checked
at ``contact_check_hz`` sim, logged as they start, and summarised at exit.

Runtime control (tests use the Python API, scripts the control port):
- ``Emulator.inject(fault_mapping)``, ``status()``, ``set_speedup(x)``, ``stop()``;
- ``--control-port P``: JSON requests in UDP datagrams to 127.0.0.1:P, one JSON
  reply to the sender: {"cmd": "status"}, {"cmd": "fault", "fault": {...}},
  {"cmd": "speedup", "value": 20}, {"cmd": "stop"}.
"""
from __future__ import annotations

import heapq
import json
import logging
import math
import random
import selectors
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usvlink import logs
from usvlink.config import BoatConfig, ConfigError, EmulatorConfig, fixed_output_address
from usvlink.geo import LocalFrame
from usvlink.hull import hull_circumradius, rect_circle_clearance, rect_rect_clearance
from usvlink.mavlink.wire import LinkAddress

from usvlink_sim.faults import FaultSchedule
from usvlink_sim.mavlink_io import BoatLink
from usvlink_sim.vehicle import Boat, BoatSetup

log = logging.getLogger("usvlink.emulate")

SUMMARY_NAME = "emulator-summary.json"
CONTACTS_NAME = "contacts.jsonl"
SUMMARY_SCHEMA = "usvlink-emulator-summary/1"
MAX_WAIT_WALL_S = 0.02
MAX_SIM_STEP_S = 0.09  # how late (sim s) an iteration may wake before the clock slips: under a 10 Hz period,
#                        so a 10 Hz stream is never skipped (faster streams may be, at high speed-ups)
NEAR_M = 2.0        # pairs whose centre-distance bound is below this get exact clearances every check
FULL_CHECK_S = 1.0  # and every pair once per sim second, for the minimum clearances
MAX_REPLY_BYTES = 65507  # one UDP datagram on 127.0.0.1
STATUS_EVERY_S = 10.0    # wall seconds between status lines in a log file (on a terminal: every second, in place)


def _reply_datagram(reply: dict) -> bytes:
    """A control reply as one datagram: compact JSON; a status of many boats that still does not fit
    drops the per-boat link counters (and says so) rather than not answering at all."""
    data = json.dumps(reply, separators=(",", ":")).encode()
    if len(data) > MAX_REPLY_BYTES and isinstance(reply.get("boats"), list):
        slim = dict(reply, boats=[{k: v for k, v in b.items() if k != "link"} for b in reply["boats"]],
                    link_counters_dropped=True)
        data = json.dumps(slim, separators=(",", ":")).encode()
    return data


@dataclass(frozen=True)
class ObstacleTruth:
    x_m: float
    y_m: float
    radius_m: float


@dataclass(frozen=True)
class ServedBoat:
    setup: BoatSetup
    serve: LinkAddress
    source: tuple[str, int] | None = None  # udpout: the address to send from (a vessel's autopilot_address)


class Emulator:
    def __init__(self, boats: list[ServedBoat], frame: LocalFrame, emu: EmulatorConfig | None = None,
                 hull: BoatConfig | None = None, obstacles: list[ObstacleTruth] = (),
                 key: bytes | None = None, out_dir: str | Path | None = None, control_port: int | None = None,
                 duration_s: float | None = None, quiet: bool = True):
        self.emu = emu or EmulatorConfig()
        self.hull = hull or BoatConfig()
        self.frame = frame
        self.obstacles = list(obstacles)
        self._obstacle_centres = np.array([[o.x_m, o.y_m] for o in self.obstacles]) if self.obstacles else None
        self._obstacle_radii = np.array([o.radius_m for o in self.obstacles]) if self.obstacles else None
        self.out_dir = Path(out_dir) if out_dir else None
        self.duration_s = duration_s
        self.quiet = quiet
        self.speedup = self.emu.speedup
        self.schedule = FaultSchedule(self.emu.faults, [b.setup.vessel_id for b in boats])
        outputs = [(a.host, a.port) for a in map(fixed_output_address, self.emu.outputs)]  # validated by the config
        self.boats: list[Boat] = []
        self.links: list[BoatLink] = []
        rng = random.Random(self.emu.seed)
        try:
            for i, sb in enumerate(boats):
                boat = Boat(sb.setup, frame, self.emu, seed=rng.randrange(1 << 30))
                link = BoatLink(boat, sb.serve, outputs, key=key if self.emu.signing else None,
                                rng=random.Random(rng.randrange(1 << 30)), source=sb.source)
                self.boats.append(boat)
                self.links.append(link)
        except OSError as e:
            for link in self.links:
                link.close()
            i = len(self.links)
            raise ConfigError(f"vessels[{i}].link",
                              f"cannot serve {boats[i].setup.vessel_id} on {boats[i].serve}: {e.strerror}") from None
        self.by_id = {b.vessel_id: b for b in self.boats}
        self.sel = selectors.DefaultSelector()
        for link in self.links:
            for s in link.sockets():
                self.sel.register(s, selectors.EVENT_READ, link)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self.sel.register(self._wake_r, selectors.EVENT_READ, "wake")
        self.control = None
        if control_port is not None:
            self.control = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                self.control.bind(("127.0.0.1", control_port))
            except OSError as e:
                raise ConfigError("--control-port", f"cannot bind 127.0.0.1:{control_port}: {e.strerror}") from None
            self.control.setblocking(False)
            self.sel.register(self.control, selectors.EVENT_READ, "control")
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sim = 0.0
        self._last_wall = time.monotonic()
        self._wall_start = self._last_wall
        self.clock_slip_s = 0.0  # sim time not run because the loop woke late
        self.now = 0.0
        self._next_contact = 0.0
        self._next_full_check = 0.0
        # contacts
        n = len(self.boats)
        self.min_obstacle_clearance = [math.inf] * n
        self.min_boat_clearance = [math.inf] * n
        self.contacts: list[dict] = []
        self._open_contacts: dict[tuple, dict] = {}
        self._contacts_file = None
        self.control_errors = 0
        self.internal_errors = 0
        self.loop_iterations = 0
        # which boats an iteration runs: those due (a loop tick with telemetry, a delayed packet), those
        # that got datagrams, and all of them at contact checks; so one boat's tick wakes no other
        self._index = {id(link): i for i, link in enumerate(self.links)}
        self._wake_at: list[float | None] = [None] * n  # each boat's queued wake-up (None: none queued)
        self._wakeups: list[tuple[float, int]] = []     # heap of (sim time, boat); stale entries skipped
        self._touched: set[int] = set()
        self._due_all = True

    # ------------------------------------------------------------ clock and control

    def sim_time(self) -> float:
        """The sim time now (read-only: the loop owns the clock)."""
        return self._sim + (time.monotonic() - self._last_wall) * self.speedup

    def _advance_clock(self, planned_s: float = 0.0) -> float:
        """Advance by speed-up x wall time, but by no more than the planned sleep plus MAX_SIM_STEP_S."""
        wall = time.monotonic()
        dt = (wall - self._last_wall) * self.speedup
        self._last_wall = wall
        limit = max(planned_s, 0.0) + MAX_SIM_STEP_S
        if dt > limit:
            self.clock_slip_s += dt - limit
            dt = limit
        self._sim += dt
        return self._sim

    def set_speedup(self, speedup: float) -> None:
        if not (speedup > 0 and math.isfinite(speedup)):
            raise ValueError("speed-up must be > 0")
        with self.lock:
            self._advance_clock()
            self.speedup = float(speedup)
        self._wake()

    def inject(self, fault: dict) -> dict:
        """Add a fault now (or at its at_s). Raises ConfigError for a bad mapping."""
        with self.lock:
            f = self.schedule.inject(fault, self.sim_time())
            self._due_all = True
        self._wake()
        return {"kind": f.cfg.kind, "start_s": f.start_s, "end_s": None if math.isinf(f.end_s) else f.end_s,
                "vessels": sorted(f.vessels)}

    def boat(self, vessel_id: str) -> Boat:
        return self.by_id[vessel_id]

    def link(self, vessel_id: str) -> BoatLink:
        return self.links[self.boats.index(self.by_id[vessel_id])]

    def status(self) -> dict:
        with self.lock:
            return {"sim_time_s": round(self.now, 3), "speedup": self.speedup,
                    "clock_slip_s": round(self.clock_slip_s, 3),
                    "contacts": len(self.contacts),
                    "boats": [dict(b.status(), endpoint=l.describe(), link=dict(l.stats), signing=l.signing)
                              for b, l in zip(self.boats, self.links)]}

    def _wake(self) -> None:
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    # ------------------------------------------------------------ running

    def start(self) -> "Emulator":
        """Run in a background thread (tests); the sockets are already bound."""
        self._thread = threading.Thread(target=self.run, name="usvlink-emulate", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def run(self) -> dict:
        """The event loop; returns the summary (also written to --out) when stopped."""
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._contacts_file = open(self.out_dir / CONTACTS_NAME, "w")
        last_status = 0.0
        status_every_s = 1.0 if logs.progress_in_place() else STATUS_EVERY_S  # a log file: now and then
        try:
            while not self._stop.is_set():
                timeout, wake = self._wait_s()
                if 0.0 < timeout < 0.001:  # epoll rounds up to a whole ms: sleep the rest, then look
                    time.sleep(timeout)
                    timeout = 0.0
                events = self.sel.select(timeout)
                with self.lock:
                    now = self.now = self._advance_clock(wake - self._sim)
                    for key, _ in events:
                        self._dispatch(key, now)
                    self._tick(now)
                    self.loop_iterations += 1
                if self.duration_s is not None and now >= self.duration_s:
                    break
                wall = time.monotonic()
                if not self.quiet and wall - last_status >= status_every_s:
                    last_status = wall
                    self._status_line()
        finally:
            summary = self.finish()
        return summary

    def _wait_s(self) -> tuple[float, float]:
        """(wall seconds to sleep, sim time to wake at): the next time a boat has something to send, a
        contact check or a delayed packet is due. The run loop sleeps one under a millisecond
        without the selector (which rounds it up to one), so high speed-ups do not lose time to
        rounding, nor does it spin to the next boat's tick."""
        wake = self._sim if (self._due_all or self._touched) else self._next_contact
        h = self._wakeups
        while h and h[0][0] != self._wake_at[h[0][1]]:
            heapq.heappop(h)
        if h and h[0][0] < wake:
            wake = h[0][0]
        wake = min(wake, self._sim + MAX_WAIT_WALL_S * self.speedup)
        now = self._sim + (time.monotonic() - self._last_wall) * self.speedup  # work since the clock moved
        wait = (wake - now) / self.speedup
        return max(wait, 0.0), wake

    def _dispatch(self, key, now: float) -> None:
        data = key.data
        if data == "wake":
            try:
                while self._wake_r.recv(4096):
                    pass
            except (BlockingIOError, InterruptedError):
                pass
            return
        if data == "control":
            self._control_request()
            return
        link: BoatLink = data
        try:
            link.boat.faults = self.schedule.active(link.boat.vessel_id, now)
            link.boat.advance(now)  # the boat handles a message at the time it arrives
            for s in link.on_readable(key.fileobj, now):
                self.sel.register(s, selectors.EVENT_READ, link)
        except Exception:
            self._internal_error(link.boat)
        self._touched.add(self._index[id(link)])

    def _internal_error(self, boat: Boat) -> None:
        """A bug must not take the other boats down: count it, log the first tracebacks."""
        self.internal_errors += 1
        if self.internal_errors <= 3:
            log.error(f"internal error in {boat.vessel_id}", exc_info=True, extra={"vessel": boat.vessel_id})

    def _due_boats(self, now: float) -> list[int]:
        full = now >= self._next_contact or self._due_all  # contact checks need every boat's position
        self._due_all = False
        if full:
            self._touched.clear()
            return list(range(len(self.boats)))
        due, self._touched = self._touched, set()
        h = self._wakeups
        while h and h[0][0] <= now + 1e-9:
            t, i = heapq.heappop(h)
            if t == self._wake_at[i]:
                self._wake_at[i] = None
                due.add(i)
        return sorted(due)

    def _reschedule(self, i: int) -> None:
        w = self.boats[i].next_wakeup()
        d = self.links[i].next_delayed()
        if d is not None and d < w:
            w = d
        if w != self._wake_at[i]:
            self._wake_at[i] = w
            heapq.heappush(self._wakeups, (w, i))

    def _tick(self, now: float) -> None:
        wall = time.monotonic()
        streams_changed = False
        for i in self._due_boats(now):
            b, link = self.boats[i], self.links[i]
            streams_changed |= link.serve.kind != "udp"  # only TCP links open and close sockets
            try:
                b.faults = self.schedule.active(b.vessel_id, now)
                for mode in self.schedule.due_takeovers(b.vessel_id, now):
                    b.advance(now)
                    b.takeover(mode)
                link.release_delayed(now)
                b.advance(now)
                link.flush(now)
                for s in link.maintain(wall):
                    self.sel.register(s, selectors.EVENT_READ, link)
            except Exception:
                self._internal_error(b)
            self._reschedule(i)
        if streams_changed:
            self._prune_selector()
        if now >= self._next_contact:
            self._check_contacts(now)
            self._next_contact = now + 1.0 / self.emu.contact_check_hz

    def _prune_selector(self) -> None:
        live = {s for link in self.links for s in link.sockets()}
        for key in list(self.sel.get_map().values()):
            if isinstance(key.data, BoatLink) and key.fileobj not in live:
                try:
                    self.sel.unregister(key.fileobj)
                except (KeyError, ValueError):
                    pass

    # ------------------------------------------------------------ contacts

    def _check_contacts(self, now: float) -> None:
        """Contacts: exact hull clearances (usvlink.hull) for the pairs a cheap centre-distance bound
        cannot rule out (< NEAR_M). Minimum clearances: exact for those at every check, and for
        every pair once per sim second (FULL_CHECK_S), so far pairs cost nothing most of the time."""
        n = len(self.boats)
        if n == 0:
            return
        pos = np.array([[b.hull.x_m, b.hull.y_m] for b in self.boats])
        head = np.array([b.hull.heading_rad for b in self.boats])
        L, W = self.hull.length_m, self.hull.width_m
        R = hull_circumradius(L, W)
        full = now >= self._next_full_check
        if full:
            self._next_full_check = now + FULL_CHECK_S
        current: dict[tuple, float] = {}
        limit = np.inf if full else NEAR_M
        if self._obstacle_centres is not None:
            bound = np.linalg.norm(pos[:, None, :] - self._obstacle_centres[None], axis=-1) \
                - self._obstacle_radii[None] - R
            gap = np.full_like(bound, np.inf)  # exact clearances only; +inf where not computed
            ii, jj = np.nonzero(bound < limit)
            if len(ii):
                gap[ii, jj] = rect_circle_clearance(pos[ii], head[ii], L, W, self._obstacle_centres[jj],
                                                    self._obstacle_radii[jj])
            self._track_min(self.min_obstacle_clearance, gap.min(axis=1))
            for i, j in zip(*np.nonzero(gap < 0)):
                current[(int(i), "obstacle", int(j))] = float(gap[i, j])
        if n > 1:
            bound = np.linalg.norm(pos[:, None, :] - pos[None], axis=-1) - 2 * R
            gap = np.full_like(bound, np.inf)
            ii, jj = np.nonzero(np.triu(bound < limit, 1))
            if len(ii):
                g = rect_rect_clearance(pos[ii], head[ii], pos[jj], head[jj], L, W)
                gap[ii, jj] = g
                gap[jj, ii] = g
            self._track_min(self.min_boat_clearance, gap.min(axis=1))
            for i, j, g in zip(ii, jj, gap[ii, jj]):
                if g < 0:
                    current[(int(i), "boat", int(j))] = float(g)
        for key, g in current.items():
            ev = self._open_contacts.get(key)
            if ev is None:
                i, kind, j = key
                other = f"obstacles[{j}]" if kind == "obstacle" else self.boats[j].vessel_id
                ev = {"t_s": round(now, 3), "boat": self.boats[i].vessel_id, "kind": kind, "with": other,
                      "min_clearance_m": g, "end_t_s": None,
                      "x_m": round(self.boats[i].hull.x_m, 3), "y_m": round(self.boats[i].hull.y_m, 3)}
                self._open_contacts[key] = ev
                self.contacts.append(ev)
                self._log_contact(ev)
            else:
                ev["min_clearance_m"] = min(ev["min_clearance_m"], g)
        for key in list(self._open_contacts):
            if key not in current:
                self._open_contacts.pop(key)["end_t_s"] = round(now, 3)

    @staticmethod
    def _track_min(store: list[float], mins: np.ndarray) -> None:
        for i, m in enumerate(mins):
            if m < store[i]:
                store[i] = float(m)

    def _log_contact(self, ev: dict) -> None:
        if self._contacts_file is not None:
            self._contacts_file.write(json.dumps(ev) + "\n")
            self._contacts_file.flush()
        log.warning(f"CONTACT t={ev['t_s']:.1f}s {ev['boat']} with {ev['with']} (clearance {ev['min_clearance_m']:.2f} m)",
                    extra={"kind": "contact", "t_s": ev["t_s"], "vessel": ev["boat"], "with": ev["with"],
                           "clearance_m": ev["min_clearance_m"]})

    # ------------------------------------------------------------ control port

    def _control_request(self) -> None:
        while True:
            try:
                data, addr = self.control.recvfrom(65535)
            except (BlockingIOError, InterruptedError, OSError):
                return
            try:
                req = json.loads(data.decode())
                if not isinstance(req, dict):
                    raise ValueError("a request is a JSON object")
                reply = self._control(req)
            except (ValueError, ConfigError, UnicodeDecodeError) as e:
                self.control_errors += 1
                reply = {"ok": False, "error": str(e)}
            try:
                self.control.sendto(_reply_datagram(reply), addr)
            except OSError:
                pass

    def _control(self, req: dict) -> dict:
        cmd = req.get("cmd")
        if cmd == "status":
            return {"ok": True, **self.status()}
        if cmd == "fault":
            return {"ok": True, "fault": self.inject(req.get("fault"))}
        if cmd == "speedup":
            v = req.get("value")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError("speedup value must be a number")
            self.set_speedup(float(v))
            return {"ok": True, "speedup": self.speedup}
        if cmd == "stop":
            self._stop.set()
            return {"ok": True}
        raise ValueError(f"unknown cmd {cmd!r} (status, fault, speedup, stop)")

    # ------------------------------------------------------------ end

    def _status_line(self) -> None:
        b0 = self.boats[0] if self.boats else None
        lead = ""
        if b0 is not None:
            s = b0.status()
            lead = f" | {s['id']} {s['mode']}{' armed' if s['armed'] else ''} {s['speed_mps']:.1f} m/s"
        log.info(f"sim {self.now:8.1f} s (x{self.speedup:g}) | {len(self.boats)} boats{lead} | contacts {len(self.contacts)}",
                 extra=logs.progress_extra(t_s=round(self.now, 3)))

    def summary(self) -> dict:
        def num(v: float):
            return None if math.isinf(v) else round(v, 4)

        boats = []
        for i, (b, link) in enumerate(zip(self.boats, self.links)):
            mine = [c for c in self.contacts if c["boat"] == b.vessel_id or c["with"] == b.vessel_id]
            boats.append({
                "id": b.vessel_id, "sysid": b.sysid, "endpoint": link.describe(),
                "final": b.status(),
                "distance_m": round(b.distance_m, 3),
                "min_obstacle_clearance_m": num(self.min_obstacle_clearance[i]),
                "min_boat_clearance_m": num(self.min_boat_clearance[i]),
                "obstacle_contacts": sum(1 for c in mine if c["kind"] == "obstacle"),
                "boat_contacts": sum(1 for c in mine if c["kind"] == "boat"),
                "link": dict(link.stats), "signing": link.signing,
            })
        return {
            "schema": SUMMARY_SCHEMA,
            "sim_time_s": round(self.now, 3),
            "wall_time_s": round(time.monotonic() - self._wall_start, 3),
            "clock_slip_s": round(self.clock_slip_s, 3),
            "speedup": self.speedup,
            "hull": {"length_m": self.hull.length_m, "width_m": self.hull.width_m},
            "obstacles": [{"x_m": o.x_m, "y_m": o.y_m, "radius_m": o.radius_m} for o in self.obstacles],
            "contacts_total": len(self.contacts),
            "contacts": self.contacts,
            "internal_errors": self.internal_errors,
            "faults": self.schedule.describe(),
            "boats": boats,
        }

    def finish(self) -> dict:
        """Close every socket and write the summary (idempotent)."""
        with self.lock:
            if getattr(self, "_finished", None) is not None:
                return self._finished
            s = self.summary()
            for link in self.links:
                link.close()
            if self.control is not None:
                self.control.close()
            try:
                self.sel.close()
            except Exception:
                pass
            self._wake_r.close()
            self._wake_w.close()
            if self._contacts_file is not None:
                self._contacts_file.close()
            if self.out_dir is not None:
                tmp = self.out_dir / (SUMMARY_NAME + ".tmp")
                tmp.write_text(json.dumps(s, indent=2) + "\n")
                tmp.replace(self.out_dir / SUMMARY_NAME)
            if not self.quiet:
                logs.end_status()
                log.info(f"stopped at sim {self.now:.1f} s, {len(self.contacts)} contacts"
                         + (f"; summary in {self.out_dir / SUMMARY_NAME}" if self.out_dir else ""))
            self._finished = s
            return s
