"""`usvlink fleet` against real ArduRover SITL boats, beside the bundled emulator.

Needs ArduPilot's SITL built by ``shared/sitl/build.sh`` (``SITL_WORK`` points at its work
folder); it cannot run in CI. For each scenario and run it starts one SITL boat per vessel
(``shared/sitl/run_boat.sh``, each at its start pose), runs ``usvlink fleet --exit-at-goal`` on
them as a user would, and reports from the service's run log:

- reached: the leader reached the (last) goal; time to it (vessel seconds from formation start);
- contacts: steps with a hull inside an obstacle of the scenario, or two hulls overlapping
  (1.0 x 0.8 m rectangles at the reported positions and headings), before and after arrival;
- the smallest hull-to-obstacle and hull-to-hull clearances;
- slot errors: RMS under way, and at the end each follower's distance to its station;
- on the L route, per follower: the straight-leg RMS slot error, the worst error in the 90 degree
  turn and the time to get back under 1 m after it (issue 12's figures);
- stalls, hands-off vessels and start-up failures, from the service's events.

``--side emulator`` (or ``both``) runs the same scenario on ``usvlink emulate`` for comparison.

    SITL_WORK=$HOME/sitl python benchmarks/sitl_fleet.py --scenario lroute --speedup 4 --repeat 2
    SITL_WORK=$HOME/sitl python benchmarks/sitl_fleet.py --scenario cluttered --seeds 0-19 --side both
    SITL_WORK=$HOME/sitl python benchmarks/sitl_fleet.py --scenario demo --model motorboat-skid

SITL instances start at ``--first-instance`` (MAVLink on TCP 5760 + 10 * I); use a range no other
SITL user on the machine has.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from usvlink.config import load_fleet  # noqa: E402
from usvlink.geo import LocalFrame, enu_to_compass_rad  # noqa: E402
from usvlink.hull import hull_obstacle_clearance  # noqa: E402
from usvlink.planner.formation import world_slots  # noqa: E402
from usvlink.planner.params import params_from_fleet  # noqa: E402
from usvlink.ports import free_ports  # noqa: E402
from usvlink.record import read_run_log  # noqa: E402
from usvlink.report import boat_clearances  # noqa: E402

PY = [sys.executable, "-m", "usvlink.cli"]
HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot's CMAC field, SITL's default home
SITL_SCRIPTS = Path(os.environ.get("USVLINK_SITL_SCRIPTS", REPO.parent / "shared" / "sitl"))
MODELS = ("motorboat", "motorboat-skid")


# ---------------------------------------------------------------- scenarios (fleet config dicts)

def _base(name: str) -> dict:
    data = yaml.safe_load((REPO / "configs" / "fleet.yaml").read_text())
    data["fleet"] = name
    data["origin"] = {"lat_deg": HOME[0], "lon_deg": HOME[1]}
    data["zenoh"]["enabled"] = False
    data["startup"]["wait_timeout_s"] = 600.0  # SITL refuses GUIDED for ~43 s (sim time) after boot
    # real boats lag their commands and take corners wide: feed forward and a followable formation turn
    # rate (docs/planner.md, "Real boats"); --safety overrides them
    data["safety"].update(slot_time_constant_s=1.5, formation_turn_rate_dps=5.0)
    data.pop("emulator", None)
    return data


def lroute() -> tuple[dict, tuple[float, float, float]]:
    """Issue 12's L route: 86 m north, 90 deg right, 79 m east; two followers at the base corners of a
    6 m triangle (alpha 240 / 300 deg, 6 m: port- and starboard-astern)."""
    d = _base("lroute")
    d["formation"] = {"slots": [{"bearing_deg": 240.0, "distance_m": 6.0}, {"bearing_deg": 300.0, "distance_m": 6.0}]}
    d["obstacles"] = []
    d["mission"] = {"waypoints": [{"x_m": 0.0, "y_m": 86.0}, {"x_m": 79.0, "y_m": 86.0}],
                    "arrival_radius_m": 2.0, "station_keeping": "position"}
    d["vessels"] = [{"id": f"usv{i}", "link": "", "sysid": i + 1} for i in range(3)]
    return d, (0.0, 0.0, 90.0)


def demo() -> tuple[dict, tuple[float, float, float]]:
    """configs/fleet.yaml as it ships: six boats, the paper's triangle at 12 m, three obstacles."""
    d = _base("demo")
    return d, (0.0, 0.0, 0.0)


