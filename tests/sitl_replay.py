"""Replay a recorded ArduRover SITL trace (tests/data/sitl, benchmarks/sitl_traces.py) into the emulator.

The emulated boat (usvlink_sim.vehicle.Boat, the same model and weather, SITL's parameters from the trace)
starts where and as the SITL boat was when the trace began (position, heading, velocity), armed, in
GUIDED; it gets the trace's commands as the same SET_POSITION_TARGET_GLOBAL_INT messages at the same
boat times and is sampled when SITL reported. ``metrics()`` reduces a run (SITL's or the emulator's) to
the figures the tests compare (tests/test_emulator_sitl_traces.py; docs/emulator.md states the tolerances).

    python tests/sitl_replay.py     # every trace: SITL's figures, the emulator's, the differences
"""
from __future__ import annotations

import gzip
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from usvlink.config import EmulatorConfig  # noqa: E402
from usvlink.geo import LocalFrame, compass_to_enu_rad, wrap_pi  # noqa: E402
from usvlink.mavlink.link import TYPE_MASK_HEADING, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY  # noqa: E402
from usvlink.mavlink.wire import mavlink as M  # noqa: E402

from usvlink_sim.params import PARAMS  # noqa: E402
from usvlink_sim.vehicle import GUIDED, Boat, BoatSetup  # noqa: E402

DATA = REPO / "tests" / "data" / "sitl"
MODELS = {"motorboat": "rudder", "motorboat-skid": "skid"}
START_S = 1.0  # emulator boat time at which the trace's first moment is replayed
FRAME = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT


@dataclass
class Run:
    """A boat's response: samples (t from the trace's start, x east, y north, ve, vn, yaw ENU, yaw rate
    ENU) and STATUSTEXTs (t, text)."""

    t: list = field(default_factory=list)
    x: list = field(default_factory=list)
    y: list = field(default_factory=list)
    ve: list = field(default_factory=list)
    vn: list = field(default_factory=list)
    yaw: list = field(default_factory=list)
    rate: list = field(default_factory=list)
    texts: list = field(default_factory=list)

    def speed(self, i: int) -> float:
        return math.hypot(self.ve[i], self.vn[i])


@dataclass
class Trace:
    path: Path
    meta: dict
    rows: list
    t0: float
    frame: LocalFrame

    @property
    def name(self) -> str:
        return self.path.name.replace(".jsonl.gz", "")

    @property
    def model(self) -> str:
        return MODELS[self.meta["model"]]

    def commands(self) -> list[dict]:
        return [dict(r, t=r["t"] - self.t0) for r in self.rows if "cmd" in r]

    def sitl_run(self) -> Run:
        run = Run()
        yaw = rate = None
        for r in self.rows:
            if "att" in r:
                yaw, rate = compass_to_enu_rad(r["att"][2]), -r["att"][3]
            elif "gpi" in r and yaw is not None:
                lat, lon, vx, vy, _ = r["gpi"]
                x, y = self.frame.to_local(lat, lon)
                _append(run, r["t"] - self.t0, x, y, vy / 100.0, vx / 100.0, yaw, rate)
            elif "text" in r:
                run.texts.append((r["t"] - self.t0, r["text"]))
        return run


def _append(run: Run, t, x, y, ve, vn, yaw, rate) -> None:
    run.t.append(t)
    run.x.append(x)
    run.y.append(y)
    run.ve.append(ve)
    run.vn.append(vn)
    run.yaw.append(yaw)
    run.rate.append(rate)


def read_rows(path: Path) -> tuple[dict, list]:
    """(meta, rows) of a recorded file."""
    with gzip.open(path, "rt") as f:
        rows = [json.loads(line) for line in f]
    return rows[0]["meta"], rows[1:]


def load(path: Path) -> Trace:
    meta, rows = read_rows(path)
    first = next(r for r in rows if "gpi" in r)
    t0 = first["t"]
    return Trace(path, meta, rows, t0, LocalFrame(first["gpi"][0], first["gpi"][1]))


