"""Record reference traces from real ArduRover SITL boats, for tests/test_emulator_sitl_traces.py.

Needs a built SITL (../shared/sitl/README.md: SITL_WORK holds ardupilot/build/sitl/bin/ardurover);
run by hand, it is not part of CI. For each model (``motorboat``: rudder and one motor;
``motorboat-skid``: two thrusters, rover-skid.parm on top) it starts one boat with
../shared/sitl/run_boat.sh, times its start-up (first heartbeat, lat/lon non-zero, arm accepted,
GUIDED accepted, every refusal and STATUSTEXT on the way), then records, under SITL's stock weather
(rover.parm + motorboat.parm) and again calm (SIM_WIND_SPD 0, SIM_WAVE_ENABLE 0 by PARAM_SET):

  step_turn_stop  velocity targets at 5 Hz from rest: 2 m/s ahead for 25 s, then 90 deg to the right
                  for 15 s, then none: Rover's "target not received last 3secs, stopping" and what the
                  boat does after (boats loiter), 40 s of it
  heading_zero    heading-only targets (type_mask 2559) 90 deg to the right at speed 0 for 20 s, then none
  creep_hold      10 s at 1 m/s, then 40 s of velocity targets of 1 cm/s along the heading
  stop_hold       10 s at 1 m/s, then 40 s of a zero velocity in the body frame (LOCAL_NED, BODY_NED)
  axis_hold       10 s at 1 m/s, then 40 s held on its stopping point along its axis (creep or stop)
  position_hold   10 s at 1 m/s, then 40 s of a position target where the hold began
  position        a position target 30 m off at 45 deg right of the bow, at 2 Hz for 60 s: drive there, hold
  position_astern a position target 20 m off at 150 deg right of the bow, at 2 Hz for 45 s (a skid boat
                  pivots first, if it can)

Each trace starts at rest (under 0.1 m/s for 2 s, or after 30 s) in a fresh GUIDED (HOLD, then GUIDED).

Each trace is one gzipped JSON-lines file in --out: a ``meta`` line (model, weather, the SITL build's
firmware line from BUILD_INFO, the boat's parameters that matter), then in boat time (time_boot_ms,
seconds) the commands sent (``cmd``), GLOBAL_POSITION_INT and ATTITUDE at 10 Hz, SERVO_OUTPUT_RAW
(servos 1 and 3), HEARTBEAT mode/armed changes and every STATUSTEXT.

    SITL_WORK=/root/sitl python benchmarks/sitl_traces.py [--models motorboat,motorboat-skid]
        [--weather stock,calm] [--instance 0] [--speedup 2] [--out tests/data/sitl]

Boats are stopped with kill PID (also on failure). Instance I uses TCP 5760+10*I.
"""
from __future__ import annotations

import argparse
import gzip
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from usvlink.mavlink.link import TYPE_MASK_HEADING, TYPE_MASK_POSITION, TYPE_MASK_VELOCITY  # noqa: E402
from usvlink.mavlink.wire import mavlink as M, mavutil  # noqa: E402

# the same scripts folder as benchmarks/sitl_fleet.py's (../shared/sitl beside the repository)
RUN_BOAT = Path(os.environ.get("USVLINK_SITL_SCRIPTS", REPO.parent / "shared" / "sitl")) / "run_boat.sh"
HOME = "-35.363261,149.165230,584,0"
FRAME = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
STREAMS_HZ = {M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 10, M.MAVLINK_MSG_ID_ATTITUDE: 10,
              M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10}