def cluttered(seed: int, scale: float) -> tuple[dict, tuple[float, float, float]]:
    """A campaign scenario (usvlink/scenarios.py) at real-boat speeds: geometry scaled by ``scale``,
    the demo fleet's speeds, gains and margins; moving obstacles at their start positions."""
    from usvlink.scenarios import GeneratorOptions, generate

    sc = generate(seed, GeneratorOptions(boats=(3, 6)))  # one SITL process per boat: six at most
    d = _base(f"clutter{seed}")
    f = sc.formation
    d["formation"] = {"shape": f.shape, "spacing_m": round(f.spacing_m * scale, 3), "boats": f.boats}
    if f.shape == "paper-triangle":
        d["formation"].pop("boats")
    d["obstacles"] = [{"x_m": round(o.x_m * scale, 3), "y_m": round(o.y_m * scale, 3),
                       "radius_m": round(o.radius_m * scale, 3)} for o in sc.obstacles]
    d["mission"] = {"goal": {"x_m": round(sc.goal.x_m * scale, 3), "y_m": round(sc.goal.y_m * scale, 3)},
                    "arrival_radius_m": 2.0, "station_keeping": "position"}
    d["vessels"] = [{"id": f"usv{i}", "link": "", "sysid": i + 1} for i in range(f.boats)]
    return d, (0.0, 0.0, sc.start.heading_deg)


def start_poses(data: dict, leader_pose: tuple[float, float, float], path: Path) -> list[tuple[float, float, float]]:
    """Every boat in its slot at the leader's start pose: (x_m, y_m, heading_deg ccw from east)."""
    cfg = load_fleet(path)
    x, y, h = leader_pose
    slots = world_slots(np.array([x, y]), math.radians(h), params_from_fleet(cfg, 0.1).slot_offsets)
    return [(x, y, h)] + [(float(s[0]), float(s[1]), h) for s in slots]


def write_config(out: Path, data: dict, links: list[str], poses=None) -> Path:
    data = json.loads(json.dumps(data))
    for i, (v, link) in enumerate(zip(data["vessels"], links)):
        v["link"] = link
        if poses is not None:
            px, py, ph = poses[i]
            v["start"] = {"x_m": round(px, 3), "y_m": round(py, 3), "heading_deg": round(ph, 3)}
    out.mkdir(parents=True, exist_ok=True)
    p = out / "fleet.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


# ---------------------------------------------------------------- the two kinds of boats

