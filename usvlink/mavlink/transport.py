"""Byte transports behind a vessel link: UDP out/in, TCP, serial.

Non-blocking, selectable (``fileno()``); the service's one event loop owns
them. ``recv()`` returns a list of chunks and whether each is a datagram
(parsed with the parser reset per datagram) or a piece of a byte stream.
Errors on a link never raise into the service: a refused UDP send, a TCP
reset or a missing serial device is counted and retried.
"""
from __future__ import annotations

import errno
import os
import socket
import time

from usvlink.mavlink.wire import LinkAddress, parse_link_url

_RECV_SIZE = 65535


class Transport:
    datagram = True
    address: LinkAddress

    def fileno(self) -> int:  # -1 while not connected
        raise NotImplementedError

    def recv(self) -> list[bytes]:
        raise NotImplementedError

    def send(self, data: bytes) -> bool:
        raise NotImplementedError

    def poll(self, now: float) -> None:
        """Reconnect if needed (stream transports)."""

    def close(self) -> None:
        raise NotImplementedError

    def __init__(self) -> None:
        self.send_errors = 0
        self.recv_errors = 0


class _UdpTransport(Transport):
    def fileno(self) -> int:
        return self.sock.fileno()

    def _recv_one(self) -> bytes:
        raise NotImplementedError

    def recv(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self._recv_one())
            except BlockingIOError:
                return out
            except OSError:  # ICMP port unreachable: the boat is not there (yet)
                self.recv_errors += 1
                return out

    def close(self) -> None:
        self.sock.close()


class UdpOutTransport(_UdpTransport):
    """Send to HOST:PORT; accept answers from that address only (a connected socket)."""

    def __init__(self, addr: LinkAddress):
        super().__init__()
        self.address = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sock.connect((socket.gethostbyname(addr.host), addr.port))

    def _recv_one(self) -> bytes:
        return self.sock.recv(_RECV_SIZE)

    def send(self, data: bytes) -> bool:
        try:
            self.sock.send(data)
            return True
        except OSError:
            self.send_errors += 1
            return False


class UdpInTransport(_UdpTransport):
    """Bind HOST:PORT and talk to one endpoint only: ``peer`` (a configured autopilot address, or the
    first sender the link vouches for with :meth:`lock`). Until then nobody is answered; datagrams from
    any other address are dropped unread and counted (``foreign_datagrams``). pymavlink's udpin answers
    whoever sent last: one junk byte would redirect our heartbeats and targets to its sender."""

    def __init__(self, addr: LinkAddress, peer: tuple[str, int] | None = None):
        super().__init__()
        self.address = addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.setblocking(False)
        self.sock.bind((addr.host, addr.port))
        self.peer = peer
        self.sources: list[tuple] = []  # the sender of each chunk of the last recv(), before a lock
        self.foreign_datagrams = 0

    def lock(self, source: tuple) -> None:
        """Talk to ``source`` from now on, and hear nobody else."""
        if self.peer is None:
            self.peer = source

    def recv(self) -> list[bytes]:
        self.sources = []
        return super().recv()

    def _recv_one(self) -> bytes:
        while True:
            data, source = self.sock.recvfrom(_RECV_SIZE)
            if self.peer is None:
                self.sources.append(source)
                return data
            if source == self.peer:
                return data
            self.foreign_datagrams += 1

    def send(self, data: bytes) -> bool:
        if self.peer is None:
            self.send_errors += 1  # nobody to talk to yet
            return False
        try:
            self.sock.sendto(data, self.peer)
            return True
        except OSError:
            self.send_errors += 1
            return False


