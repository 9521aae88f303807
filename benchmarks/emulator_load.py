"""Emulator load: (1) 100 boats streaming GLOBAL_POSITION_INT and ATTITUDE at 10 Hz in real
time, on one core: CPU % of the emulator process per boat; (2) the highest speed-up that 6
boats sustain with the same streams (every message on time in sim time).

Runs a real `usvlink emulate` process pinned to one core; this script is the client (one UDP
socket per boat, heartbeats at the vehicle clock, SET_MESSAGE_INTERVAL to 10 Hz) and counts
messages by their MAVLink 2 headers without decoding them (walking the frames of each
datagram), so it stays cheap.

    python benchmarks/emulator_load.py [--boats 100] [--seconds 5] [--windows 3] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from conftest import free_port_block  # noqa: E402  (the tests' loopback port helper)
from usvlink.mavlink.wire import mavlink as M, new_mav  # noqa: E402

GPI, ATT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE
CLK_TCK = os.sysconf("SC_CLK_TCK")
CORES = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else [0]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


class Fleet:
    """One UDP client socket per boat."""

    def __init__(self, base: int, n: int):
        self.mav = new_mav(255, 190)
        self.socks = []
        for i in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.connect(("127.0.0.1", base + i))
            s.setblocking(False)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.socks.append(s)

    def send_all(self, msg_factory) -> None:
        for i, s in enumerate(self.socks):
            m = msg_factory(i + 1)
            buf = m.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            try:
                s.send(buf)
            except OSError:
                pass

    def heartbeat(self) -> None:
        self.send_all(lambda sysid: M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))

    def set_rates(self, hz: float) -> None:
        for msgid in (GPI, ATT):
            self.send_all(lambda sysid, msgid=msgid: M.MAVLink_command_long_message(
                sysid, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msgid, 1e6 / hz, 0, 0, 0, 0, 0))

    def pump(self, seconds: float, hb_wall_period: float) -> dict:
        """Receive for `seconds` of wall time; per boat: GPI/ATT counts and GPI time_boot_ms span."""
        import selectors

        sel = selectors.DefaultSelector()
        for i, s in enumerate(self.socks):
            sel.register(s, selectors.EVENT_READ, i)
        n = len(self.socks)
        counts = {GPI: [0] * n, ATT: [0] * n}
        first = [None] * n
        last = [None] * n
        end = time.monotonic() + seconds
        next_hb = time.monotonic()
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if now >= next_hb:
                self.heartbeat()
                next_hb = now + hb_wall_period
            for key, _ in sel.select(min(0.05, end - now)):
                s, i = key.fileobj, key.data
                while True:
                    try:
                        data = s.recv(4096)
                    except BlockingIOError:
                        break
                    off = 0  # a datagram carries whole frames, several at a time
                    while off + 12 <= len(data) and data[off] == 0xFD:
                        msgid = data[off + 7] | data[off + 8] << 8 | data[off + 9] << 16
                        if msgid in counts:
                            counts[msgid][i] += 1
                            if msgid == GPI:
                                t = int.from_bytes(data[off + 10:off + 14].ljust(4, b"\0"), "little")
                                first[i] = t if first[i] is None else first[i]
                                last[i] = t
                        off += 12 + data[off + 1] + (13 if data[off + 2] & 1 else 0)
        sel.close()
        return {"counts": counts, "first": first, "last": last}

    def close(self) -> None:
        for s in self.socks:
            s.close()


def pin_client() -> None:
    """This client on the first core, the emulator on the last: they must not share one."""
    try:
        os.sched_setaffinity(0, {CORES[0]})
    except (AttributeError, OSError):
        pass


def start_emulator(n: int, base: int, speedup: float, control_port: int, pin: bool) -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-m", "usvlink.cli", "emulate", "--boats", str(n), "--base-port",
                             str(base), "--speedup", str(speedup), "--quiet", "--control-port", str(control_port)],
                            cwd=REPO, stderr=subprocess.PIPE)
    if pin:
        try:
            os.sched_setaffinity(proc.pid, {CORES[-1]})  # one core, not the client's
        except (AttributeError, OSError):
            pass
    return proc


def control(port: int, req: dict) -> dict:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.settimeout(3)
    s.sendto(json.dumps(req).encode(), ("127.0.0.1", port))
    try:
        return json.loads(s.recv(1 << 20))
    finally:
        s.close()


def wait_ready(port: int, n: int, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            st = control(port, {"cmd": "status"})
            if len(st["boats"]) == n and all(b["gps_fix"] for b in st["boats"]):
                return
        except (OSError, ValueError):
            pass
        time.sleep(0.2)
    raise RuntimeError("emulator did not come up")


def stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()


def progress(text: str) -> None:
    print(f"\r{text:<78}", end="", file=sys.stderr, flush=True)


class Running:
    """An emulator process with n boats, and this script's client fleet streaming at 10 Hz from it."""

    def __init__(self, n: int, pin: bool):
        self.base, self.cport = free_port_block(n), free_port_block(1)
        self.proc = start_emulator(n, self.base, 1.0, self.cport, pin)
        self.fleet = None
        try:
            wait_ready(self.cport, n)
            self.fleet = Fleet(self.base, n)
            self.fleet.heartbeat()
            self.fleet.set_rates(10.0)
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        if self.fleet:
            self.fleet.close()
        stop(self.proc)


