"""Logging of fleet, emulate and demo: text as before, or one JSON object per line with the events'
vessel and reason as fields; progress in place only on a terminal; --log-level."""
from __future__ import annotations

import io
import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import free_port_block
from usvlink import logs
from usvlink.demo import demo_config
from usvlink.recorder import Recorder
from usvlink.vessel_rules import VesselRules

REPO = Path(__file__).resolve().parents[1]
PY = [sys.executable, "-m", "usvlink.cli"]


class Terminal(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture
def restore_logging():
    log = logging.getLogger("usvlink")
    saved = log.handlers[:], log.level, log.propagate
    yield
    log.handlers, log.level, log.propagate = saved[0], saved[1], saved[2]


def test_text_events_read_as_before_and_progress_is_a_plain_line_off_a_terminal(tmp_path, restore_logging):
    out = io.StringIO()
    logs.setup("fleet", stream=out)
    rec = Recorder(tmp_path)
    rec.event(12.34, "hands-off: left GUIDED for MANUAL", "usv1", reason="left GUIDED for MANUAL")
    rec.progress("t=   12.3 s  underway")
    rec.event(13.0, "all vessels ready")
    rec.end_progress()
    assert out.getvalue() == ("usvlink fleet: [    12.3 s] usv1 hands-off: left GUIDED for MANUAL\n"
                              "usvlink fleet: t=   12.3 s  underway\n"
                              "usvlink fleet: [    13.0 s] all vessels ready\n")


def test_on_a_terminal_progress_is_rewritten_in_place_and_cleared_before_other_lines(tmp_path, restore_logging):
    out = Terminal()
    logs.setup("fleet", stream=out)
    assert logs.progress_in_place()
    rec = Recorder(tmp_path)
    rec.progress("one")
    rec.progress("two")
    rec.event(1.0, "news", "usv2")
    rec.progress("three")
    rec.end_progress()
    assert out.getvalue() == ("\r\033[Kusvlink fleet: one\r\033[Kusvlink fleet: two\r\033[K"
                              "usvlink fleet: [     1.0 s] usv2 news\n\r\033[Kusvlink fleet: three\n")


def test_json_lines_keep_vessel_reason_and_clock_as_fields(tmp_path, restore_logging):
    out = io.StringIO()
    logs.setup("fleet", json_lines=True, stream=out)
    rules = VesselRules("usv3")
    decisions = rules.hands_off("left GUIDED for MANUAL")
    (event,) = [d for d in decisions if d.kind == "event"]
    rec = Recorder(tmp_path)
    rec.event(5.0, event.value, "usv3", reason=event.reason)
    rec.progress("t=5 s", t_s=5.0)
    logging.getLogger("usvlink.fleet").error("boom", exc_info=ValueError("bad"))
    lines = [json.loads(x) for x in out.getvalue().splitlines()]
    assert len(lines) == 3 and "\r" not in out.getvalue()
    e, p, err = lines
    assert e["message"] == "hands-off: left GUIDED for MANUAL; never commanded again, now an obstacle"
    assert (e["vessel"], e["reason"], e["t_s"], e["kind"], e["level"]) == ("usv3", "left GUIDED for MANUAL", 5.0,
                                                                           "event", "info")
    assert e["logger"] == "usvlink.fleet" and isinstance(e["time"], float)
    assert p["kind"] == "progress" and p["t_s"] == 5.0
    assert err["level"] == "error" and "ValueError: bad" in err["exception"]
    assert rec.summary.events[0]["reason"] == "left GUIDED for MANUAL"  # and the run log keeps it too


def test_log_level_and_quiet_filter(tmp_path, restore_logging):
    out = io.StringIO()
    logs.setup("fleet", level="warning", stream=out)
    rec = Recorder(tmp_path)
    assert rec.quiet  # nothing to make progress lines for
    rec.event(1.0, "info-level news")
    logging.getLogger("usvlink.emulate").warning("CONTACT")
    assert out.getvalue() == "usvlink fleet: warning: CONTACT\n"
    out2 = io.StringIO()
    logs.setup("fleet", level="debug", quiet=True, stream=out2)
    logging.getLogger("usvlink.fleet").info("hidden")
    assert out2.getvalue() == ""


def test_emulate_writes_no_carriage_returns_to_a_log_and_json_when_asked(tmp_path):
    base = ["emulate", "--boats", "2", "--base-port", str(free_port_block(2)), "--duration", "2", "--speedup", "10"]
    text = subprocess.run(PY + base, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert text.returncode == 0, text.stderr
    assert "\r" not in text.stderr and "usvlink emulate: sim " in text.stderr and "stopped at sim" in text.stderr
    js = subprocess.run(PY + base + ["--log-json"], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert js.returncode == 0, js.stderr
    records = [json.loads(x) for x in js.stderr.splitlines()]
    assert {r["logger"] for r in records} == {"usvlink.emulate"}
    assert [r["vessel"] for r in records if "sysid" in r["message"]] == ["boat1", "boat2"]
    quiet = subprocess.run(PY + base + ["--log-level", "warning"], cwd=REPO, capture_output=True, text=True,
                           timeout=120)
    assert quiet.returncode == 0 and quiet.stderr == ""


def test_fleet_logs_json_events_with_vessel_and_reason(tmp_path):
    cfg = demo_config(REPO / "configs" / "fleet.yaml", tmp_path / "fleet.yaml")
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--speedup", "5", "--quiet"], cwd=REPO,
                           stderr=subprocess.DEVNULL)
    try:
        r = subprocess.run(PY + ["fleet", "--config", str(cfg), "--speedup", "5", "--max-duration-s", "10",
                                 "--out", str(tmp_path / "run"), "--log-json"], cwd=REPO, capture_output=True,
                           text=True, timeout=240)
    finally:
        emu.terminate()
        emu.wait(30)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "\r" not in r.stderr
    records = [json.loads(x) for x in r.stderr.splitlines()]  # every line one JSON object
    events = [x for x in records if x.get("kind") == "event"]
    guided = [x["vessel"] for x in events if x["message"].startswith("in GUIDED")]
    assert sorted(guided) == [f"usv{i}" for i in range(6)]
    stopping = [x for x in events if x["message"].startswith("stopping")]
    assert stopping and stopping[0]["reason"] == "max duration"
    assert any(x.get("kind") == "progress" for x in records)
    assert records[-1]["message"].startswith("stopped (max duration)") and records[-1]["reason"] == "max duration"


def test_the_start_up_report_quotes_a_refusal_to_arm_never_the_success_text():
    from usvlink.links import arming_refusal

    assert arming_refusal(["PreArm: Throttle below failsafe", "Throttle armed"]) == "PreArm: Throttle below failsafe"
    assert arming_refusal(["Arm: EKF not ready", "PreArm: GPS 1: Bad fix"]) == "PreArm: GPS 1: Bad fix"
    assert arming_refusal(["Throttle armed", "Throttle disarmed", "EKF3 IMU0 is using GPS"]) == ""


def test_the_handler_writes_to_stderr_as_it_is_at_each_record(restore_logging, monkeypatch):
    first, later = io.StringIO(), io.StringIO()
    monkeypatch.setattr(sys, "stderr", first)
    logs.setup("fleet")  # as `usvlink.cli.main` run in-process does, under one stderr ...
    monkeypatch.setattr(sys, "stderr", later)
    logging.getLogger("usvlink.fleet").warning("later")  # ... and a record under another
    assert first.getvalue() == "" and later.getvalue() == "usvlink fleet: warning: later\n"


def test_demo_logs_json_lines_and_gives_its_children_the_same(tmp_path):
    """Interrupted once the service reports: the demo's own records and its children's logs are JSON lines."""
    import signal
    import time

    out = tmp_path / "demo"
    demo = subprocess.Popen(PY + ["demo", "--out", str(out), "--log-json"], cwd=REPO, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while not ((out / "status.json").exists() and (out / "service.log").stat().st_size > 0):
            assert demo.poll() is None and time.monotonic() < deadline, "the demo's service never reported"
            time.sleep(0.1)
        demo.send_signal(signal.SIGINT)
        _, err = demo.communicate(timeout=120)
    finally:
        if demo.poll() is None:
            demo.kill()
            demo.wait()
    records = [json.loads(x) for x in err.splitlines()]
    assert {r["logger"] for r in records} == {"usvlink.demo"} and "\r" not in err
    assert records[-1]["level"] == "warning" and records[-1]["message"].startswith("interrupted")
    service = [json.loads(x) for x in (out / "service.log").read_text().splitlines()]
    assert service and all(r["logger"].startswith("usvlink") for r in service)
