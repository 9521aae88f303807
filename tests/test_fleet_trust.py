"""What `usvlink fleet` believes, tried with real processes and sockets as an attacker or an unlucky
operator would (issue 14 items 3 and 4): the emulator killed with -9 and started again (a reboot of
every autopilot), a spoofed HEARTBEAT and GLOBAL_POSITION_INT from another address on a udpin link,
and a broadcast COMMAND_LONG disarm against signed boats."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import yaml

from conftest import REPO, free_port_block, stop_fleet_then_emulator
from emulator_harness import GcsClient, M
from test_service_restart import PY, small_fleet, wait_status
from usvlink.mavlink.wire import new_mav

IDS = ("usv0", "usv1", "usv2")


def emulate(cfg: Path, out: Path) -> subprocess.Popen:
    return subprocess.Popen(PY + ["emulate", "--config", str(cfg), "--speedup", "5", "--quiet", "--out", str(out)],
                            stderr=subprocess.DEVNULL, cwd=REPO)


def fleet(cfg: Path, tmp_path: Path) -> tuple[subprocess.Popen, Path, Path]:
    status, err = tmp_path / "status.json", tmp_path / "svc.err"
    svc = subprocess.Popen(PY + ["fleet", "--config", str(cfg), "--speedup", "5", "--out", str(tmp_path / "run"),
                                 "--status-file", str(status)], stderr=err.open("w"), cwd=REPO)
    return svc, status, err


def running(st: dict) -> bool:
    return st["state"] == "running" and st["ticks"] > 20 and all(v["phase"] == "active" for v in st["vessels"].values())


def kill_and_restart(tmp_path: Path, rejoin: bool) -> tuple[str, dict]:
    base = free_port_block(3)
    cfg = small_fleet(tmp_path, base, rejoin_after_reboot=rejoin)
    emu = emulate(cfg, tmp_path / "emu1")
    svc, status, err = fleet(cfg, tmp_path)
    emu2 = None
    try:
        wait_status(status, running, "formation control", svc)
        emu.send_signal(signal.SIGKILL)  # every autopilot dies at once, under way
        emu.wait(10)
        wait_status(status, lambda s: not any(v["fresh"] for v in s["vessels"].values()), "stale vessels", svc)
        emu2 = emulate(cfg, tmp_path / "emu2")  # and boots again
        if rejoin:
            wait_status(status, lambda s: running(s) and all(v["fresh"] for v in s["vessels"].values())
                        and err.read_text().count("starting it up again") == 3, "rejoined", svc, timeout=60)
        else:
            wait_status(status, lambda s: all(v["phase"] == "hands-off" for v in s["vessels"].values()),
                        "hands-off", svc)
        st = json.loads(status.read_text())
        stop_fleet_then_emulator(svc, emu2, err)
        return err.read_text(), st
    finally:
        for p in (svc, emu, emu2):
            if p is not None and p.poll() is None:
                p.kill()


def test_emulator_killed_and_restarted_every_boat_is_named_rebooted_and_hands_off(tmp_path):
    text, st = kill_and_restart(tmp_path, rejoin=False)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    for vid in IDS:
        assert f"{vid} rebooted (its clock went back from " in text, text[-3000:]
        assert summary["links"][vid]["hands_off_reason"] == "its autopilot rebooted (startup.rejoin_after_reboot: false)"
    assert "by another hand" not in text  # a reboot is not the operator


def test_with_rejoin_after_reboot_the_rebooted_boats_start_up_again_and_rejoin(tmp_path):
    text, st = kill_and_restart(tmp_path, rejoin=True)
    assert all(v["phase"] == "active" and v["mode"] == "GUIDED" for v in st["vessels"].values())
    for vid in IDS:
        assert f"{vid} rebooted (its clock went back from " in text
        assert f"{vid} starting it up again to rejoin" in text
    assert "hands-off" not in text


def test_spoofed_heartbeat_and_position_from_another_address_on_a_udpin_link_change_nothing(tmp_path):
    base = free_port_block(3)
    cfg = small_fleet(tmp_path, base)
    data = yaml.safe_load(cfg.read_text())
    for v in data["vessels"]:  # the service listens; the emulator's boats send to it
        v["link"] = v["link"].replace("udpout:", "udpin:")
    cfg.write_text(yaml.safe_dump(data))
    emu = emulate(cfg, tmp_path / "emu")
    svc, status, err = fleet(cfg, tmp_path)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    spoof.settimeout(0.2)
    try:
        wait_status(status, running, "formation control", svc)
        mav = new_mav(2, 1)  # usv1's autopilot, as far as the bytes say
        for _ in range(20):
            for msg in (mav.heartbeat_encode(11, 3, 1 | 8 | 128, 4, 4),  # HOLD
                        mav.global_position_int_encode(10_000_000, -353630000, 1491650000, 0, 0, 0, 0, 0, 0)):
                spoof.sendto(msg.pack(mav), ("127.0.0.1", base + 1))
                mav.seq = (mav.seq + 1) % 256
            spoof.sendto(b"\x00", ("127.0.0.1", base + 1))  # and junk, which pymavlink's udpin would answer
            time.sleep(0.05)
        st = wait_status(status, lambda s: s["vessels"]["usv1"]["foreign"] >= 60, "the spoofs counted", svc)
        assert all(v["phase"] == "active" for v in st["vessels"].values())
        assert st["vessels"]["usv0"]["foreign"] == 0
        got = b""
        try:
            got = spoof.recv(65535)
        except socket.timeout:
            pass
        assert not got, "the service answered the spoofer"
        stop_fleet_then_emulator(svc, emu, err)
    finally:
        spoof.close()
        for p in (svc, emu):
            if p.poll() is None:
                p.kill()
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["links"]["usv1"]["foreign_datagrams"] >= 60
    assert summary["links"]["usv1"]["phase"] == "active"
    assert "hands-off" not in err.read_text()


def test_a_broadcast_disarm_against_signed_boats_changes_nothing(tmp_path):
    base = free_port_block(3)
    cfg = small_fleet(tmp_path, base)
    key = tmp_path / "mavlink.key"
    key.write_text(os.urandom(32).hex())
    data = yaml.safe_load(cfg.read_text())
    data["mavlink"] = {"signing_key_file": str(key)}
    cfg.write_text(yaml.safe_dump(data))
    emu = emulate(cfg, tmp_path / "emu")
    svc, status, err = fleet(cfg, tmp_path)
    try:
        wait_status(status, running, "formation control", svc)
        for i in range(3):
            attacker = GcsClient(base + i, sysid=255, compid=190)  # even as SYSID_MYGCS
            for _ in range(5):
                attacker.send(M.MAVLink_command_long_message(0, 0, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                             0, 0, 0, 0, 0, 0, 0))
            assert not attacker.collect(0.3), "an unsigned sender got an answer"
            attacker.close()
        st = wait_status(status, lambda s: s["ticks"] > 60, "more ticks", svc)
        assert all(v["phase"] == "active" for v in st["vessels"].values())
        stop_fleet_then_emulator(svc, emu, err)
    finally:
        for p in (svc, emu):
            if p.poll() is None:
                p.kill()
    assert "hands-off" not in err.read_text()
    emu_summary = json.loads((tmp_path / "emu" / "emulator-summary.json").read_text())
    assert all(b["link"]["signing_rejected"] >= 5 for b in emu_summary["boats"])
