"""One boat's MAVLink endpoint: sockets, parsing, signing, and link faults.

Like SITL, each boat has its own endpoint:
- ``udp`` server (a fleet link ``udpout:H:P``, or ``--boats``): bind H:P and
  answer every client that sends to it; each client gets everything the boat
  sends (so a service and a ground station both work);
- ``tcp`` server (a fleet link ``tcp:H:P``): listen on H:P, several clients;
- ``udpout`` (a fleet link ``udpin:H:P``, the service listens): send to H:P;
- ``tcpout`` (a fleet link ``tcpin:H:P``): connect to H:P, reconnect when lost;
plus fixed outputs (``udpout:127.0.0.1:14550``, a ground station) that get
everything without asking.

Datagrams are parsed one by one (FrameParser.parse_datagram) so garbage never
swallows the valid packets after it, and a datagram longer than any sender packs
(MAX_RX_DATAGRAM_BYTES) is dropped by its size before parsing: what one datagram
costs is bounded by what MAVLink allows, not by what a stranger sends. With
signing on (a key from the config or SETUP_SIGNING), unsigned and wrongly signed
packets are rejected and counted; only RADIO_STATUS may come unsigned, as
ArduPilot allows. A UDP sender becomes a client (gets the boat's telemetry) only
with a packet that parses and passes signing (a signed one, with signing on), and
a client that sent such a packet within CLIENT_ACTIVE_WALL_S is never evicted to
make room for a new one: strangers cannot empty the table.
"""
from __future__ import annotations

import errno
import random
import socket
import time
from pathlib import Path

from usvlink.config import ConfigError
from usvlink.mavlink.wire import FrameParser, LinkAddress, mavlink, new_mav, read_signing_key, signing_timestamp

from usvlink_sim.vehicle import Boat

MAX_UDP_CLIENTS = 16
# a client that sent valid MAVLink this recently (wall seconds: a ground station's 1 Hz heartbeat is wall
# paced) keeps its place in a full table; a newcomer then is refused, not served in its stead
CLIENT_ACTIVE_WALL_S = 5.0
# The largest MAVLink 2 frame is 280 bytes (10 header + 255 payload + 2 CRC + 13 signature). Senders put
# whole frames in a datagram up to their link's MTU: ArduPilot's UDP links and this emulator up to ~1400
# bytes, pymavlink and ground stations one frame. 2048 bytes (seven largest frames) is more than any of
# them sends and costs at most ~0.5 ms of parsing (garbage of 65 KB: up to 14 ms); longer ones are dropped
# unparsed and counted.
MAX_RX_DATAGRAM_BYTES = 2048
TCP_SEND_BUFFER_LIMIT = 1 << 20
# Frames sent together go out in datagrams of up to this size (whole frames; an Ethernet MTU holds it).
MAX_DATAGRAM_BYTES = 1400


def read_key_file(path: str | Path, field: str) -> bytes:
    """wire.read_signing_key, with its errors as a ConfigError naming the config field."""
    try:
        return read_signing_key(path)
    except OSError as e:
        raise ConfigError(field, f"cannot read signing key file {path}: {e.strerror}") from None
    except ValueError as e:
        raise ConfigError(field, str(e)) from None


def serve_address(vessel_link: LinkAddress) -> LinkAddress:
    """Where the emulator serves a vessel whose link (as the service sees it) is ``vessel_link``."""
    k = vessel_link.kind
    mapping = {"udpout": "udp", "tcp": "tcp", "udpin": "udpout", "tcpin": "tcpout"}
    if k not in mapping:
        raise ValueError(f"the emulator cannot serve a {k} link")
    host = vessel_link.host
    if k == "udpin" and host in ("0.0.0.0", ""):
        host = "127.0.0.1"
    return LinkAddress(mapping[k], host=host, port=vessel_link.port)


class _TcpClient:
    def __init__(self, sock: socket.socket, addr, signing):
        self.sock = sock
        self.addr = addr
        mav = new_mav(0, 0)
        mav.signing = signing  # one signing state per boat: keys and stream timestamps are shared
        self.parser = FrameParser(mav)
        self.pending = bytearray()