class _StreamTransport(Transport):
    datagram = False
    reconnect_s = 1.0

    def __init__(self, addr: LinkAddress):
        super().__init__()
        self.address = addr
        self.fd: int = -1
        self._next_try = 0.0
        self.reconnects = 0

    def fileno(self) -> int:
        return self.fd

    def poll(self, now: float) -> None:
        if self.fd < 0 and now >= self._next_try:
            self._next_try = now + self.reconnect_s
            try:
                self._open()
                self.reconnects += 1
            except OSError:
                self.fd = -1

    def _open(self) -> None:
        raise NotImplementedError

    def _drop(self) -> None:
        if self.fd >= 0:
            try:
                os.close(self.fd)
            except OSError:
                pass
        self.fd = -1

    def recv(self) -> list[bytes]:
        if self.fd < 0:
            return []
        out = []
        while True:
            try:
                data = os.read(self.fd, _RECV_SIZE)
            except BlockingIOError:
                return out
            except OSError as e:
                if e.errno in (errno.EAGAIN, errno.EWOULDBLOCK):
                    return out
                self.recv_errors += 1
                self._drop()
                return out
            if not data:  # peer closed
                self._drop()
                return out
            out.append(data)

    def send(self, data: bytes) -> bool:
        if self.fd < 0:
            self.send_errors += 1
            return False
        try:
            n = os.write(self.fd, data)
            if n != len(data):  # a full buffer: drop the rest rather than block the loop
                self.send_errors += 1
            return True
        except BlockingIOError:
            self.send_errors += 1
            return False
        except OSError:
            self.send_errors += 1
            self._drop()
            return False

    def close(self) -> None:
        self._drop()


class TcpTransport(_StreamTransport):
    """Connect to HOST:PORT (SITL's tcp:5760); reconnect once a second when it drops."""

    def __init__(self, addr: LinkAddress):
        super().__init__(addr)
        self.sock = None
        self.poll(time.monotonic())

    def _open(self) -> None:
        s = socket.create_connection((self.address.host, self.address.port), timeout=0.5)
        s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        s.setblocking(False)
        self.sock = s
        self.fd = s.fileno()

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None
        self.fd = -1


class SerialTransport(_StreamTransport):
    """A serial device at a baud rate, raw 8N1 through termios (no pyserial needed)."""

    def __init__(self, addr: LinkAddress):
        super().__init__(addr)
        self.poll(time.monotonic())

    def _open(self) -> None:
        import termios
        import tty

        fd = os.open(self.address.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            speed = getattr(termios, f"B{self.address.baud}", None)
            if speed is None:
                raise OSError(errno.EINVAL, f"unsupported baud {self.address.baud}")
            attrs[4] = attrs[5] = speed
            attrs[2] |= termios.CLOCAL | termios.CREAD
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (OSError, termios.error):
            os.close(fd)
            raise
        self.fd = fd


class TcpInTransport(_StreamTransport):
    """Listen on HOST:PORT and talk to the latest client."""

    def __init__(self, addr: LinkAddress):
        super().__init__(addr)
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind((addr.host, addr.port))
        self.server.listen(1)
        self.server.setblocking(False)
        self.client = None

    def fileno(self) -> int:
        return self.fd if self.fd >= 0 else self.server.fileno()

    def poll(self, now: float) -> None:
        """Nothing to reconnect: the next client is accepted when the listening socket is readable."""

    def recv(self) -> list[bytes]:
        if self.fd < 0:
            try:
                c, _ = self.server.accept()
            except BlockingIOError:
                return []
            c.setblocking(False)
            self.client = c
            self.fd = c.fileno()
        return super().recv()

    def _drop(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        self.fd = -1

    def close(self) -> None:
        self._drop()
        self.server.close()


def open_transport(url: str | LinkAddress, peer: tuple[str, int] | None = None) -> Transport:
    """The transport of a link URL; ``peer``: the only endpoint a udpin link talks to (else the first
    one its link locks onto)."""
    addr = parse_link_url(url) if isinstance(url, str) else url
    if addr.kind == "udpin":
        return UdpInTransport(addr, peer)
    return {
        "udpout": UdpOutTransport,
        "udpin": UdpInTransport,
        "tcp": TcpTransport,
        "tcpin": TcpInTransport,
        "serial": SerialTransport,
    }[addr.kind](addr)