class SitlBoats:
    """One ArduRover SITL process per vessel, started by shared/sitl/run_boat.sh."""

    def __init__(self, sitl_work: Path, model: str, first_instance: int, speedup: float, runs_dir: Path,
                 extra_defaults: Path | None):
        self.sitl_work, self.model, self.first, self.speedup = sitl_work, model, first_instance, speedup
        self.runs_dir, self.extra_defaults = runs_dir, extra_defaults
        self.pids: list[int] = []

    def links(self, n: int) -> list[str]:
        return [f"tcp:127.0.0.1:{5760 + 10 * (self.first + i)}" for i in range(n)]

    def start(self, frame: LocalFrame, poses) -> None:
        env = dict(os.environ, SITL_WORK=str(self.sitl_work), SITL_RUNS=str(self.runs_dir), MODEL=self.model)
        p = self.sitl_work / "ardupilot" / "Tools" / "autotest" / "default_params"
        defaults = [p / "rover.parm", p / "motorboat.parm"]
        if self.model == "motorboat-skid":
            defaults.append(p / "rover-skid.parm")
        if self.extra_defaults is not None:
            defaults.append(self.extra_defaults.resolve())
        env["DEFAULTS"] = ",".join(str(d) for d in defaults)
        for i, (x, y, h) in enumerate(poses):
            lat, lon = frame.to_global(x, y)
            hdg = math.degrees(enu_to_compass_rad(math.radians(h))) % 360.0
            home = f"{lat * 1e-7:.8f},{lon * 1e-7:.8f},{HOME[2]:g},{hdg:.1f}"
            r = subprocess.run(["bash", str(SITL_SCRIPTS / "run_boat.sh"), str(self.first + i), f"{self.speedup:g}",
                                str(i + 1), home], env=env, capture_output=True, text=True, check=True)
            self.pids.append(int(r.stdout.strip().split()[-1]))
        for i in range(len(poses)):  # each boat waits for its first client on its TCP port
            _wait_port(5760 + 10 * (self.first + i), 30.0)

    def stop(self) -> None:
        for pid in self.pids:
            try:
                os.kill(pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10
        for pid in self.pids:
            while time.monotonic() < deadline and _alive(pid):
                time.sleep(0.1)
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        self.pids = []


class EmulatedBoats:
    """``usvlink emulate`` serving every vessel of the config, as a user starts it."""

    def __init__(self, speedup: float, out: Path):
        self.speedup, self.out, self.proc = speedup, out, None

    @staticmethod
    def links(n: int) -> list[str]:
        return [f"udpout:127.0.0.1:{port}" for port in free_ports(n)]

    def start_process(self, cfg: Path) -> None:
        self.proc = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--quiet", "--speedup", f"{self.speedup:g}",
                                           "--out", str(self.out / "emu")], cwd=REPO,
                                     stderr=open(self.out / "emulator.log", "w"))

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie child of ours is not alive
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _wait_port(port: int, timeout: float) -> None:
    """Wait until something listens on TCP ``port`` without connecting (SITL takes its first client for good)."""
    deadline = time.monotonic() + timeout
    needle = f":{port:04X} "
    while time.monotonic() < deadline:
        try:
            if any(needle in line and line.split()[3] == "0A" for line in Path("/proc/net/tcp").read_text().splitlines()[1:]):
                return
        except OSError:
            return
        time.sleep(0.1)
    raise RuntimeError(f"no SITL boat listens on TCP {port} after {timeout:g} s")


# ---------------------------------------------------------------- one run

def run_once(side: str, name: str, data: dict, leader_pose, out: Path, args) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    n = len(data["vessels"])
    # (a config only for the slot offsets: its boats parked in a row far off, where no scenario's obstacle is)
    probe = write_config(out / "probe", data, [f"udpout:127.0.0.1:{9 + i}" for i in range(n)],
                         [(10_000.0 + 10.0 * i, 10_000.0, 0.0) for i in range(n)])
    poses = start_poses(data, leader_pose, probe)
    frame = LocalFrame.from_degrees(HOME[0], HOME[1])
    if side == "sitl":
        boats = SitlBoats(Path(args.sitl_work), args.model, args.first_instance, args.speedup, out / "sitl",
                          Path(args.defaults) if args.defaults else None)
        cfg = write_config(out, data, boats.links(n), poses)
    else:
        boats = EmulatedBoats(args.speedup, out)
        # the emulator's model of the SITL boat the scenario would run on, in SITL's weather
        emu = dict(data, emulator={"model": "skid" if args.model == "motorboat-skid" else "rudder",
                                   "weather": "stock"})
        if args.emulator_model == "kinematic":
            emu["emulator"] = {"model": "kinematic"}
        cfg = write_config(out, emu, boats.links(n), poses)
    route_m = _route_length(data, leader_pose)
    max_vs = 3.0 * route_m / data["limits"]["leader_speed_mps"] + 240.0
    t0 = time.monotonic()
    svc = None
    try:
        if side == "sitl":
            boats.start(frame, poses)
        else:
            boats.start_process(cfg)
        status = out / "status.json"
        svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg), "--out", str(out / "run"), "--quiet",
                                     "--exit-at-goal", "--speedup", f"{args.speedup:g}",
                                     "--max-duration-s", f"{max_vs:.0f}", "--status-file", str(status)],
                               cwd=REPO, stderr=open(out / "service.log", "w"))
        while svc.poll() is None:
            _progress(name, side, status, time.monotonic() - t0)
            time.sleep(1.0)
        rc = svc.returncode
    finally:
        if svc is not None and svc.poll() is None:
            svc.send_signal(signal.SIGINT)
            try:
                svc.wait(20)
            except subprocess.TimeoutExpired:
                svc.kill()
        boats.stop()
        if sys.stderr.isatty():
            print("\r\033[K", end="", file=sys.stderr)
    res = analyse(out / "run", data)
    res.update(side=side, scenario=name, exit_status=rc, wall_s=round(time.monotonic() - t0, 1),
               steering=data["boat"].get("steering"), safety=data.get("safety"),
               model=args.model if side == "sitl" else f"emulator ({args.emulator_model})", speedup=args.speedup)
    (out / "result.json").write_text(json.dumps(res, indent=1))
    return res