def traces(kind: str | None = None) -> list[Trace]:
    """Every recorded trace (not the start-up ones), optionally of one kind (step_turn_stop, ...)."""
    out = []
    for p in sorted(DATA.glob("*.jsonl.gz")):
        if p.name.endswith("_startup.jsonl.gz"):
            continue
        t = load(p)
        if kind is None or t.meta["trace"] == kind:
            out.append(t)
    return out


def emulator_config(trace: Trace, model: str | None = None) -> EmulatorConfig:
    """The trace's model (or ``model``: kinematic for comparison, in calm weather), SITL's parameters."""
    model = model or trace.model
    known = {s.name for s in PARAMS if not s.models or model in s.models}
    params = {k: v for k, v in trace.meta["params"].items() if k in known}
    weather = trace.meta["weather"] if model != "kinematic" else "calm"
    return EmulatorConfig(model=model, weather=weather, boot_delay_s=0.0, boot_spread_s=0.0,
                          gps_fix_delay_s=0.0, ekf_origin_delay_s=0.0, params=params)


def replay(trace: Trace, emu: EmulatorConfig | None = None) -> Run:
    """The emulator's response to the trace's commands, sampled at SITL's report times."""
    sitl = trace.sitl_run()
    emu = emu or emulator_config(trace)
    boat = Boat(BoatSetup("replay", 1, sitl.x[0], sitl.y[0], sitl.yaw[0]), trace.frame, emu)
    boat.advance(START_S - 0.5)
    assert boat.arm(force=False) and boat.set_mode(GUIDED), "the replay boat must arm and enter GUIDED"
    boat.advance(START_S)
    boat.hull.x_m, boat.hull.y_m, boat.hull.heading_rad = sitl.x[0], sitl.y[0], sitl.yaw[0]
    model = boat.model
    if hasattr(model, "ve"):  # the SITL-faithful hulls keep a velocity through the water
        model.ve, model.vn = sitl.ve[0], sitl.vn[0]
        h = sitl.yaw[0]
        boat.hull.speed_mps = model.ve * math.cos(h) + model.vn * math.sin(h)
    boat._start_loiter()  # GUIDED's hold, at where the boat now is
    boat.outbox.clear()
    cmds = trace.commands()
    run = Run()
    ci = 0
    for t in sitl.t:
        while ci < len(cmds) and cmds[ci]["t"] <= t:
            c = cmds[ci]
            boat.advance(START_S + max(c["t"], 0.0))
            boat.receive(_command_message(c), boat.t)
            ci += 1
        boat.advance(START_S + t)
        ve, vn = model.ground_velocity()
        _append(run, t, boat.hull.x_m, boat.hull.y_m, ve, vn, boat.hull.heading_rad, boat.hull.yaw_rate_rps)
        for m in boat.outbox:
            if m.get_type() == "STATUSTEXT":
                run.texts.append((t, m.text if isinstance(m.text, str) else m.text.decode()))
        boat.outbox.clear()
    return run


