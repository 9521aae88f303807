"""A plain pymavlink ground-station client over real loopback sockets, for the emulator tests.

It owns its socket and encodes with pymavlink (the same bytes a real client
sends); it never imports the emulator, so what it sees is what any client sees.
"""
from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

from conftest import REPO
from usvlink.mavlink.wire import FrameParser, mavlink, new_mav, signing_timestamp

M = mavlink


class GcsClient:
    def __init__(self, port: int, sysid: int = 255, compid: int = 190, tcp: bool = False,
                 key: bytes | None = None, target: int = 1):
        self.target = target
        self.tcp = tcp
        if tcp:
            self.sock = socket.create_connection(("127.0.0.1", port), timeout=5)
        else:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.connect(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = new_mav(sysid, compid)
        self.parser = FrameParser(self.mav)
        self.inbox: list = []
        if key is not None:
            self.sign_with(key)

    def sign_with(self, key: bytes | None) -> None:
        sig = self.mav.signing
        if key is None:
            sig.secret_key = None
            sig.sign_outgoing = False
            return
        sig.secret_key = key
        sig.sign_outgoing = True
        sig.link_id = 1
        sig.timestamp = signing_timestamp(time.time())
        sig.allow_unsigned_callback = lambda mav, msgid: True  # we read the boat's messages either way

    def close(self) -> None:
        self.sock.close()

    # ---------------------------------------------------------- sending

    def send(self, msg) -> None:
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.send_raw(buf)

    def send_raw(self, data: bytes) -> None:
        if self.tcp:
            self.sock.sendall(data)
        else:
            self.sock.send(data)

    def heartbeat(self) -> None:
        self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3))

    def command(self, command: int, *params: float, target: int | None = None):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(M.MAVLink_command_long_message(self.target if target is None else target, 1, command, 0, *p))

    def command_ack(self, command: int, *params: float, timeout: float = 3.0):
        self.drain()
        self.command(command, *params)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout=timeout)

    def set_mode_ack(self, mode: int, timeout: float = 3.0):
        return self.command_ack(M.MAV_CMD_DO_SET_MODE, 1, mode, timeout=timeout)

    def arm_ack(self, arm: bool = True, force: bool = False, timeout: float = 3.0):
        return self.command_ack(M.MAV_CMD_COMPONENT_ARM_DISARM, 1 if arm else 0, 21196 if force else 0, timeout=timeout)

    def set_interval(self, msgid: int, hz: float):
        return self.command_ack(M.MAV_CMD_SET_MESSAGE_INTERVAL, msgid, 1e6 / hz)

    def velocity(self, vn: float, ve: float, mask: int = 3559, yaw: float = 0.0, yaw_rate: float = 0.0) -> None:
        self.send(M.MAVLink_set_position_target_global_int_message(
            0, self.target, 1, M.MAV_FRAME_GLOBAL_INT, mask, 0, 0, 0, vn, ve, 0, 0, 0, 0, yaw, yaw_rate))

    def goto(self, lat_e7: int, lon_e7: int, mask: int = 3580) -> None:
        self.send(M.MAVLink_set_position_target_global_int_message(
            0, self.target, 1, M.MAV_FRAME_GLOBAL_INT, mask, lat_e7, lon_e7, 0, 0, 0, 0, 0, 0, 0, 0, 0))

    # ---------------------------------------------------------- receiving

    def poll(self, timeout: float = 0.05) -> list:
        self.sock.settimeout(timeout)
        got = []
        try:
            while True:
                data = self.sock.recv(65536)
                if not data:
                    break
                got += self.parser.parse_stream(data) if self.tcp else self.parser.parse_datagram(data)
                self.sock.settimeout(0.0)
        except (BlockingIOError, socket.timeout):
            pass
        except OSError:
            pass
        self.inbox += got
        return got

    def drain(self) -> None:
        self.poll(0.0)
        self.inbox.clear()

    def wait(self, mtype: str, cond=lambda m: True, timeout: float = 3.0, keep: bool = False):
        """The first message of this type (from the inbox, then arriving) that meets cond; AssertionError if none.
        Older messages of the same type are dropped with it, so the next wait sees only newer ones."""
        deadline = time.monotonic() + timeout
        while True:
            for i, m in enumerate(self.inbox):
                if m.get_type() == mtype and cond(m):
                    if not keep:  # drop it and the older ones of its type; keep the rest to look at
                        self.inbox = [x for x in self.inbox[:i] if x.get_type() != mtype] + self.inbox[i + 1:]
                    return m
            if time.monotonic() > deadline:
                raise AssertionError(f"no {mtype} within {timeout} s")
            self.inbox = self.inbox[-2000:]
            self.poll(0.05)

    def collect(self, seconds: float) -> list:
        """The inbox plus everything arriving for `seconds`; empties the inbox (drain() first for only new ones)."""
        self.poll(0.0)
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.poll(0.05)
        out, self.inbox = self.inbox, []
        return out

    def texts(self, msgs=None) -> list[str]:
        return statustexts(self.inbox if msgs is None else msgs)


