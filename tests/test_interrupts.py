"""Ctrl-C ends every command promptly, at any moment, start-up included.

Each command runs as a real process in a process group of its own, as a shell's foreground job; at a
moment it reports (a line in its log, a file it writes), the whole group gets SIGINT, as a terminal's
Ctrl-C sends it. The command must then exit within EXIT_S with its status, leave no process behind,
and print no traceback. Waits are for events, with room for a loaded machine (LOADED_S)."""
from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import free_port
from usvlink.config import embedded_config_path
from usvlink.demo import demo_config

PY = [sys.executable, "-m", "usvlink.cli"]
LOADED_S = 120.0  # for a moment to come, on a machine with four busy processes beside the suite
EXIT_S = 15.0     # from Ctrl-C to exit: the service holds its boats within 2 s, the emulator then stops


def start(args: list[str], log: Path, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(PY + args, stdout=subprocess.DEVNULL, stderr=log.open("w"), cwd=cwd,
                            start_new_session=True)


def text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except FileNotFoundError:
        return ""


def wait_for(what: str, ready, proc: subprocess.Popen, timeout: float = LOADED_S) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        if proc.poll() is not None:
            raise AssertionError(f"the process exited ({proc.returncode}) before {what}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout:g} s")
        time.sleep(0.02)


def ctrl_c(proc: subprocess.Popen) -> int:
    """SIGINT to the process's group, as a terminal sends it; its exit status within EXIT_S."""
    os.killpg(proc.pid, signal.SIGINT)
    try:
        return proc.wait(EXIT_S)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise AssertionError(f"still running {EXIT_S:g} s after Ctrl-C") from None


def left_behind(marker: str) -> list[str]:
    """Processes whose command line names ``marker`` (a run folder of this test's own)."""
    time.sleep(0.2)  # reaped children leave the process table a moment after their parent's exit
    r = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True)
    return [line for line in r.stdout.splitlines() if marker in line and "ps -eo" not in line]


# `usvlink demo`: the moment, and what the service's log must say once it is stopped
DEMO_MOMENTS = {
    "spawning the emulator": (lambda out, err: (out / "emulator.log").exists(), None),
    "the service waiting for its boats": (lambda out, err: "waiting for vessels" in text(out / "service.log"),
                                          "stopped (SIGINT)"),
    "under way": (lambda out, err: "formation control starts" in text(out / "service.log"), "HOLD to usv0"),
}


@pytest.mark.parametrize("moment", list(DEMO_MOMENTS))
def test_demo_ends_on_ctrl_c_and_stops_its_children(tmp_path, moment):
    ready, said = DEMO_MOMENTS[moment]
    out, err = tmp_path / "demo", tmp_path / "demo.err"
    demo = start(["demo", "--out", str(out), "--speedup", "2"], err, tmp_path)
    wait_for(moment, lambda: ready(out, err), demo)
    assert ctrl_c(demo) == 130, text(err)
    assert not left_behind(str(out)), "the demo left a child running"
    assert "Traceback" not in text(err) and "interrupted" in text(err), text(err)
    if said is not None:  # the service was stopped (boats to HOLD), not killed; the emulator too
        assert said in text(out / "service.log"), text(out / "service.log")[-2000:]
        assert (out / "emulator" / "emulator-summary.json").is_file()


def test_demo_ends_on_ctrl_c_while_it_draws_its_figures(tmp_path):
    """The report after the run: `usvlink sim` draws the same figures, and is interrupted the same way."""
    err = tmp_path / "sim.err"
    sim = start(["sim", "--out", str(tmp_path / "sim")], err, tmp_path)
    wait_for("plotting", lambda: "plotting" in text(err), sim)
    assert ctrl_c(sim) == 130
    assert "Traceback" not in text(err)