def _command_message(c: dict):
    if c["cmd"] == "velocity":
        m = M.MAVLink_set_position_target_global_int_message(0, 1, 1, FRAME, TYPE_MASK_VELOCITY, 0, 0, 0.0,
                                                             c["vn"], c["ve"], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    elif c["cmd"] == "heading":
        m = M.MAVLink_set_position_target_global_int_message(0, 1, 1, FRAME, TYPE_MASK_HEADING, 0, 0, 0.0,
                                                             0.0, 0.0, 0.0, 0.0, 0.0, 0.0, c["yaw"], 0.0)
    elif c["cmd"] == "stop":
        m = M.MAVLink_set_position_target_local_ned_message(0, 1, 1, M.MAV_FRAME_BODY_NED, TYPE_MASK_VELOCITY,
                                                            0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    else:
        m = M.MAVLink_set_position_target_global_int_message(0, 1, 1, FRAME, TYPE_MASK_POSITION, c["lat"], c["lon"],
                                                             0.0, 0, 0, 0, 0, 0, 0, 0, 0)
    m._header.srcSystem = 255
    return m


# ---------------------------------------------------------------- figures

def _first(run: Run, pred, after: float = -math.inf) -> float | None:
    for i, t in enumerate(run.t):
        if t >= after and pred(i):
            return t
    return None


def _mean(vals) -> float:
    vals = list(vals)
    return sum(vals) / len(vals) if vals else math.nan


def _window(run: Run, a: float, b: float) -> list[int]:
    return [i for i, t in enumerate(run.t) if a <= t < b]


def metrics(trace: Trace, run: Run) -> dict:
    """The figures of one response; which depend on the trace's kind."""
    cmds = trace.commands()
    kind = trace.meta["trace"]
    if kind == "step_turn_stop":
        return _step_turn_stop(cmds, run)
    if kind == "heading_zero":
        return _heading_zero(cmds, run)
    if kind == "position_astern":
        return _position_astern(trace, cmds, run)
    if kind in ("creep_hold", "stop_hold", "axis_hold", "position_hold"):
        return _hold(cmds, run)
    return _position(trace, cmds, run)


def _hold(cmds, run: Run) -> dict:
    """Under way at 1 m/s, then held (creeping on at 1 cm/s along the heading, or a position target where
    the hold began): when and how far from there it first went under 0.1 m/s, and the farthest it was
    from there over the hold's 40 s."""
    t_hold = next(c["t"] for c in cmds if c["cmd"] != "velocity" or math.hypot(c["vn"], c["ve"]) < 0.5)  # (creep, stop, position)
    i0 = (_window(run, -math.inf, t_hold + 0.05) or [0])[-1]
    w = _window(run, t_hold, t_hold + 40.0)
    stop = next((i for i in w if run.speed(i) < 0.1), None)

    def off(i: int) -> float:
        return math.hypot(run.x[i] - run.x[i0], run.y[i] - run.y[i0])

    return {"stop_s": math.nan if stop is None else run.t[stop] - t_hold,
            "stop_m": math.nan if stop is None else off(stop), "held_far_m": max(off(i) for i in w)}


def _position_astern(trace: Trace, cmds, run: Run) -> dict:
    """A target well astern: how soon the boat turned 90 deg, how far it turned and moved in the first
    20 s (turned: at most 180), and whether it got there."""
    m = _position(trace, cmds, run)
    t_a = next(c["t"] for c in cmds if c["cmd"] == "position")
    w = _window(run, t_a, t_a + 20.0)
    i0 = (_window(run, -math.inf, t_a + 0.05) or [0])[-1]
    t90 = _first(run, lambda i: abs(wrap_pi(run.yaw[i] - run.yaw[i0])) >= math.pi / 2, t_a)
    m["turn_90_s"] = (t90 - t_a) if t90 is not None and t90 <= t_a + 20.0 else math.nan
    m["turned_20s_deg"] = max(abs(math.degrees(wrap_pi(run.yaw[i] - run.yaw[i0]))) for i in w)
    m["moved_20s_m"] = max(math.hypot(run.x[i] - run.x[i0], run.y[i] - run.y[i0]) for i in w)
    return {k: m[k] for k in ("arrive_s", "turn_90_s", "turned_20s_deg", "moved_20s_m")}


def _step_turn_stop(cmds, run: Run) -> dict:
    vel = [c for c in cmds if c["cmd"] == "velocity"]
    t_step = vel[0]["t"]
    v_cmd = math.hypot(vel[0]["vn"], vel[0]["ve"])
    h1 = math.atan2(vel[-1]["vn"], vel[-1]["ve"])
    t_turn = next(c["t"] for c in vel if abs(wrap_pi(math.atan2(c["vn"], c["ve"]) - h1)) < 1e-3)
    t_last = vel[-1]["t"]
    m = {}
    t10 = _first(run, lambda i: run.speed(i) >= 0.1 * v_cmd, t_step)
    t90 = _first(run, lambda i: run.speed(i) >= 0.9 * v_cmd, t_step)
    m["rise_s"] = (t90 - t10) if t10 is not None and t90 is not None else math.nan
    m["peak_speed_mps"] = max(run.speed(i) for i in _window(run, t_step, t_turn))
    m["cruise_speed_mps"] = _mean(run.speed(i) for i in _window(run, t_step + 10.0, t_turn))
    h0 = run.yaw[_window(run, t_turn - 1.0, t_turn)[-1]]
    turn = wrap_pi(h1 - h0)
    t_90 = _first(run, lambda i: abs(wrap_pi(run.yaw[i] - h0)) >= 0.9 * abs(turn), t_turn)
    m["turn_90pct_s"] = (t_90 - t_turn) if t_90 is not None else math.nan
    m["peak_turn_rate_dps"] = max(abs(math.degrees(run.rate[i])) for i in _window(run, t_turn, t_turn + 5.0))
    m["turn_speed_mps"] = min(run.speed(i) for i in _window(run, t_turn, t_turn + 5.0))
    m["heading_err_deg"] = _mean(abs(math.degrees(wrap_pi(run.yaw[i] - h1))) for i in _window(run, t_turn + 8.0, t_last))
    stop = [t for t, text in run.texts if text.startswith("target not received")]
    m["timeout_after_last_s"] = (stop[0] - t_last) if stop else math.nan
    t_stop = stop[0] if stop else t_last + 3.0
    slow = _first(run, lambda i: run.speed(i) < 0.2, t_stop)
    m["stop_s"] = (slow - t_stop) if slow is not None else math.nan
    i_a = _window(run, t_stop + 5.0, math.inf)
    if i_a:
        a, b = i_a[0], i_a[-1]
        m["drift_m"] = math.hypot(run.x[b] - run.x[a], run.y[b] - run.y[a])
        m["drift_speed_mps"] = _mean(run.speed(i) for i in i_a)
        m["drift_yaw_deg"] = abs(math.degrees(wrap_pi(run.yaw[b] - run.yaw[a])))
    return m


def _heading_zero(cmds, run: Run) -> dict:
    hd = [c for c in cmds if c["cmd"] == "heading"]
    target = compass_to_enu_rad(hd[0]["yaw"])
    t_a, t_b = hd[0]["t"], hd[-1]["t"]
    i0 = (_window(run, -math.inf, t_a + 0.05) or [0])[-1]
    w = _window(run, t_a, t_b)
    m = {"turned_deg": max(abs(math.degrees(wrap_pi(run.yaw[i] - run.yaw[i0]))) for i in w),
         "final_err_deg": abs(math.degrees(wrap_pi(run.yaw[w[-1]] - target))),
         "moved_m": max(math.hypot(run.x[i] - run.x[i0], run.y[i] - run.y[i0]) for i in w)}
    t_in = _first(run, lambda i: abs(wrap_pi(run.yaw[i] - target)) < math.radians(5.0), t_a)
    m["within_5deg_s"] = (t_in - t_a) if t_in is not None and t_in <= t_b else math.nan
    stop = [t for t, text in run.texts if text.startswith("target not received")]
    m["timeout_after_last_s"] = (stop[0] - t_b) if stop else math.nan
    return m


def _position(trace: Trace, cmds, run: Run) -> dict:
    c = next(c for c in cmds if c["cmd"] == "position")
    tx, ty = trace.frame.to_local(c["lat"], c["lon"])
    d = [math.hypot(tx - run.x[i], ty - run.y[i]) for i in range(len(run.t))]
    t_a = c["t"]
    radius = trace.meta["params"].get("WP_RADIUS", 2.0)
    t_in = _first(run, lambda i: d[i] <= radius, t_a)
    m = {"arrive_s": (t_in - t_a) if t_in is not None else math.nan,
         "peak_speed_mps": max(run.speed(i) for i in range(len(run.t)) if run.t[i] >= t_a)}
    after = [d[i] for i in range(len(run.t)) if t_in is not None and run.t[i] >= t_in + 10.0]
    m["hold_max_m"] = max(after) if after else math.nan
    m["final_m"] = d[-1]
    return m


def main() -> int:
    for tr in traces():
        s, e = metrics(tr, tr.sitl_run()), metrics(tr, replay(tr))
        print(tr.name)
        for k in s:
            print(f"  {k:22s} sitl {s[k]:8.3f}  emu {e[k]:8.3f}  diff {e[k] - s[k]:+8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
