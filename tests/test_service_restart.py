"""Restarts that respect the operator (issue 14 item 8), with real `usvlink emulate` and `usvlink fleet`
processes over loopback: a boat the operator has armed in MANUAL before the service starts is reported
hands-off with its mode and never commanded (unless startup.take_armed), and a service started again
onto the same --out writes a run folder of its own."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import yaml

from conftest import REPO, free_port_block, stop_fleet_then_emulator
from emulator_harness import GcsClient, M, wait_for_boat

PY = [sys.executable, "-m", "usvlink.cli"]


def small_fleet(tmp_path: Path, base: int, **startup) -> Path:
    cfg = {
        "fleet": "restart",
        "origin": {"lat_deg": -35.363261, "lon_deg": 149.165230},
        "formation": {"shape": "line-abreast", "spacing_m": 6.0},
        "limits": {"leader_speed_mps": 1.0, "follower_max_speed_mps": 1.5, "max_turn_rate_dps": 60},
        "vessels": [{"id": f"usv{i}", "link": f"udpout:127.0.0.1:{base + i}", "sysid": i + 1,
                     "start": {"x_m": 0.0, "y_m": 6.0 * i - 6.0, "heading_deg": 0.0}} for i in range(3)],
        "mission": {"goal": {"x_m": 300.0, "y_m": 0.0}},
        "startup": {"wait_timeout_s": 30, **startup},
        "zenoh": {"enabled": False},
        "emulator": {"boot_delay_s": 0.2, "gps_fix_delay_s": 0.3, "ekf_origin_delay_s": 0.3},
    }
    p = tmp_path / "fleet.yaml"
    p.write_text(yaml.safe_dump(cfg))
    return p


def wait_status(path: Path, cond, what: str, proc, timeout: float = 40.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        assert proc.poll() is None, f"exited ({proc.returncode}) before {what}"
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        try:
            st = json.loads(path.read_text())
        except (OSError, ValueError):
            st = {}
        if st and cond(st):
            return st
        time.sleep(0.05)


def arm_in_manual(port: int, sysid: int) -> None:
    """The operator's ground station arms the boat in MANUAL (its boot mode)."""
    wait_for_boat(port)
    c = GcsClient(port, sysid=254, target=sysid)  # another GCS than the service (255)
    try:
        c.heartbeat()
        c.wait("GLOBAL_POSITION_INT", lambda m: m.lat != 0, timeout=10)
        end = time.monotonic() + 10
        while c.arm_ack().result != M.MAV_RESULT_ACCEPTED:
            assert time.monotonic() < end, "the boat never armed"
            time.sleep(0.2)
        c.wait("HEARTBEAT", lambda m: m.base_mode & 128 and m.custom_mode == 0, timeout=3)
    finally:
        c.close()


def boat_status(port: int, sysid: int):
    c = GcsClient(port, sysid=254, target=sysid)
    try:
        c.heartbeat()
        return c.wait("HEARTBEAT", lambda m: m.get_srcSystem() == sysid, timeout=3)
    finally:
        c.close()


def run_fleet_against(tmp_path: Path, take_armed: bool):
    base = free_port_block(3)
    cfg = small_fleet(tmp_path, base, take_armed=take_armed)
    emu = subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--speedup", "5", "--quiet",
                                 "--out", str(tmp_path / "emu")], stderr=subprocess.DEVNULL, cwd=REPO)
    svc = None
    try:
        arm_in_manual(base + 1, 2)
        status = tmp_path / "status.json"
        err = tmp_path / "svc.err"
        svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg), "--speedup", "5", "--out", str(tmp_path / "run"),
                                     "--status-file", str(status)], stderr=err.open("w"), cwd=REPO)
        st = wait_status(status, lambda s: s["state"] == "running" and s["ticks"] > 20, "formation control", svc)
        time.sleep(0.5)
        hb = boat_status(base + 1, 2)
        stop_fleet_then_emulator(svc, emu, err)
        return st, hb, err.read_text(), json.loads((tmp_path / "run" / "summary.json").read_text())
    finally:
        for p in (svc, emu):
            if p is not None and p.poll() is None:
                p.kill()


def test_a_boat_armed_in_manual_at_startup_is_hands_off_with_its_mode_and_never_commanded(tmp_path):
    st, hb, err, summary = run_fleet_against(tmp_path, take_armed=False)
    assert st["vessels"]["usv1"]["phase"] == "hands-off"
    assert st["vessels"]["usv0"]["phase"] == "active" and st["vessels"]["usv2"]["phase"] == "active"
    assert "usv1 hands-off: armed in MANUAL at start-up" in err
    assert summary["links"]["usv1"]["hands_off_reason"].startswith("armed in MANUAL at start-up")
    assert summary["links"]["usv1"]["velocity_targets"] == 0 and summary["links"]["usv1"]["heading_targets"] == 0
    assert hb.custom_mode == 0 and hb.base_mode & 128  # still the operator's: armed, MANUAL


def test_with_take_armed_the_boat_armed_in_manual_is_taken(tmp_path):
    st, hb, err, summary = run_fleet_against(tmp_path, take_armed=True)
    assert st["vessels"]["usv1"]["phase"] == "active"
    assert hb.custom_mode == 15  # GUIDED: taken, as configured


def test_a_restart_onto_the_same_out_writes_a_folder_of_its_own(tmp_path):
    """Two runs with one --out (no boat answers: start-up gives up after 0.5 s): the first run's files
    stay as they were, the second run's go to OUT-2, and the service says where."""
    base = free_port_block(3)
    cfg = small_fleet(tmp_path, base, wait_timeout_s=0.5)
    out = tmp_path / "runs" / "fleet"

    def run():
        return subprocess.run(PY + ["fleet", "--config", str(cfg), "--out", str(out)], capture_output=True,
                              text=True, timeout=60, cwd=REPO)

    first = run()
    assert first.returncode == 1 and (out / "summary.json").exists(), first.stderr
    before = (out / "summary.json").read_text()
    second = run()
    assert second.returncode == 1, second.stderr
    assert (out / "summary.json").read_text() == before
    again = out.with_name("fleet-2")
    assert (again / "summary.json").exists()
    assert f"{out} holds an earlier run; this run's folder is {again}" in second.stderr
    assert f"run folder {again}" in second.stderr
    third = run()
    assert (out.with_name("fleet-3") / "summary.json").exists(), third.stderr