PARAMS_OF_NOTE = ("WP_SPEED", "WP_RADIUS", "WP_ACCEL", "CRUISE_SPEED", "CRUISE_THROTTLE", "ATC_STR_ANG_P",
                  "ATC_STR_RAT_FF", "ATC_STR_RAT_P", "ATC_STR_RAT_I", "ATC_STR_RAT_MAX", "ATC_STR_ACC_MAX",
                  "ATC_SPEED_P", "ATC_SPEED_I", "ATC_ACCEL_MAX", "ATC_DECEL_MAX", "ATC_TURN_MAX_G",
                  "ATC_STOP_SPEED", "MOT_SLEWRATE", "MOT_SPD_SCA_BASE", "LOIT_RADIUS", "LOIT_TYPE",
                  "LOIT_SPEED_GAIN", "TURN_RADIUS", "PIVOT_TURN_ANGLE", "WP_PIVOT_ANGLE", "WP_PIVOT_RATE",
                  "SERVO1_FUNCTION", "SERVO3_FUNCTION", "FRAME_CLASS", "GUID_TIMEOUT",
                  "SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_WIND_T", "SIM_WAVE_ENABLE", "SIM_WAVE_AMP",
                  "SIM_WAVE_LENGTH", "SIM_WAVE_SPEED", "SIM_WAVE_DIR", "SIM_TIDE_SPEED", "SIM_TIDE_DIR")