class BoatLink:
    """The sockets of one boat and everything between them and :class:`Boat`."""

    def __init__(self, boat: Boat, serve: LinkAddress, outputs: list[tuple[str, int]] = (),
                 key: bytes | None = None, rng: random.Random | None = None, source: tuple[str, int] | None = None):
        self.boat = boat
        self.serve = serve
        self.source = source  # where its output socket is bound (default: an ephemeral port)
        self.rng = rng or random.Random(boat.sysid)
        self.mav = new_mav(boat.sysid, 1)
        self.parser = FrameParser(self.mav)
        self.udp: socket.socket | None = None
        self.listener: socket.socket | None = None
        self.tcp_clients: dict[socket.socket, _TcpClient] = {}
        self.tcp_out: socket.socket | None = None
        self._tcp_out_next_try = 0.0
        self.udp_clients: dict[tuple, float] = {}
        self.outputs = list(outputs)
        self.in_queue: list[tuple[float, object]] = []
        self.out_queue: list[tuple[float, bytes]] = []
        self.stats = {"rx_packets": 0, "rx_messages": 0, "tx_messages": 0, "bad_frames": 0, "signing_rejected": 0,
                      "lost_in": 0, "lost_out": 0, "send_errors": 0, "oversized": 0,
                      "clients_refused": 0}
        if key is not None:
            self.enable_signing(key)
        self._open()

    # ------------------------------------------------------------ sockets

    def _open(self) -> None:
        s = self.serve
        if s.kind == "udp":
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.udp.bind((s.host, s.port))
        elif s.kind == "tcp":
            self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((s.host, s.port))
            self.listener.listen(8)
            self.listener.setblocking(False)
        elif s.kind == "udpout":
            self.outputs.insert(0, (s.host, s.port))
        elif s.kind != "tcpout":
            raise ValueError(f"unknown serve kind {s.kind}")
        if self.udp is None and self.outputs:
            self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            local = "127.0.0.1" if all(h.startswith("127.") for h, _ in self.outputs) else "0.0.0.0"
            self.udp.bind(self.source or (local, 0))
        if self.udp is not None:
            self.udp.setblocking(False)

    def sockets(self) -> list[socket.socket]:
        out = [s for s in (self.udp, self.listener, self.tcp_out) if s is not None]
        return out + list(self.tcp_clients)

    def describe(self) -> str:
        s = self.serve
        if s.kind == "udp":
            return f"udp:{s.host}:{self.udp.getsockname()[1]}"
        if s.kind == "tcp":
            return f"tcp:{s.host}:{self.listener.getsockname()[1]}"
        return f"{s.kind}:{s.host}:{s.port}"

    def close(self) -> None:
        for s in self.sockets():
            try:
                s.close()
            except OSError:
                pass
        self.tcp_clients.clear()
        self.udp = self.listener = self.tcp_out = None

    def maintain(self, wall_now: float) -> list[socket.socket]:
        """Reconnect a tcpout link; returns sockets that appeared (for the selector)."""
        if self.serve.kind != "tcpout" or self.tcp_out is not None or wall_now < self._tcp_out_next_try:
            return []
        self._tcp_out_next_try = wall_now + 1.0
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(0.2)
        try:
            s.connect((self.serve.host, self.serve.port))
        except OSError:
            s.close()
            return []
        s.setblocking(False)
        self.tcp_out = s
        self.tcp_clients[s] = _TcpClient(s, (self.serve.host, self.serve.port), self.mav.signing)
        return [s]

    # ------------------------------------------------------------ signing

    def enable_signing(self, key: bytes, initial_timestamp: int | None = None) -> None:
        sig = self.mav.signing
        sig.secret_key = bytes(key)
        sig.sign_outgoing = True
        sig.allow_unsigned_callback = lambda mav, msgid: msgid == mavlink.MAVLINK_MSG_ID_RADIO_STATUS
        sig.link_id = 0
        sig.timestamp = max(signing_timestamp(time.time()), initial_timestamp or 0)

    def disable_signing(self) -> None:
        sig = self.mav.signing
        sig.secret_key = None
        sig.sign_outgoing = False
        sig.allow_unsigned_callback = None

    @property
    def signing(self) -> bool:
        return self.mav.signing.secret_key is not None

    def _handle_setup_signing(self, msg) -> None:
        if msg.target_system not in (0, self.boat.sysid):
            return
        key = bytes(msg.secret_key)
        if not any(key):
            self.disable_signing()  # an all-zero key turns signing off, as in ArduPilot
        else:
            self.enable_signing(key, int(msg.initial_timestamp))

    # ------------------------------------------------------------ receiving

    def on_readable(self, sock: socket.socket, now: float) -> list[socket.socket]:
        """Read what is waiting; returns newly accepted sockets (TCP) for the selector."""
        new = []
        if sock is self.listener:
            while True:
                try:
                    conn, addr = sock.accept()
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    break
                conn.setblocking(False)
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                self.tcp_clients[conn] = _TcpClient(conn, addr, self.mav.signing)
                new.append(conn)
            return new
        if sock is self.udp:
            for _ in range(256):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. ECONNREFUSED echoed from an output nobody listens on
                    break
                if len(data) > MAX_RX_DATAGRAM_BYTES:
                    self.stats["oversized"] += 1
                    continue
                if self._datagram(data, now) and self.serve.kind == "udp":
                    self._remember(addr)
            return new
        client = self.tcp_clients.get(sock)
        if client is None:
            return new
        try:
            data = sock.recv(65536)
        except (BlockingIOError, InterruptedError):
            return new
        except OSError:
            data = b""
        if not data:
            self._drop_tcp(sock)
            return new
        self._deliver(self._parse(client.parser, data, stream=True), now)
        return new

    def _remember(self, addr) -> None:
        """A sender of valid MAVLink becomes (or stays) a client; in a full table it takes the place of the
        longest silent one, unless every client was heard within CLIENT_ACTIVE_WALL_S."""
        wall = time.monotonic()
        if addr not in self.udp_clients and len(self.udp_clients) >= MAX_UDP_CLIENTS:
            oldest = min(self.udp_clients, key=self.udp_clients.get)
            if wall - self.udp_clients[oldest] < CLIENT_ACTIVE_WALL_S:
                self.stats["clients_refused"] += 1
                return
            del self.udp_clients[oldest]
        self.udp_clients[addr] = wall

    def _datagram(self, data: bytes, now: float) -> bool:
        """Parse and deliver one datagram; whether it held a valid message (signed, with signing on)."""
        self.stats["rx_packets"] += 1
        f = self.boat.faults
        if f.dead or f.link_down:
            self.stats["lost_in"] += 1
            return False
        if f.loss_probability > 0 and self.rng.random() < f.loss_probability:
            self.stats["lost_in"] += 1
            return False
        msgs = self._parse(self.parser, data, stream=False)
        self._deliver(msgs, now)
        signing = self.signing
        return any(not signing or getattr(m, "_signed", False) for m in msgs)

    def _parse(self, parser: FrameParser, data: bytes, stream: bool) -> list:
        sig = self.mav.signing
        rejected_before = sig.reject_count
        bad_before = parser.bad_frames
        msgs = parser.parse_stream(data) if stream else parser.parse_datagram(data)
        rejected = sig.reject_count - rejected_before
        self.stats["signing_rejected"] += rejected
        self.stats["bad_frames"] += max(0, parser.bad_frames - bad_before - rejected)
        return msgs

    def _deliver(self, msgs: list, now: float) -> None:
        f = self.boat.faults
        for m in msgs:
            if f.dead or f.link_down:
                self.stats["lost_in"] += 1
                continue
            self.stats["rx_messages"] += 1
            if f.latency_s > 0:
                self.in_queue.append((now + f.latency_s, m))
            else:
                self._handle(m, now)

    def _handle(self, m, now: float) -> None:
        if m.get_type() == "SETUP_SIGNING":
            self._handle_setup_signing(m)
            return
        self.boat.receive(m, now)

    def _drop_tcp(self, sock: socket.socket) -> None:
        self.tcp_clients.pop(sock, None)
        if sock is self.tcp_out:
            self.tcp_out = None
        try:
            sock.close()
        except OSError:
            pass

    # ------------------------------------------------------------ sending

    def release_delayed(self, now: float) -> None:
        """Deliver delayed incoming messages whose time has come (latency fault)."""
        if self.in_queue:
            due = [m for t, m in self.in_queue if t <= now]
            self.in_queue = [(t, m) for t, m in self.in_queue if t > now]
            for m in due:
                self._handle(m, now)

    def flush(self, now: float) -> None:
        """Encode and send what the boat left in its outbox, through the link faults."""
        msgs, self.boat.outbox = self.boat.outbox, []
        f = self.boat.faults
        ready = []
        for m in msgs:
            if f.dead:
                continue
            buf = m.pack(self.mav)
            self.mav.seq = (self.mav.seq + 1) % 256
            if f.link_down or (f.loss_probability > 0 and self.rng.random() < f.loss_probability):
                self.stats["lost_out"] += 1
                continue
            if f.latency_s > 0:
                self.out_queue.append((now + f.latency_s, buf))
            else:
                ready.append(buf)
        if self.out_queue:
            ready += [b for t, b in self.out_queue if t <= now]
            self.out_queue = [(t, b) for t, b in self.out_queue if t > now]
        self._send_frames(ready)

    def _send_frames(self, frames: list[bytes]) -> None:
        """Whole frames, several to a UDP datagram up to MAX_DATAGRAM_BYTES, as ArduPilot packetises
        its UDP links (a frame is never split across datagrams)."""
        self.stats["tx_messages"] += len(frames)
        chunk = b""
        for buf in frames:
            if chunk and len(chunk) + len(buf) > MAX_DATAGRAM_BYTES:
                self._send(chunk)
                chunk = b""
            chunk += buf
        if chunk:
            self._send(chunk)

    def next_delayed(self) -> float | None:
        times = [t for t, _ in self.in_queue] + [t for t, _ in self.out_queue]
        return min(times) if times else None

    def _send(self, buf: bytes) -> None:
        if self.udp is not None:
            for addr in list(self.udp_clients) + self.outputs:
                try:
                    self.udp.sendto(buf, addr)
                except OSError as e:
                    if e.errno not in (errno.ECONNREFUSED, errno.EAGAIN):
                        self.stats["send_errors"] += 1
        for sock, c in list(self.tcp_clients.items()):
            if c.pending:
                if len(c.pending) > TCP_SEND_BUFFER_LIMIT:
                    self._drop_tcp(sock)  # a client that does not read is cut off, not waited for
                    continue
                c.pending += buf
                data = bytes(c.pending)
                c.pending.clear()
            else:
                data = buf
            try:
                n = sock.send(data)
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                self._drop_tcp(sock)
                continue
            if n < len(data):
                c.pending += data[n:]