@pytest.mark.parametrize("after_s", [0.0, 0.3, 1.0])
def test_every_command_ends_on_ctrl_c_during_its_start_up(tmp_path, after_s):
    """Signalled while Python is still importing (the earliest moments), a command ends at once: 130 from
    usvlink.cli.main (no traceback), 0 from a command's own handler, or, before main runs at all,
    Python's own exit on SIGINT (-2); never another error, never a hang."""
    cfg = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    commands = {
        "emulate": ["emulate", "--config", str(cfg), "--out", str(tmp_path / "emu")],
        "fleet": ["fleet", "--config", str(cfg), "--out", str(tmp_path / "run")],
        "sim": ["sim", "--out", str(tmp_path / "sim")],
    }
    if importlib.util.find_spec("aiohttp"):  # the view extra
        commands["view"] = ["view", "--config", str(cfg), "--http", "127.0.0.1:0"]
    for name, args in commands.items():
        err = tmp_path / f"{name}.err"
        proc = start(args, err, tmp_path)
        time.sleep(after_s)  # the moment itself is what varies here: no event marks an import
        rc = ctrl_c(proc)
        said = text(err)
        if said.startswith("Fatal Python error: init_import_site"):
            continue  # the interpreter's own start-up (its site module), before any of ours: it exits, 1
        if rc == -signal.SIGINT:  # Python's own exit on Ctrl-C (before usvlink.cli.main runs)
            assert "Traceback" not in said or said.rstrip().endswith("KeyboardInterrupt"), (name, said)
            continue
        assert rc in (0, 130), (name, rc, said)
        assert "Traceback" not in said, (name, said)


def test_fleet_ends_on_ctrl_c_while_it_waits_for_its_boats(tmp_path):
    """No boat answers: the start-up loop, with its Zenoh session open, ends at once with status 0."""
    cfg = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    err = tmp_path / "fleet.err"
    svc = start(["fleet", "--config", str(cfg), "--out", str(tmp_path / "run")], err, tmp_path)
    wait_for("the start-up report", lambda: "waiting for vessels" in text(err), svc)
    assert ctrl_c(svc) == 0, text(err)
    assert "stopped (SIGINT)" in text(err) and "Traceback" not in text(err)


def test_emulate_ends_on_ctrl_c_once_it_serves(tmp_path):
    port = free_port()
    err = tmp_path / "emu.err"
    emu = start(["emulate", "--boats", "2", "--base-port", str(port), "--out", str(tmp_path / "emu")], err, tmp_path)
    wait_for("its boats", lambda: "sysid 2" in text(err), emu)
    assert ctrl_c(emu) == 0, text(err)
    assert (tmp_path / "emu" / "emulator-summary.json").is_file()


def test_view_ends_on_ctrl_c_once_it_serves(tmp_path):
    pytest.importorskip("aiohttp")
    cfg = demo_config(embedded_config_path("fleet.yaml"), tmp_path / "fleet.yaml")
    err = tmp_path / "view.err"
    view = start(["view", "--config", str(cfg), "--http", "127.0.0.1:0"], err, tmp_path)
    wait_for("its address", lambda: "http://127.0.0.1:" in text(err), view)
    assert ctrl_c(view) == 0, text(err)


def test_campaign_ends_on_ctrl_c_with_its_workers(tmp_path):
    """A terminal's Ctrl-C reaches the campaign and its worker processes alike."""
    out = tmp_path / "campaign"
    err = tmp_path / "campaign.err"
    camp = start(["campaign", "--seeds", "40", "--size", "small", "--jobs", "2", "--planners", "safe",
                  "--out", str(out), "--no-figures"], err, tmp_path)
    wait_for("its first runs", lambda: "1/40" in text(err).replace("\r", "\n"), camp)
    assert ctrl_c(camp) == 130, text(err)[-2000:]
    assert "Traceback" not in text(err), text(err)[-3000:]
    r = subprocess.run(["ps", "-o", "pid,args", "-g", str(camp.pid)], capture_output=True, text=True)
    assert len(r.stdout.strip().splitlines()) <= 1, f"workers left: {r.stdout}"