def log(msg: str) -> None:
    print(f"[sitl_traces {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


class Boat:
    """One SITL boat over TCP: its clock (time_boot_ms), the messages of the trace being recorded."""

    def __init__(self, port: int, speedup: float):
        self.speedup = speedup
        self.conn = None
        deadline = time.time() + 30
        while self.conn is None:
            try:
                self.conn = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=255,
                                                       source_component=190, autoreconnect=True)
            except OSError:
                if time.time() > deadline:
                    raise
                time.sleep(0.5)
        self.boot_ms = 0          # the last time_boot_ms heard
        self.boot_wall = time.time()
        self.rows: list | None = None
        self.last_hb: tuple | None = None
        self.pos = None           # last GLOBAL_POSITION_INT
        self.att = None
        self.texts: list[tuple[float, str]] = []
        self.acks: list[tuple[float, int, int]] = []
        self.params: dict[str, float] = {}
        self.first_heartbeat_s: float | None = None
        self.first_latlon_s: float | None = None
        self._last_gcs_hb = 0.0

    # -------------------------------------------------------- time

    def now(self) -> float:
        """Boat time (s since its boot) now: the last time_boot_ms plus the wall time since, sped up."""
        return self.boot_ms / 1000.0 + (time.time() - self.boot_wall) * self.speedup

    # -------------------------------------------------------- receiving

    def pump(self, seconds_boat: float, until=None) -> bool:
        """Read for this much boat time, or until ``until()`` is true (returns True then)."""
        end = self.now() + seconds_boat
        while self.now() < end:
            self._read_one(timeout=0.01)
            if until is not None and until():
                return True
        return False

    def _read_one(self, timeout: float) -> None:
        if time.time() - self._last_gcs_hb > 1.0 / self.speedup:
            self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            self._last_gcs_hb = time.time()
        m = self.conn.recv_match(blocking=True, timeout=timeout)
        if m is None:
            return
        t = m.get_type()
        if t == "BAD_DATA" or m.get_srcComponent() != 1:
            return
        ms = getattr(m, "time_boot_ms", None)
        if ms is not None and ms >= self.boot_ms:
            self.boot_ms = ms
            self.boot_wall = time.time()
        now = round(self.now(), 3)
        if t == "HEARTBEAT":
            if self.first_heartbeat_s is None:
                self.first_heartbeat_s = now
            armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if self.last_hb != (m.custom_mode, armed):
                self.last_hb = (m.custom_mode, armed)
                self._row({"t": now, "mode": m.custom_mode, "armed": armed})
        elif t == "GLOBAL_POSITION_INT":
            self.pos = m
            if self.first_latlon_s is None and (m.lat != 0 or m.lon != 0):
                self.first_latlon_s = now
            self._row({"t": round(m.time_boot_ms / 1000, 3), "gpi": [m.lat, m.lon, m.vx, m.vy, m.hdg]})
        elif t == "ATTITUDE":
            self.att = m
            self._row({"t": round(m.time_boot_ms / 1000, 3),
                       "att": [round(m.roll, 4), round(m.pitch, 4), round(m.yaw, 4), round(m.yawspeed, 4)]})
        elif t == "SERVO_OUTPUT_RAW":
            self._row({"t": now, "srv": [m.servo1_raw, m.servo3_raw]})
        elif t == "STATUSTEXT":
            self.texts.append((now, m.text))
            self._row({"t": now, "text": m.text})
        elif t == "COMMAND_ACK":
            self.acks.append((now, m.command, m.result))
            self._row({"t": now, "ack": [m.command, m.result]})
        elif t == "PARAM_VALUE":
            self.params[m.param_id] = m.param_value

    def _row(self, row: dict) -> None:
        if self.rows is not None:
            self.rows.append(row)

    # -------------------------------------------------------- sending

    def command(self, command: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(1, 1, command, 0, *p)

    def request_streams(self) -> None:
        for msgid, hz in STREAMS_HZ.items():
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / hz)

    def read_params(self, names) -> dict:
        for n in names:
            self.conn.mav.param_request_read_send(1, 1, n.encode(), -1)
            self.pump(0.05)
        self.pump(1.0)
        return {n: self.params[n] for n in names if n in self.params}

    def set_param(self, name: str, value: float) -> bool:
        self.params.pop(name, None)
        for _ in range(5):
            self.conn.mav.param_set_send(1, 1, name.encode(), float(value), M.MAV_PARAM_TYPE_REAL32)
            if self.pump(2.0, until=lambda: name in self.params):
                return abs(self.params[name] - value) < 1e-6
        return False

    def _cmd_row(self, kind: str, **values) -> None:
        self._row({"t": round(self.now(), 3), "cmd": kind, **{k: round(v, 6) for k, v in values.items()}})

    def send_velocity(self, vn: float, ve: float) -> None:
        self.conn.mav.set_position_target_global_int_send(int(self.boot_ms), 1, 1, FRAME, TYPE_MASK_VELOCITY,
                                                          0, 0, 0.0, vn, ve, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._cmd_row("velocity", vn=vn, ve=ve)

    def send_heading(self, yaw_compass_rad: float) -> None:
        self.conn.mav.set_position_target_global_int_send(int(self.boot_ms), 1, 1, FRAME, TYPE_MASK_HEADING,
                                                          0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                          yaw_compass_rad, 0.0)
        self._cmd_row("heading", yaw=yaw_compass_rad)

    def send_stop(self) -> None:
        """A zero velocity in the body frame (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED): Rover takes
        its course as atan2(0, 0) turned by its own yaw, its heading now, at speed 0."""
        self.conn.mav.set_position_target_local_ned_send(int(self.boot_ms), 1, 1, M.MAV_FRAME_BODY_NED,
                                                         TYPE_MASK_VELOCITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                                         0.0, 0.0, 0.0, 0.0, 0.0)
        self._cmd_row("stop")

    def send_position(self, lat_e7: int, lon_e7: int) -> None:
        self.conn.mav.set_position_target_global_int_send(int(self.boot_ms), 1, 1, FRAME, TYPE_MASK_POSITION,
                                                          lat_e7, lon_e7, 0.0, 0, 0, 0, 0, 0, 0, 0, 0)
        self._row({"t": round(self.now(), 3), "cmd": "position", "lat": lat_e7, "lon": lon_e7})

    def every(self, period_s: float, seconds: float, send) -> None:
        """Call ``send()`` every period_s of boat time for ``seconds``, reading in between."""
        end = self.now() + seconds
        while self.now() < end:
            send()
            self.pump(min(period_s, max(0.0, end - self.now())))

    # -------------------------------------------------------- state

    def speed(self) -> float:
        return math.hypot(self.pos.vx, self.pos.vy) / 100.0 if self.pos else math.inf

    def yaw(self) -> float:
        return self.att.yaw if self.att else 0.0


def start_boat(model: str, instance: int, speedup: float, sitl_work: str) -> int:
    env = dict(os.environ, SITL_WORK=sitl_work, MODEL=model)
    if model == "motorboat-skid":
        p = f"{sitl_work}/ardupilot/Tools/autotest/default_params"
        env["DEFAULTS"] = f"{p}/rover.parm,{p}/motorboat.parm,{p}/rover-skid.parm"
    out = subprocess.run(["bash", str(RUN_BOAT), str(instance), f"{speedup:g}", "1", HOME], env=env,
                         capture_output=True, text=True, check=True)
    return int(out.stdout.strip().splitlines()[-1])


def record_startup(b: Boat, timeout_s: float = 120.0) -> dict:
    """As the service starts a boat: a normal arm once a second (boat time) from the first heartbeat
    until accepted, then GUIDED once a second until accepted and confirmed by the heartbeat.
    (Disarmed, Rover enters any mode unchecked, and its own start-up resets the mode to MANUAL at
    "ArduPilot Ready": only GUIDED while armed tells when the boat can be driven.)"""
    b.rows = []
    b.pump(timeout_s, until=lambda: b.first_heartbeat_s is not None)
    b.request_streams()
    arm_s = guided_s = None
    tries = {"arm": 0, "guided": 0}
    end = b.now() + timeout_s
    while guided_s is None and b.now() < end:
        n_acks = len(b.acks)
        if arm_s is None:
            b.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            tries["arm"] += 1
        else:
            b.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
            tries["guided"] += 1
        b.pump(1.0)
        for t, cmd, res in b.acks[n_acks:]:
            if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM and res == M.MAV_RESULT_ACCEPTED and arm_s is None:
                arm_s = t
            if cmd == M.MAV_CMD_DO_SET_MODE and res == M.MAV_RESULT_ACCEPTED and guided_s is None \
                    and b.last_hb == (15, True):
                guided_s = t
        b.rows = [r for r in b.rows if "gpi" not in r and "att" not in r and "srv" not in r]  # events only
    summary = {"first_heartbeat_s": b.first_heartbeat_s, "first_latlon_s": b.first_latlon_s,
               "arm_accepted_s": arm_s, "guided_accepted_s": guided_s, "tries": tries}
    rows, b.rows = b.rows, None
    return {"summary": summary, "rows": rows}


def settle(b: Boat, max_s: float = 30.0) -> None:
    """Let the boat come to rest (it loiters) before the next trace: under 0.1 m/s for 2 s, or max_s."""
    still_since = None
    end = b.now() + max_s
    while b.now() < end:
        b.pump(0.2)
        if b.speed() < 0.1:
            still_since = still_since if still_since is not None else b.now()
            if b.now() - still_since >= 2.0:
                return
        else:
            still_since = None


def fresh_guided(b: Boat) -> None:
    """HOLD, then GUIDED again: each trace starts from a fresh GUIDED (ModeGuided::_enter resets the
    waypoint navigator; a pivot left active by the last trace would otherwise carry over)."""
    for mode in (4, 15):
        for _ in range(10):
            b.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
            if b.pump(1.0, until=lambda: b.last_hb is not None and b.last_hb[0] == mode):
                break
        else:
            raise RuntimeError(f"mode {mode} not confirmed by the heartbeat")
    b.pump(0.5)


def trace_step_turn_stop(b: Boat) -> None:
    h0 = b.yaw()
    b.every(0.2, 25.0, lambda: b.send_velocity(2.0 * math.cos(h0), 2.0 * math.sin(h0)))
    h1 = h0 + math.pi / 2
    b.every(0.2, 15.0, lambda: b.send_velocity(2.0 * math.cos(h1), 2.0 * math.sin(h1)))
    b.pump(40.0)


def trace_heading_zero(b: Boat) -> None:
    h1 = math.atan2(math.sin(b.yaw() + math.pi / 2), math.cos(b.yaw() + math.pi / 2))
    b.every(0.2, 20.0, lambda: b.send_heading(h1))
    b.pump(15.0)


def trace_position(b: Boat) -> None:
    bearing = b.yaw() + math.pi / 4
    lat0, lon0 = b.pos.lat, b.pos.lon
    dn, de = 30.0 * math.cos(bearing), 30.0 * math.sin(bearing)
    lat = int(round(lat0 + dn / 6378137.0 * 180 / math.pi * 1e7))
    lon = int(round(lon0 + de / (6378137.0 * math.cos(math.radians(lat0 * 1e-7))) * 180 / math.pi * 1e7))
    b.every(0.5, 60.0, lambda: b.send_position(lat, lon))


def trace_position_astern(b: Boat) -> None:
    """A position target 20 m off, 150 deg to starboard (not dead astern, where the way to turn flips), of a
    boat at rest (drifting a few cm/s): a skid boat must pivot."""
    bearing = b.yaw() + math.radians(150)
    lat0, lon0 = b.pos.lat, b.pos.lon
    dn, de = 20.0 * math.cos(bearing), 20.0 * math.sin(bearing)
    lat = int(round(lat0 + dn / 6378137.0 * 180 / math.pi * 1e7))
    lon = int(round(lon0 + de / (6378137.0 * math.cos(math.radians(lat0 * 1e-7))) * 180 / math.pi * 1e7))
    b.every(0.5, 45.0, lambda: b.send_position(lat, lon))


def _under_way_then(b: Boat, hold) -> None:
    """10 s at 1 m/s on the boat's heading, then ``hold(heading, lat, lon)`` streamed at 5 Hz for 40 s: how
    two ways of holding a rudder boat still (usvlink/tick.py) stop it and keep it there."""
    h0 = b.yaw()
    b.every(0.2, 10.0, lambda: b.send_velocity(1.0 * math.cos(h0), 1.0 * math.sin(h0)))
    lat, lon, h = b.pos.lat, b.pos.lon, b.yaw()
    b.every(0.2, 40.0, lambda: hold(h, lat, lon))


def trace_creep_hold(b: Boat) -> None:
    """Held by a velocity target of 1 cm/s along its heading (no turn asked, ArduRover's speed controller
    brakes it and holds it at about zero speed)."""
    _under_way_then(b, lambda h, lat, lon: b.send_velocity(0.01 * math.cos(h), 0.01 * math.sin(h)))


def trace_stop_hold(b: Boat) -> None:
    """Held by a zero velocity in its own body frame: speed 0 and its heading as it is."""
    _under_way_then(b, lambda h, lat, lon: b.send_stop())


def trace_axis_hold(b: Boat) -> None:
    """Held on its hold point along its own axis as usvlink/tick.py hold_command holds a rudder boat:
    the point where it stops straight ahead (run-out v^2 / 2 at 1 m/s/s); crept on at 1 cm/s, stopped
    while more than 0.2 m past it."""
    h0 = b.yaw()
    b.every(0.2, 10.0, lambda: b.send_velocity(1.0 * math.cos(h0), 1.0 * math.sin(h0)))
    yaw, v = b.yaw(), b.speed()
    n0, e0 = _ne(b)
    hold = (n0 + v * v / 2.0 * math.cos(yaw), e0 + v * v / 2.0 * math.sin(yaw))

    def send() -> None:
        n, e = _ne(b)
        y = b.yaw()
        past = (n - hold[0]) * math.cos(y) + (e - hold[1]) * math.sin(y)
        if past > 0.2:
            b.send_stop()
        else:
            b.send_velocity(0.01 * math.cos(y), 0.01 * math.sin(y))
    b.every(0.2, 40.0, send)


def _ne(b: Boat) -> tuple[float, float]:
    """The boat's position, metres north and east of a fixed point near the field."""
    lat0, lon0 = -353632610, 1491652300
    n = (b.pos.lat - lat0) * 1e-7 * math.pi / 180 * 6378137.0
    e = (b.pos.lon - lon0) * 1e-7 * math.pi / 180 * 6378137.0 * math.cos(math.radians(b.pos.lat * 1e-7))
    return n, e


def trace_position_hold(b: Boat) -> None:
    """Held by a position target where it was when the hold began (it drives back to it and loiters)."""
    _under_way_then(b, lambda h, lat, lon: b.send_position(lat, lon))


TRACES = {"step_turn_stop": trace_step_turn_stop, "heading_zero": trace_heading_zero, "position": trace_position,
          "position_astern": trace_position_astern, "creep_hold": trace_creep_hold,
          "stop_hold": trace_stop_hold, "axis_hold": trace_axis_hold, "position_hold": trace_position_hold}


def write(path: Path, meta: dict, rows: list) -> None:
    with gzip.open(path, "wt", compresslevel=9) as f:
        f.write(json.dumps({"meta": meta}, separators=(",", ":")) + "\n")
        for r in rows:
            f.write(json.dumps(r, separators=(",", ":")) + "\n")
    log(f"wrote {path} ({path.stat().st_size} bytes, {len(rows)} rows)")


def record_model(model: str, weathers: list[str], traces: list[str], args, firmware: str) -> None:
    pid = start_boat(model, args.instance, args.speedup, args.sitl_work)
    log(f"{model}: SITL pid {pid}, instance {args.instance}, speed-up {args.speedup:g}")
    try:
        b = Boat(5760 + 10 * args.instance, args.speedup)
        start = record_startup(b)
        log(f"{model}: start-up {start['summary']}")
        s = start["summary"]
        if s["arm_accepted_s"] is None or s["guided_accepted_s"] is None:
            raise RuntimeError(f"{model}: did not arm and enter GUIDED: {s}")
        base_meta = {"model": model, "firmware": firmware, "speedup": args.speedup, "home": HOME}
        write(args.out / f"{model}_startup.jsonl.gz", {**base_meta, "trace": "startup", **s}, start["rows"])
        for weather in weathers:
            if weather == "calm":
                ok = b.set_param("SIM_WIND_SPD", 0) and b.set_param("SIM_WAVE_ENABLE", 0)
                log(f"{model}: calm weather by PARAM_SET: {'accepted' if ok else 'REFUSED'}")
                if not ok:
                    continue
            params = b.read_params(PARAMS_OF_NOTE)
            for name in traces:
                settle(b)
                fresh_guided(b)
                log(f"{model} {weather}: {name} (speed {b.speed():.3f} m/s at start)")
                b.rows = []
                TRACES[name](b)
                rows, b.rows = b.rows, None
                meta = {**base_meta, "trace": name, "weather": weather, "params": params}
                write(args.out / f"{model}_{weather}_{name}.jsonl.gz", meta, rows)
    finally:
        subprocess.run(["kill", str(pid)], check=False)
        log(f"{model}: stopped SITL pid {pid}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sitl-work", default=os.environ.get("SITL_WORK", "/root/sitl"))
    ap.add_argument("--models", default="motorboat,motorboat-skid")
    ap.add_argument("--weather", default="stock,calm")
    ap.add_argument("--traces", default=",".join(TRACES))
    ap.add_argument("--instance", type=int, default=0, choices=range(6))
    ap.add_argument("--speedup", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=REPO / "tests" / "data" / "sitl")
    args = ap.parse_args()
    info = Path(args.sitl_work, "BUILD_INFO")
    if not info.exists():
        log(f"no {info}: build SITL first (../shared/sitl/build.sh)")
        return 1
    build = dict(ln.split("=", 1) for ln in info.read_text().splitlines() if "=" in ln)
    firmware = f"{build.get('firmware', '?')} ({build.get('ap_commit', '?')[:8]}, built {build.get('built_at', '?')})"
    args.out.mkdir(parents=True, exist_ok=True)
    for model in args.models.split(","):
        record_model(model, args.weather.split(","), args.traces.split(","), args, firmware)
    return 0


if __name__ == "__main__":
    sys.exit(main())