def _route_length(data: dict, leader_pose) -> float:
    m = data["mission"]
    pts = [m["goal"]] if "goal" in m else m["waypoints"]
    xy = [(leader_pose[0], leader_pose[1])] + [(p["x_m"], p["y_m"]) for p in pts]
    return sum(math.dist(a, b) for a, b in zip(xy, xy[1:]))


def _progress(name: str, side: str, status: Path, wall: float) -> None:
    try:
        s = json.loads(status.read_text())
        what = f"{s.get('phase')}  t={s.get('vessel_s')} s  leader {s.get('leader_to_goal_m')} m to goal"
    except (OSError, ValueError):
        what = "starting"
    line = f"  {name} [{side}] {wall:6.0f} s wall: {what}"
    if sys.stderr.isatty():
        print("\r\033[K" + line, end="", file=sys.stderr, flush=True)


# ---------------------------------------------------------------- analysis

def analyse(run: Path, data: dict) -> dict:
    summary = {}
    try:
        summary = json.loads((run / "summary.json").read_text())
    except (OSError, ValueError):
        pass
    events = summary.get("events", [])
    texts = [e.get("event", "") for e in events]
    res: dict = {
        "reached": bool(summary.get("at_goal")),
        "stop_reason": summary.get("stop_reason"),
        "stalls": sorted({t for t in texts if "stall" in t}),
        "hands_off": sorted({f"{e.get('vessel')}: {e['event']}" for e in events if e.get("event", "").startswith("hands-off")}),
    }
    try:
        traj = read_run_log(run / "run.jsonl")
    except (OSError, ValueError) as e:
        res["error"] = f"no run log: {e}"
        return res
    L, W = traj.header["boat"]["length_m"], traj.header["boat"]["width_m"]
    ok = np.isfinite(traj.positions).all(axis=(1, 2)) & np.isfinite(traj.headings).all(axis=1)
    pos, head, t = traj.positions[ok], traj.headings[ok], traj.t_s[ok]
    obs = [(o["x_m"], o["y_m"], o["radius_m"]) for o in data.get("obstacles", [])]
    if obs:
        c = np.array(obs, float)
        oc = hull_obstacle_clearance(pos.reshape(-1, 2), head.reshape(-1), L, W, c[:, :2], c[:, 2])
        obs_c = oc.min(axis=1).reshape(pos.shape[0], pos.shape[1])
    else:
        obs_c = np.full(pos.shape[:2], np.inf)
    boat_c = boat_clearances(dataclasses.replace(traj, positions=pos, headings=head))
    contact = (obs_c.min(axis=1) <= 0) | (boat_c <= 0)
    arrive = np.flatnonzero(traj.leader_at_goal[ok])
    t_arrive = float(t[arrive[0]]) if len(arrive) else None
    res.update({
        "time_to_goal_s": None if t_arrive is None else round(t_arrive - float(t[0]), 1),
        "contacts": int(contact.sum()),
        "contacts_after_arrival": int(contact[arrive[0]:].sum()) if len(arrive) else 0,
        "min_clearance_obstacle_m": None if not obs else round(float(obs_c.min()), 3),
        "min_clearance_boats_m": round(float(np.nanmin(boat_c)), 3) if pos.shape[1] > 1 else None,
    })
    # a step's slots are where the planner puts them at the end of the step (from the leader's planned
    # position): they are compared with the positions reported at the next tick, not with the positions
    # the step started from (which would count the formation's own step, v dt, as an error)
    slots = traj.slots[ok]
    err = np.full(pos.shape[:2], np.nan)[:, 1:]
    err[1:] = np.linalg.norm(pos[1:, 1:] - slots[:-1, 1:], axis=-1)
    err[0] = np.linalg.norm(pos[0, 1:] - slots[0, 1:], axis=-1)
    under_way = slice(0, arrive[0]) if len(arrive) else slice(None)
    with np.errstate(invalid="ignore"):
        res["rms_slot_error_m"] = [round(float(v), 2) for v in np.sqrt(np.nanmean(err[under_way] ** 2, axis=0))]
    res["final_station_error_m"] = [round(float(v), 2) for v in err[-1]]
    if data["fleet"] == "lroute":
        res["lroute"] = lroute_figures(t, pos, err, data)
    return res