def statustexts(msgs) -> list[str]:
    """STATUSTEXT strings, chunked ones (same non-zero id) joined in chunk order."""
    out: list[str] = []
    chunks: dict[int, list] = {}
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        text = m.text.decode() if isinstance(m.text, bytes) else m.text
        mid = getattr(m, "id", 0)
        if not mid:
            out.append(text)
            continue
        parts = chunks.setdefault(mid, [])
        parts.append((m.chunk_seq, text))
        if len(text) < 50:  # the last chunk
            out.append("".join(t for _, t in sorted(parts)))
            del chunks[mid]
    out += ["".join(t for _, t in sorted(p)) for p in chunks.values()]
    return out


def wait_for_boat(port: int, timeout: float = 15.0, tcp: bool = False, sysid: int = 250) -> None:
    """Block until a boat answers on 127.0.0.1:port (a started emulator process is up)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            c = GcsClient(port, sysid=sysid, tcp=tcp)
        except OSError:
            if time.monotonic() > deadline:
                raise AssertionError(f"nothing listens on {port}")
            time.sleep(0.1)
            continue
        try:
            while True:
                try:
                    c.heartbeat()
                except OSError:
                    pass
                if any(m.get_type() == "HEARTBEAT" for m in c.poll(0.2)):
                    return
                if time.monotonic() > deadline:
                    raise AssertionError(f"no boat answered on {port} within {timeout} s")
        finally:
            c.close()



def start_emulator(*args: str, out=None) -> subprocess.Popen:
    """`usvlink emulate ARGS` as a user starts it (stderr kept for the exit check)."""
    cmd = [sys.executable, "-m", "usvlink.cli", "emulate", *args]
    if out is not None:
        cmd += ["--out", str(out)]
    return subprocess.Popen(cmd, cwd=REPO, stderr=subprocess.PIPE, text=True)


def stop_emulator(proc: subprocess.Popen, sig=signal.SIGTERM) -> str:
    """Signal it, expect a clean exit (code 0) within 10 s; its stderr."""
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    assert proc.returncode == 0, err
    return err


def timed_collect(clients: list[GcsClient], seconds: float) -> list[tuple[float, int, object]]:
    """(arrival time, client index, message) of everything the clients' UDP sockets receive for
    `seconds`, for telemetry timing, not content. The time is the kernel's receive stamp
    (SO_TIMESTAMPNS, wall clock): on loopback, when the boat sent it, however late this reader (on a
    loaded machine, or waiting for the GIL beside an in-process emulator) gets to the socket."""
    import selectors
    import struct

    so_timestampns = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux's value where Python does not name it
    sel = selectors.DefaultSelector()
    for i, c in enumerate(clients):
        c.sock.setblocking(False)
        c.sock.setsockopt(socket.SOL_SOCKET, so_timestampns, 1)
        sel.register(c.sock, selectors.EVENT_READ, i)
    out = []
    end = time.monotonic() + seconds
    try:
        while (left := end - time.monotonic()) > 0:
            for key, _ in sel.select(left):
                c, i = clients[key.data], key.data
                while True:
                    try:
                        data, anc, _, _ = c.sock.recvmsg(65536, socket.CMSG_SPACE(16))
                    except (BlockingIOError, InterruptedError):
                        break
                    t = time.time()
                    for level, kind, value in anc:
                        if level == socket.SOL_SOCKET and kind == so_timestampns:
                            sec, nsec = struct.unpack("qq", value[:16])
                            t = sec + nsec * 1e-9
                    out += [(t, i, m) for m in c.parser.parse_datagram(data)]
    finally:
        sel.close()
        for c in clients:
            c.sock.setsockopt(socket.SOL_SOCKET, so_timestampns, 0)
            c.sock.settimeout(0.05)
    return out
