"""`usvlink demo`: emulated boats + the formation service, to the goal, with a report.

Starts two real processes, as a user would in two terminals:
``usvlink emulate --config fleet.yaml`` and ``usvlink fleet --config fleet.yaml``
(the embedded configs/fleet.yaml, copied into the output folder with free
loopback ports so that a running SITL or another demo does not collide), both at
``--speedup``. The service exits at the goal (every boat to HOLD); the emulator
is then stopped and writes its exit summary (hull contacts); the run log gets
the same metrics.json and figures as ``usvlink sim``. Children are stopped on
every exit path (normal, error, Ctrl-C, SIGTERM).
"""
from __future__ import annotations

import json
import logging
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import yaml

from usvlink import logs
from usvlink.config import embedded_config_path, load_fleet
from usvlink.ports import free_ports
from usvlink.record import fresh_run_dir

log = logging.getLogger("usvlink.demo")

START_TIMEOUT_S = 60.0   # wall seconds for the whole demo beyond the mission's own time
STOP_GRACE_S = 5.0


def demo_config(src: Path, dst: Path) -> Path:
    """A copy of ``src`` whose vessel links and Zenoh endpoint use free loopback ports (so that a
    running SITL, another user's emulator or another demo keeps its own)."""
    data = yaml.safe_load(src.read_text())
    for v, port in zip(data["vessels"], free_ports(len(data["vessels"]))):
        v["link"] = f"udpout:127.0.0.1:{port}"
    z = data.setdefault("zenoh", {})
    z["listen"] = [f"tcp/127.0.0.1:{free_ports(1, socket.SOCK_STREAM)[0]}"]
    z["connect"] = []
    z["multicast_scouting"] = False
    dst.write_text("# usvlink demo: configs/fleet.yaml with free loopback ports\n"
                   + yaml.safe_dump(data, sort_keys=False))
    load_fleet(dst)  # still valid
    return dst


class _Stop(Exception):
    pass


class _Interrupts:
    """SIGINT and SIGTERM as :class:`_Stop`, except while a child is being started.

    A signal that lands inside ``subprocess.Popen`` leaves the child running with nobody holding
    its handle (an orphan emulator runs on for good). Inside :meth:`spawning` a signal is only
    noted, and raised as soon as the child is in hand."""

    def __init__(self):
        self.pending: int | None = None
        self._holding = False
        self._old = {}

    def __enter__(self) -> "_Interrupts":
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)

    def _on_signal(self, signum, frame) -> None:
        self.pending = signum
        if not self._holding:
            raise _Stop()

    def check(self) -> None:
        if self.pending is not None:
            raise _Stop()

    def spawning(self):
        interrupts = self

        class _Holding:
            def __enter__(self):
                interrupts._holding = True

            def __exit__(self, *exc):
                interrupts._holding = False
                if exc[0] is None:
                    interrupts.check()

        return _Holding()