def lroute_figures(t, pos, err, data) -> list[dict]:
    """Per follower: straight-leg RMS (first leg from 20 s after the start until the leader is 10 m
    from the corner, second leg from 30 s after the corner until 10 m from the end), the worst error
    from 10 m before the corner to 30 s after it, and the time after the corner until the error is
    under 1 m for good (until arrival); None = never."""
    wps = [(p["x_m"], p["y_m"]) for p in data["mission"]["waypoints"]]
    corner, end = np.array(wps[0]), np.array(wps[1])
    lead = pos[:, 0]
    d_corner = np.linalg.norm(lead - corner, axis=1)
    d_end = np.linalg.norm(lead - end, axis=1)
    k_c = int(np.argmin(d_corner))
    t_c = float(t[k_c])
    before = (np.arange(len(t)) < k_c) & (d_corner <= 10.0)
    turn_start = int(np.flatnonzero(before)[0]) if before.any() else k_c
    straight = ((t >= t[0] + 20.0) & (np.arange(len(t)) < turn_start)) | \
               ((t >= t_c + 30.0) & (d_end > 10.0) & (np.arange(len(t)) > k_c))
    turn = (np.arange(len(t)) >= turn_start) & (t <= t_c + 30.0)
    arrive_k = int(np.flatnonzero(d_end <= 2.0)[0]) if (d_end <= 2.0).any() else len(t)
    out = []
    for j in range(err.shape[1]):
        e = err[:, j]
        after = np.arange(k_c, arrive_k)
        back = None
        bad = [k for k in after if e[k] >= 1.0]
        if not bad:
            back = 0.0
        elif bad[-1] + 1 < arrive_k:
            back = round(float(t[bad[-1] + 1] - t_c), 1)
        out.append({"straight_rms_m": round(float(np.sqrt(np.nanmean(e[straight] ** 2))), 2) if straight.any() else None,
                    "turn_max_m": round(float(np.nanmax(e[turn])), 2) if turn.any() else None,
                    "back_under_1m_s": back})
    return out


# ---------------------------------------------------------------- main