def real_time_load(n: int, seconds: float, windows: int) -> dict:
    run = Running(n, pin=True)
    proc, fleet = run.proc, run.fleet
    try:
        fleet.pump(1.0, 1.0)  # settle
        cpu_pct, rates = [], []
        for w in range(windows):
            progress(f"real time, {n} boats: window {w + 1}/{windows}")
            c0, t0 = cpu_seconds(proc.pid), time.monotonic()
            r = fleet.pump(seconds, 1.0)
            c1, t1 = cpu_seconds(proc.pid), time.monotonic()
            cpu_pct.append(100.0 * (c1 - c0) / (t1 - t0))
            per_boat = [(r["counts"][GPI][i] + r["counts"][ATT][i]) / 2 / (t1 - t0) for i in range(n)]
            rates.append(statistics.median(per_boat))
        return {"boats": n, "cpu_percent_total_median": statistics.median(cpu_pct),
                "cpu_percent_per_boat_median": statistics.median(cpu_pct) / n,
                "stream_hz_per_boat_median": statistics.median(rates), "windows": windows, "window_s": seconds}
    finally:
        run.close()


def max_speedup(n: int, seconds: float, ladder: list[float], pin: bool) -> dict:
    """Raise the speed-up at runtime until 6 boats no longer get it: sim time must run at >= 95 % of
    the asked factor (a loop that falls behind slows the sim clock, as SITL does) with every 10 Hz
    message there in sim time."""
    run = Running(n, pin)
    proc, fleet, cport = run.proc, run.fleet, run.cport
    results = []
    best = None
    try:
        for s in ladder:
            progress(f"speed-up, {n} boats: x{s:g}")
            control(cport, {"cmd": "speedup", "value": s})
            fleet.pump(0.3, 1.0 / s)
            skipped0 = sum(b["telemetry_skipped"] for b in control(cport, {"cmd": "status"})["boats"])
            c0, t0 = cpu_seconds(proc.pid), time.monotonic()
            r = fleet.pump(seconds, 1.0 / s)  # GCS heartbeats at 1 Hz of vehicle time
            c1, t1 = cpu_seconds(proc.pid), time.monotonic()
            skipped = sum(b["telemetry_skipped"] for b in control(cport, {"cmd": "status"})["boats"]) - skipped0
            hz = []
            for i in range(n):
                if r["first"][i] is None or r["last"][i] == r["first"][i]:
                    hz.append(0.0)
                    continue
                span = (r["last"][i] - r["first"][i]) / 1000.0
                hz.append((r["counts"][GPI][i] - 1) / span)
            sim_rate = statistics.median(((r["last"][i] or 0) - (r["first"][i] or 0)) / 1000.0 / (t1 - t0)
                                         for i in range(n))
            row = {"speedup": s, "gpi_hz_sim_median": statistics.median(hz), "sim_s_per_wall_s": sim_rate,
                   "cpu_percent": 100.0 * (c1 - c0) / (t1 - t0), "skipped_by_emulator": skipped}
            results.append(row)
            ok = row["gpi_hz_sim_median"] >= 9.5 and row["sim_s_per_wall_s"] >= 0.95 * s
            if not ok:
                break
            best = s
        return {"boats": n, "max_sustained_speedup": best, "ladder": results, "window_s": seconds, "pinned": pin}
    finally:
        run.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--boats", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=5.0, help="wall seconds per measuring window")
    ap.add_argument("--windows", type=int, default=3)
    ap.add_argument("--speedup-boats", type=int, default=6)
    ap.add_argument("--ladder", default="5,10,20,50,100,150,200,300,500")
    ap.add_argument("--pin-speedup", action="store_true",
                    help="pin the emulator to one core for the speed-up ladder too (default: the OS schedules it)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    pin_client()
    load = real_time_load(a.boats, a.seconds, a.windows)
    speed = max_speedup(a.speedup_boats, max(2.0, a.seconds / 2), [float(x) for x in a.ladder.split(",")],
                        a.pin_speedup)
    print(file=sys.stderr)
    out = {"real_time": load, "speedup": speed}
    if a.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"real time, {load['boats']} boats at 10 Hz GLOBAL_POSITION_INT + ATTITUDE, one core:")
        print(f"  emulator CPU (median of {load['windows']} x {load['window_s']:g} s): "
              f"{load['cpu_percent_total_median']:.1f} % of a core = {load['cpu_percent_per_boat_median']:.3f} % per boat")
        print(f"  stream rate per boat (median): {load['stream_hz_per_boat_median']:.2f} Hz")
        print(f"speed-up, {speed['boats']} boats at 10 Hz (sim time){' pinned' if speed['pinned'] else ''}: "
              f"highest sustained (>= 95 % of messages) x{speed['max_sustained_speedup']}")
        print(f"  machine load average at the end: {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores")
        for row in speed["ladder"]:
            print(f"  x{row['speedup']:<5g} GPI {row['gpi_hz_sim_median']:5.2f} Hz sim, "
                  f"sim/wall {row['sim_s_per_wall_s']:7.1f}, CPU {row['cpu_percent']:5.1f} %, "
                  f"skipped by the emulator {row['skipped_by_emulator']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
