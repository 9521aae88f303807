"""`usvlink view` end to end, in a real headless Chromium (Debian's, driven by Playwright): the
emulator, the service and the view as real processes on loopback, the page live (the demo's six
boats and three obstacles, a bus obstacle, the boats moving) and then the replay of that run.
Also the command's own errors (extra missing, bad arguments, address in use)."""
from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import stop_fleet_then_emulator
from usvlink.demo import demo_config

REPO = Path(__file__).resolve().parents[1]
PY = [sys.executable, "-m", "usvlink.cli"]
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SPEEDUP = "3"
LOADED_S = 240  # what a busy 2-core machine may take to bring six boats under control, in wall seconds


def browser_or_skip():
    """Playwright's sync API and Debian's chromium; in CI (CI=true) their absence is a failure."""
    problem = None
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        problem = "Python Playwright is not installed (pip install -e '.[test]')"
    if problem is None and not os.access(CHROMIUM, os.X_OK):
        problem = f"no {CHROMIUM} (apt-get install -y chromium); the view's browser test needs it"
    if problem:
        if os.environ.get("CI") == "true":
            pytest.fail(problem)
        pytest.skip("NOT TESTED: " + problem)
    return sync_playwright


def wait_for_url(stderr: Path, proc: subprocess.Popen, timeout_s: float = 60) -> str:
    """The address `usvlink view` says it serves on (its first stderr line)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = re.search(r"http://\S+/", stderr.read_text())
        if m:
            return m.group(0)
        assert proc.poll() is None, f"usvlink view exited {proc.returncode}: {stderr.read_text()}"
        time.sleep(0.05)
    raise AssertionError(f"usvlink view said no address in {timeout_s} s: {stderr.read_text()}")


def start_view(args: list, tmp: Path, name: str) -> tuple[subprocess.Popen, str]:
    err = tmp / f"{name}.err"
    proc = subprocess.Popen(PY + ["view", "--http", "127.0.0.1:0"] + args, stdout=subprocess.DEVNULL,
                            stderr=err.open("w"), cwd=REPO)
    return proc, wait_for_url(err, proc)


def stop(proc: subprocess.Popen) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            return proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            raise AssertionError("the process did not stop within 20 s of SIGINT")
    return proc.returncode


POSITIONS = "() => Object.fromEntries([...document.querySelectorAll('g.vessel')].map(g => [g.dataset.vessel, [+g.dataset.x, +g.dataset.y]]))"
MOVED = """first => [...document.querySelectorAll('g.vessel')].some(g => {
  const p = first[g.dataset.vessel]; return p && Math.hypot(+g.dataset.x - p[0], +g.dataset.y - p[1]) > 1.0; })"""


def test_the_live_page_shows_the_fleet_moving_and_replays_the_run(tmp_path):
    sync_playwright = browser_or_skip()
    cfg = demo_config(REPO / "configs" / "fleet.yaml", tmp_path / "fleet.yaml")
    run_dir = tmp_path / "run"
    procs = []
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--speedup", SPEEDUP, "--quiet",
                                 "--out", str(tmp_path / "emu")], cwd=REPO, stdout=subprocess.DEVNULL,
                           stderr=(tmp_path / "emu.err").open("w"))
    svc_err = tmp_path / "svc.err"
    svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg), "--speedup", SPEEDUP, "--out", str(run_dir)],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=svc_err.open("w"))
    procs += [svc, emu]
    try:
        view, url = start_view(["--config", str(cfg)], tmp_path, "view")
        procs.append(view)
        with sync_playwright() as pw:
            browser = pw.chromium.launch_persistent_context(
                str(tmp_path / "chromium-profile"), executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS,
                viewport={"width": 1280, "height": 760})
            page = browser.new_page()
            errors = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_function("document.querySelectorAll('g.obstacle[data-source=config]').length === 3")
            # every boat drawn and steered: the service's states and statuses reached the page
            page.wait_for_function("""() => { const g = [...document.querySelectorAll('g.vessel')];
                return g.length === 6 && g.every(e => e.dataset.phase === 'steered'); }""", timeout=LOADED_S * 1000)
            ids = page.eval_on_selector_all("g.vessel", "els => els.map(e => e.dataset.vessel)")
            assert ids == [f"usv{i}" for i in range(6)]
            assert page.locator("g.vessel.leader").get_attribute("data-vessel") == "usv0"
            first = page.evaluate(POSITIONS)
            page.wait_for_function(MOVED, arg=first, timeout=60_000)  # it updates as they move
            assert page.evaluate(POSITIONS) != first
            # slots from the statuses, the latest events, a row per vessel with its phase and link age
            page.wait_for_function("document.querySelectorAll('circle[data-slot]').length >= 5", timeout=30_000)
            page.wait_for_function("document.querySelectorAll('#events li').length > 0", timeout=30_000)
            row = page.locator("tr[data-vessel-row=usv3]").inner_text()
            assert "steered" in row and "GUIDED" in row and re.search(r"\d\.\d\d s", row), row
            assert page.locator("#scale").get_attribute("data-metres")
            # an obstacle from the bus, with its source, as any participant would see it (40 m north of the
            # start, off the route: on it, a loaded machine's slower fleet could be under it, and it is refused)
            r = subprocess.run(PY + ["obstacle", "add", "--config", str(cfg), "--lat", "-35.36290",
                                     "--lon", "149.16512", "--radius-m", "2", "--ttl-s", "300", "--source", "radar",
                                     "--id", "t1"], cwd=REPO, capture_output=True, text=True, timeout=120)
            assert r.returncode == 0, r.stderr
            page.wait_for_selector("g.obstacle[data-obstacle='radar/t1']", timeout=30_000)
            page.wait_for_function("document.querySelectorAll('g.obstacle circle.margin').length === 4")
            page.wait_for_function(MOVED, arg=page.evaluate(POSITIONS), timeout=60_000)
            page.screenshot(path=str(tmp_path / "view-live.png"))
            if os.environ.get("USVLINK_UPDATE_SCREENSHOT"):  # the README's picture, when asked for
                page.screenshot(path=str(REPO / "docs" / "img" / "view.png"))
            assert errors == []
            assert stop(view) == 0
            stop_fleet_then_emulator(svc, emu, svc_err)
            # the control loop took the picture samples of nobody and dropped nothing
            bus = json.loads((run_dir / "summary.json").read_text())["bus"]
            assert bus.get("dropped", 0) == 0, bus

            # the same page replays the run from its folder
            replay, url = start_view([str(run_dir), "--speed", "4"], tmp_path, "replay")
            procs.append(replay)
            page.goto(url)
            page.wait_for_function("document.querySelectorAll('g.vessel').length === 6", timeout=60_000)
            page.wait_for_function("document.getElementById('clock').textContent.startsWith('replay t =')")
            assert page.locator("g.obstacle[data-source=config]").count() == 3
            first = page.evaluate(POSITIONS)
            page.wait_for_function(MOVED, arg=first, timeout=60_000)
            page.screenshot(path=str(tmp_path / "view-replay.png"))
            assert errors == []
            browser.close()
        assert stop(replay) == 0
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def run_view(*args, env=None, code="") -> subprocess.CompletedProcess:
    prog = code + "import sys; from usvlink.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", prog, "view", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60, env=env)


def test_without_the_view_extra_it_says_so_in_one_line():
    r = run_view("--config", "configs/fleet.yaml", code="import sys; sys.modules['aiohttp'] = None; ")
    assert r.returncode == 2
    assert r.stderr.strip() == "usvlink view: needs the view extra (aiohttp): pip install 'usvlink[view]'"


@pytest.mark.parametrize("args, field", [
    ((), "--config"),
    (("--config", "configs/fleet.yaml", "--http", "localhost"), "--http"),
    (("--replay", "no/such/run"), "--replay"),
    (("--replay", "tests/data", "--speed", "0"), "--speed"),
])
def test_bad_arguments_name_the_field_and_exit_2(args, field):
    r = run_view(*args)
    assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_a_taken_http_port_is_its_own_error(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        r = run_view("--config", "configs/fleet.yaml", "--http", f"127.0.0.1:{port}")
    assert r.returncode == 2 and "in use" in r.stderr and "config error" not in r.stderr, r.stderr


def test_a_file_that_is_no_run_log_is_refused(tmp_path):
    bad = tmp_path / "run.jsonl"
    bad.write_text('{"kind": "step"}\n')
    r = run_view("--replay", str(tmp_path))
    assert r.returncode == 2 and "not a readable run log" in r.stderr, r.stderr