def _seeds(spec: str) -> list[int]:
    out = []
    for part in spec.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b) + 1) if b else [int(a)])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", choices=("lroute", "demo", "cluttered"), default="lroute")
    ap.add_argument("--seeds", default="0-19", help="cluttered: campaign seeds, e.g. 0-19 or 3,7")
    ap.add_argument("--scale", type=float, default=2.0, help="cluttered: geometry scale (paper metres -> real)")
    ap.add_argument("--side", choices=("sitl", "emulator", "both"), default="sitl")
    ap.add_argument("--model", choices=MODELS, default="motorboat")
    ap.add_argument("--steering", choices=("auto", "rudder", "skid"), default="auto",
                    help="boat.steering the planner is told (auto: rudder for motorboat, skid for motorboat-skid)")
    ap.add_argument("--safety", metavar="FIELD=V,...", default="",
                    help="override safety fields of every scenario, e.g. slot_time_constant_s=1.5")
    ap.add_argument("--defaults", help="an extra SITL parameter file (e.g. boat tuning for motorboat-skid)")
    ap.add_argument("--emulator-model", choices=("sitl", "kinematic"), default="sitl",
                    help="the emulator side's boats: the emulator's model of --model in stock weather, or its "
                         "kinematic boat (turns on the spot)")
    ap.add_argument("--speedup", type=float, default=4.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--first-instance", type=int, default=6, help="first SITL instance (TCP 5760 + 10 I)")
    ap.add_argument("--sitl-work", default=os.environ.get("SITL_WORK"), help="build.sh's work folder ($SITL_WORK)")
    ap.add_argument("--out", default="runs/sitl-bench")
    ap.add_argument("--json", action="store_true", help="print every result as JSON")
    args = ap.parse_args()
    sides = ["sitl", "emulator"] if args.side == "both" else [args.side]
    if "sitl" in sides and not (args.sitl_work and (Path(args.sitl_work) / "ardupilot/build/sitl/bin/ardurover").exists()):
        print("sitl_fleet: set SITL_WORK (or --sitl-work) to a folder built by shared/sitl/build.sh", file=sys.stderr)
        return 2
    if args.scenario == "lroute":
        scenarios = [("lroute", *lroute())]
    elif args.scenario == "demo":
        scenarios = [("demo", *demo())]
    else:
        scenarios = [(f"clutter{s}", *cluttered(s, args.scale)) for s in _seeds(args.seeds)]
    steering = args.steering if args.steering != "auto" else ("skid" if args.model == "motorboat-skid" else "rudder")
    for _, data, _ in scenarios:
        data.setdefault("boat", {})["steering"] = steering
        for kv in filter(None, args.safety.split(",")):
            k, _, v = kv.partition("=")
            data.setdefault("safety", {})[k.strip()] = yaml.safe_load(v)
    results = []
    total = len(scenarios) * len(sides) * args.repeat
    k = 0
    for name, data, pose in scenarios:
        for rep in range(args.repeat):
            for side in sides:
                k += 1
                print(f"[{k}/{total}] {name} on {side if side != 'sitl' else args.model} x{args.speedup:g}, run {rep + 1}",
                      file=sys.stderr, flush=True)
                r = run_once(side, name, data, pose, Path(args.out) / f"{name}-{side}-{rep}", args)
                results.append(r)
                print("    " + _line(r), file=sys.stderr, flush=True)
    (Path(args.out) / "results.json").write_text(json.dumps(results, indent=1))
    if args.json:
        print(json.dumps(results, indent=1))
    _table(results)
    return 0


def _line(r: dict) -> str:
    s = (f"reached {r.get('reached')}  time {r.get('time_to_goal_s')} s  contacts {r.get('contacts')}"
         f" (after arrival {r.get('contacts_after_arrival')})  min clearance obstacle {r.get('min_clearance_obstacle_m')}"
         f" boats {r.get('min_clearance_boats_m')}  station error {r.get('final_station_error_m')}")
    if r.get("lroute"):
        s += "  L: " + "; ".join(f"rms {f['straight_rms_m']} turn {f['turn_max_m']} back {f['back_under_1m_s']}"
                                 for f in r["lroute"])
    for what in ("stalls", "hands_off"):
        if r.get(what):
            s += f"  {what}: {r[what]}"
    if r.get("error"):
        s += f"  error: {r['error']}"
    return s


def _table(results: list[dict]) -> None:
    print("| scenario | side | reached | time to goal s | contacts | min clearance obstacle / boats m | "
          "station error m | stalls |")
    print("|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['scenario']} | {r['model']} x{r['speedup']:g} | {r.get('reached')} | {r.get('time_to_goal_s')} | "
              f"{r.get('contacts')} | {r.get('min_clearance_obstacle_m')} / {r.get('min_clearance_boats_m')} | "
              f"{max(r.get('final_station_error_m') or [0]):.2f} | {len(r.get('stalls') or [])} |")


if __name__ == "__main__":
    sys.exit(main())
