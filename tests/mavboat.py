"""A tiny pymavlink boat for link and service tests (real UDP sockets on loopback)."""
from __future__ import annotations

import select
import socket
import time

from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import FrameParser, new_mav

HOME = LocalFrame.from_degrees(-35.363261, 149.165230)


class TinyBoat:
    """A UDP socket speaking MAVLink 2 as sysid/comp 1: answers whoever talks to it."""

    def __init__(self, port: int, sysid: int = 1, comp: int = 1, tcp: bool = False):
        self.mav = new_mav(sysid, comp)
        self.parser = FrameParser(new_mav(sysid, comp))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.5)
        self.peer = None
        self.received = []

    def send(self, msg, mav=None):
        mav = mav or self.mav
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        self.sock.sendto(buf, self.peer)
        return buf

    def send_raw(self, data: bytes):
        self.sock.sendto(data, self.peer)

    def recv_all(self, wait: float = 0.3):
        end = time.monotonic() + wait
        out = []
        while time.monotonic() < end:
            r, _, _ = select.select([self.sock], [], [], max(end - time.monotonic(), 0))
            if not r:
                break
            data, self.peer = self.sock.recvfrom(65535)
            out.extend(self.parser.parse_datagram(data))
        self.received.extend(out)
        return out

    def heartbeat(self, mode=0, armed=False, mav=None):
        base = 1 | (128 if armed else 0)
        return self.send((mav or self.mav).heartbeat_encode(11, 3, base, mode, 4), mav)

    def position(self, tbm, north=0.0, east=0.0, vn=0.0, ve=0.0, hdg=9000, mav=None):
        lat, lon = HOME.to_global(east, north)
        return self.send((mav or self.mav).global_position_int_encode(
            tbm, int(round(lat)), int(round(lon)), 0, 0, int(vn * 100), int(ve * 100), 0, hdg), mav)

    def close(self):
        self.sock.close()


