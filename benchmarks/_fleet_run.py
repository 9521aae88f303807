"""Shared by the service benchmarks: a fleet config with N boats on free loopback ports, and
`usvlink emulate` + `usvlink fleet` started as real processes (no speed-up: real time)."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent
PY = [sys.executable, "-m", "usvlink.cli"]


def _free(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_config(out: Path, n: int, rate_hz: float = 10.0, planner: str | None = None,
                 zenoh: bool = True) -> Path:
    """configs/fleet.yaml for 6 boats (the paper scenario); for other N a wedge driving 2 km east."""
    data = yaml.safe_load((REPO / "configs" / "fleet.yaml").read_text())
    data["control_rate_hz"] = rate_hz
    if planner:
        data["planner"] = planner
    if n != 6:
        data["formation"] = {"shape": "wedge", "spacing_m": 6.0}
        data["obstacles"] = []
        data["mission"]["goal"] = {"x_m": 2000.0, "y_m": 0.0}
    data["vessels"] = [{"id": f"usv{i}", "link": f"udpout:127.0.0.1:{_free(socket.SOCK_DGRAM)}", "sysid": i + 1}
                       for i in range(n)]
    data["zenoh"]["listen"] = [f"tcp/127.0.0.1:{_free(socket.SOCK_STREAM)}"]
    data["zenoh"]["enabled"] = zenoh
    out.mkdir(parents=True, exist_ok=True)
    p = out / "fleet.yaml"
    p.write_text(yaml.safe_dump(data, sort_keys=False))
    return p


def _as_batch_job() -> None:
    """The emulated boats stand in for autopilots on their own hardware: as a SCHED_BATCH job the
    emulator never preempts the service when a command wakes it (it would otherwise run on the
    service's core between two of its sends, inflating the service's latency by its own work)."""
    try:
        os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
    except (AttributeError, OSError):  # not Linux: an ordinary process
        pass


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (/proc/PID/stat)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_fleet(out: Path, n: int, seconds: float, rate_hz: float = 10.0, progress: bool = True,
              planner: str | None = None, zenoh: bool = True, view: bool = False) -> dict:
    """Emulate N boats, run the service, measure its CPU over ``seconds`` of formation control,
    stop it with SIGINT; returns the service's summary.json plus the measured cpu share.
    ``view``: a `usvlink view` on the fleet's bus meanwhile (what watching the fleet costs it)."""
    cfg = write_config(out, n, rate_hz, planner, zenoh)
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--quiet", "--out", str(out / "emu")],
                           stderr=subprocess.DEVNULL, cwd=REPO, preexec_fn=_as_batch_job)
    status = out / "status.json"
    svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg), "--out", str(out / "run"), "--quiet",
                                 "--status-file", str(status)], stderr=open(out / "service.log", "w"), cwd=REPO)
    viewer = None
    if view:
        viewer = subprocess.Popen(PY + ["view", "--config", str(cfg), "--http", "127.0.0.1:0"],
                                  stderr=open(out / "view.log", "w"), cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        while True:  # wait until formation control runs
            if svc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"service did not start: {(out / 'service.log').read_text()[-2000:]}")
            try:
                if json.loads(status.read_text()).get("phase") == "underway":
                    break
            except (OSError, ValueError):
                pass
            time.sleep(0.1)
        time.sleep(1.0)
        c0, t0 = cpu_s(svc.pid), time.monotonic()
        while time.monotonic() - t0 < seconds:
            if progress and sys.stderr.isatty():
                print(f"\r  {n} boats: {time.monotonic() - t0:5.1f} / {seconds:g} s", end="", file=sys.stderr,
                      flush=True)
            time.sleep(0.5)
        c1, t1 = cpu_s(svc.pid), time.monotonic()
        if progress and sys.stderr.isatty():
            print(file=sys.stderr)
        svc.send_signal(signal.SIGINT)
        svc.wait(10)
    finally:
        for p in (svc, emu) + ((viewer,) if viewer else ()):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()
    summary = json.loads((out / "run" / "summary.json").read_text())
    summary["measured_cpu_share"] = (c1 - c0) / (t1 - t0)
    summary["measured_window_s"] = t1 - t0
    return summary


def median_run(n: int, seconds: float, repeat: int, key, planner: str | None = None, zenoh: bool = True,
               prefix: str = "usvlink-bench-", view: bool = False) -> tuple[dict, list[dict]]:
    """``repeat`` runs of run_fleet; the run whose ``key(summary)`` is the median, and all of them."""
    import statistics
    import tempfile

    runs = []
    for k in range(repeat):
        with tempfile.TemporaryDirectory(prefix=prefix) as d:
            runs.append(run_fleet(Path(d), n, seconds, planner=planner, zenoh=zenoh, view=view))
        if repeat > 1 and sys.stderr.isatty():
            print(f"  run {k + 1}/{repeat}: {key(runs[-1]):.3f}", file=sys.stderr, flush=True)
    med = statistics.median_low([key(r) for r in runs])
    return next(r for r in runs if key(r) == med), runs