def _stop(proc: subprocess.Popen | None, sig=signal.SIGINT) -> int | None:
    """Ask a child to stop (it cleans up), then kill it if it does not."""
    if proc is None or proc.poll() is not None:
        return None if proc is None else proc.returncode
    try:
        proc.send_signal(sig)
        return proc.wait(STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.wait()


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


def main(args) -> int:
    with _Interrupts() as interrupts:
        try:
            return _run(args, interrupts)
        except (KeyboardInterrupt, _Stop):
            logs.end_status()
            log.warning("interrupted; the service (boats to HOLD) and the emulator are stopped")
            return 130


def _run(args, interrupts: _Interrupts) -> int:
    out = Path(getattr(args, "out", None) or "runs/demo")
    speedup = float(getattr(args, "speedup", 5.0) or 5.0)
    quiet = getattr(args, "quiet", False) or not log.isEnabledFor(logging.INFO)
    log_args = ["--log-level", getattr(args, "log_level", "info")]  # the children's logs alike
    log_args += ["--log-json"] if getattr(args, "log_json", False) else []
    out.mkdir(parents=True, exist_ok=True)
    cfg_path = demo_config(embedded_config_path("fleet.yaml"), out / "fleet.yaml")
    run_dir, emu_dir = fresh_run_dir(out / "run"), out / "emulator"  # an earlier demo's run log stays
    status = out / "status.json"
    status.unlink(missing_ok=True)
    py = [sys.executable, "-m", "usvlink.cli"]
    emu = svc = None
    t0 = time.monotonic()
    emu_log = (out / "emulator.log").open("w")
    svc_log = (out / "service.log").open("w")
    try:
        with interrupts.spawning():
            emu = subprocess.Popen(py + ["emulate", "--config", str(cfg_path), "--speedup", str(speedup),
                                         "--out", str(emu_dir), "--quiet"] + log_args,
                                   stdout=emu_log, stderr=subprocess.STDOUT, start_new_session=True)
        with interrupts.spawning():
            svc = subprocess.Popen(py + ["fleet", "--config", str(cfg_path), "--speedup", str(speedup),
                                         "--out", str(run_dir), "--exit-at-goal", "--status-file", str(status)]
                                   + log_args,
                                   stdout=svc_log, stderr=subprocess.STDOUT, start_new_session=True)
        last = ""
        while svc.poll() is None:
            if emu.poll() is not None:
                log.error(f"the emulator exited early ({emu.returncode}):\n{_tail(out / 'emulator.log')}")
                return 1
            if time.monotonic() - t0 > START_TIMEOUT_S + 600 / speedup:
                log.error("the service did not reach the goal in time")
                return 1
            if not quiet:
                line = _progress_line(status, time.monotonic() - t0)
                if line != last:
                    _show(line)
                    last = line
            time.sleep(0.2)
        svc_rc = svc.returncode
        emu_rc = _stop(emu)
        if not quiet:
            _show(f"service exited {svc_rc} after {time.monotonic() - t0:.1f} s; reporting", end=True)
        if svc_rc != 0:
            log.error(f"the service failed:\n{_tail(out / 'service.log')}")
            return 1
        metrics, lines = _report(run_dir, out, emu_dir, emu_rc, time.monotonic() - t0, quiet)
        if not quiet:
            print("\n".join(lines))
            log.info(f"report in {out} (metrics.json, figures); run log {run_dir / 'run.jsonl'}, "
                     f"tlogs in {run_dir / 'tlogs'}")
        return 0 if metrics.get("reached_goal") else 1
    finally:
        with interrupts.spawning():  # a second Ctrl-C must not leave the emulator running
            if svc is not None and svc.poll() is None or emu is not None and emu.poll() is None:
                log.info("stopping the service (boats to HOLD) and the emulator")
            _stop(svc)  # first the service: it puts the boats in HOLD
            _stop(emu)
            emu_log.close()
            svc_log.close()


def _show(line: str, end: bool = False) -> None:
    """A progress line; ``end``: the last of them, left standing."""
    log.info(line, extra=logs.progress_extra())
    if end:
        logs.end_status()


def _progress_line(status: Path, wall_s: float) -> str:
    try:
        s = json.loads(status.read_text())
    except (OSError, ValueError):
        return f"starting emulator and service ({wall_s:.0f} s)"
    d = s.get("leader_to_goal_m")
    dist = f", leader {d:.0f} m from the goal" if isinstance(d, (int, float)) else ""
    steering = sum(1 for v in s.get("vessels", {}).values() if v.get("phase") in ("active", "station"))
    return f"{s.get('phase', '?')}, {steering} boats steered{dist}, t={s.get('vessel_s', 0):.0f} s"


def _report(run_dir: Path, out: Path, emu_dir: Path, emu_rc, wall_s: float, quiet: bool = False
            ) -> tuple[dict, list[str]]:
    """metrics.json and the figures in ``out``; the metrics and a short summary for the terminal."""
    from usvlink.record import read_run_log
    from usvlink.report import boat_names, compute_metrics, summary_lines, write_figures, write_metrics

    traj = read_run_log(run_dir / "run.jsonl")
    metrics = compute_metrics(traj)
    metrics["wall_s"] = round(wall_s, 1)
    emu = _emulator_summary(emu_dir)
    if emu is not None:
        metrics["emulator_contacts"] = emu.get("contacts_total")
        metrics["emulator"] = emu
    try:
        import numpy as np

        last = traj.positions[-1]
        err = np.linalg.norm(last[1:] - traj.slots[-1][1:], axis=1)
        metrics["final_slot_error_m"] = [None if not np.isfinite(e) else round(float(e), 3) for e in err]
    except (IndexError, ValueError):
        pass
    write_metrics(metrics, out)
    write_figures(traj, out, metrics, progress=None if quiet else _show)
    if not quiet:
        _show("figures drawn", end=True)
    lines = summary_lines(metrics, traj)
    lines.append(f"hull contacts the emulator saw: {metrics.get('emulator_contacts')}; wall time {wall_s:.0f} s")
    errs = metrics.get("final_slot_error_m")
    if errs:
        lines.append("final distance to slot: " + ", ".join(
            f"{name} {'-' if e is None else f'{e:.1f}'} m" for name, e in zip(boat_names(traj)[1:], errs)))
    return metrics, lines


def _emulator_summary(emu_dir: Path) -> dict | None:
    for name in ("emulator-summary.json", "summary.json"):
        p = emu_dir / name
        if p.is_file():
            try:
                return json.loads(p.read_text())
            except ValueError:
                return None
    return None