class ScriptedBoat:
    """A TinyBoat that behaves like a (very simple) ArduRover in real time, in a thread of the test:
    1 Hz heartbeat, GLOBAL_POSITION_INT + ATTITUDE at 10 Hz (or as asked), acks every COMMAND_LONG, takes
    DO_SET_MODE, refuses the first ``refuse_arms`` normal arms (STATUSTEXT, like an EKF that is not
    ready), integrates velocity targets in GUIDED. Records every message it receives with a time.
    ``silent`` stops all its output (a dead link); ``garbage`` adds a junk datagram to each burst."""

    def __init__(self, port: int, sysid: int, x: float = 0.0, y: float = 0.0, refuse_arms: int = 1,
                 fix_after_s: float = 0.0):
        self.boat = TinyBoat(port, sysid=sysid)
        self.boat.sock.setblocking(False)
        self.sysid = sysid
        self.x, self.y, self.vx, self.vy = x, y, 0.0, 0.0
        self.mode, self.armed = 0, False
        self.refuse_arms = refuse_arms
        self.fix_after_s = fix_after_s
        self.silent = False
        self.target = None  # a position target (local x, y) being driven to
        self.garbage = False
        self.telemetry_period_s = 0.1  # GLOBAL_POSITION_INT + ATTITUDE (SET_MESSAGE_INTERVAL sets it)
        self.lose_interval_requests = 0  # the first N SET_MESSAGE_INTERVALs never arrive
        self.intruder = None  # a MAVLink encoder of another system id, sent from the same socket
        self.log: list[tuple[float, object]] = []
        self.t0 = time.monotonic()
        self._stop = False
        import threading

        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "ScriptedBoat":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop = True
        self._thread.join(2)
        self.boat.close()

    def timed(self, kind: str, since: float = 0.0, until: float = float("inf")) -> list:
        """(arrival time, message) of every ``kind`` received in [since, until)."""
        return [(t, m) for t, m in list(self.log) if since <= t < until and m.get_type() == kind]

    def received(self, kind: str, since: float = 0.0) -> list:
        return [m for _, m in self.timed(kind, since)]

    def go_silent(self, seconds: float) -> tuple[float, float]:
        """Stop all output for ``seconds`` (a dead link); returns (start, end) times."""
        self.silent = True
        t0 = time.monotonic()
        time.sleep(seconds)
        self.silent = False
        return t0, time.monotonic()

    def _send(self, msg, mav=None) -> None:
        if self.boat.peer is not None and not self.silent:
            try:
                self.boat.send(msg, mav)
            except OSError:
                pass

    def _run(self) -> None:
        from usvlink.mavlink.wire import mavlink

        b = self.boat
        next_tel = next_hb = time.monotonic()
        last = time.monotonic()
        while not self._stop:
            r, _, _ = select.select([b.sock], [], [], 0.01)
            now = time.monotonic()
            if r:
                try:
                    while True:
                        data, peer = b.sock.recvfrom(65535)
                        b.peer = peer
                        for m in b.parser.parse_datagram(data):
                            self.log.append((now, m))
                            self._handle(m, mavlink)
                except (BlockingIOError, OSError):
                    pass
            dt, last = now - last, now
            if self.mode == 15 and self.target is not None:
                ex, ey = self.target[0] - self.x, self.target[1] - self.y
                d = (ex * ex + ey * ey) ** 0.5
                v = min(1.5, d / 0.5)
                self.vx, self.vy = (v * ex / d, v * ey / d) if d > 0.05 else (0.0, 0.0)
            if self.mode == 15:
                self.x += self.vx * dt
                self.y += self.vy * dt
            tbm = int((now - self.t0) * 1000)
            if now >= next_tel:
                next_tel += self.telemetry_period_s
                fixed = now - self.t0 >= self.fix_after_s
                lat, lon = HOME.to_global(self.x, self.y) if fixed else (0, 0)
                self._send(b.mav.global_position_int_encode(tbm, int(round(lat)), int(round(lon)), 0, 0,
                                                            int(self.vy * 100), int(self.vx * 100), 0, 9000))
                self._send(b.mav.attitude_encode(tbm, 0, 0, 1.5708, 0, 0, 0))
                if self.garbage and not self.silent and b.peer is not None:
                    b.send_raw(b"\xfd\x09\x00\x00" + bytes(range(40)))  # junk that starts like MAVLink 2
                    b.send_raw(bytes(16))
                if self.intruder is not None:
                    lat, lon = HOME.to_global(self.x + 50, self.y)
                    self._send(self.intruder.global_position_int_encode(tbm, int(lat), int(lon), 0, 0, 0, 0, 0, 0),
                               self.intruder)
            if now >= next_hb:
                next_hb += 1.0
                self._send(b.mav.heartbeat_encode(11, 3, 1 | 8 | (128 if self.armed else 0), self.mode, 4))
                if self.intruder is not None:
                    self._send(self.intruder.heartbeat_encode(11, 3, 1 | 8, 15, 4), self.intruder)

    def _handle(self, m, mavlink) -> None:
        b = self.boat
        t = m.get_type()
        if t == "COMMAND_LONG" and m.target_system == self.sysid:
            result = mavlink.MAV_RESULT_ACCEPTED
            if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if m.param1 == 1 and self.refuse_arms > 0 and m.param2 != 21196:
                    self.refuse_arms -= 1
                    result = mavlink.MAV_RESULT_FAILED
                    self._send(b.mav.statustext_encode(4, b"Arm: EKF not ready"))
                else:
                    self.armed = m.param1 == 1
            elif m.command == mavlink.MAV_CMD_DO_SET_MODE:
                self.mode = int(m.param2)
                if self.mode != 15:
                    self.vx = self.vy = 0.0
            elif m.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
                if self.lose_interval_requests > 0:  # lost on the way: no change, no ack
                    self.lose_interval_requests -= 1
                    return
                if int(m.param1) == mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT and m.param2 > 0:
                    self.telemetry_period_s = m.param2 / 1e6
            self._send(b.mav.command_ack_encode(m.command, result))
        elif t == "SET_POSITION_TARGET_GLOBAL_INT" and m.target_system == self.sysid and self.mode == 15:
            if m.type_mask == 3559:
                self.vx, self.vy = m.vy, m.vx  # NED -> ENU
                self.target = None
            elif m.type_mask == 2559:  # heading only: Rover stops and turns on the spot (this boat never turns)
                self.vx = self.vy = 0.0
                self.target = None
            elif m.type_mask == 3580:  # a position target: driven to at 1.5 m/s, then held
                self.target = HOME.to_local(m.lat_int, m.lon_int)
