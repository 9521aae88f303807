"""MAVLink wire helpers shared by the service and the emulator.

pymavlink reads MAVLINK20 when it is first imported and otherwise speaks
MAVLink 1 until it hears v2 (and signing a v1 frame corrupts it), so this
module sets it before any pymavlink import: import pymavlink through here.
"""
from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

mavutil.set_dialect("ardupilotmega")

__all__ = ["mavlink", "mavutil", "FrameParser", "new_mav", "LinkAddress", "parse_link_url", "read_signing_key",
           "signing_timestamp", "SIGNING_EPOCH_UNIX"]


def new_mav(src_system: int, src_component: int) -> "mavlink.MAVLink":
    """A MAVLink 2 encoder/decoder with no file behind it (we own the sockets)."""
    mav = mavlink.MAVLink(None, src_system, src_component)
    mav.robust_parsing = True
    return mav


class FrameParser:
    """Turns received bytes into messages, dropping and counting what is bad.

    For datagram transports call :meth:`parse_datagram`: it resets the parser
    first, because pymavlink keeps one byte stream across datagrams and a
    truncated or bogus datagram would otherwise eat the valid ones after it.
    For stream transports (TCP, serial) call :meth:`parse_stream`.
    """

    def __init__(self, mav: "mavlink.MAVLink"):
        self.mav = mav
        self.mav.robust_parsing = True
        self.bad_frames = 0  # BAD_DATA, bad CRC, bad signature, undecodable
        self.good_frames = 0
        self.truncated_datagrams = 0  # datagrams that ended inside a frame (parse_datagram only)

    def reset(self) -> None:
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def parse_datagram(self, data: bytes) -> list:
        self.reset()
        msgs = self._parse(data)
        if len(self.mav.buf) - self.mav.buf_index > 0:
            self.truncated_datagrams += 1  # ended inside a frame: the rest is dropped
        self.reset()  # a datagram's unfinished frame never continues into the next
        return msgs

    def parse_stream(self, data: bytes) -> list:
        return self._parse(data)

    def _parse(self, data: bytes) -> list:
        out = []
        try:
            msgs = self.mav.parse_buffer(data) or []
        except Exception:  # pymavlink raises MAVError and struct errors on some garbage
            self.bad_frames += 1
            self.reset()
            return out
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                self.bad_frames += 1
            else:
                self.good_frames += 1
                out.append(m)
        # keep going: parse_buffer stops at the first None; drain what is buffered
        while True:
            try:
                m = self.mav.parse_char(b"")
            except Exception:
                self.bad_frames += 1
                self.reset()
                break
            if m is None:
                break
            if m.get_type() == "BAD_DATA":
                self.bad_frames += 1
            else:
                self.good_frames += 1
                out.append(m)
        return out


# ---------------------------------------------------------------- link URLs (shared by the service and the emulator)

from dataclasses import dataclass as _dataclass  # noqa: E402


@_dataclass(frozen=True)
class LinkAddress:
    """A parsed pymavlink-style link URL.

    kind is "udpout" (send to host:port, accept its answers), "udpin" (bind
    host:port, answer the last sender), "tcp" (connect to host:port), "tcpin"
    (listen on host:port) or "serial" (device at baud).
    """

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = 0

    def __str__(self) -> str:
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_link_url(url: str) -> LinkAddress:
    """Parse udpout:H:P, udpin:H:P (udp: is udpin, as in pymavlink), tcp:H:P,
    tcpin:H:P, or a serial device as /dev/ttyX,BAUD or serial:/dev/ttyX:BAUD
    (default baud 57600). Raises ValueError with a one-line reason."""
    if not isinstance(url, str) or not url.strip():
        raise ValueError("empty link URL")
    url = url.strip()
    if url.startswith("serial:"):
        rest = url[len("serial:"):]
        dev, _, baud = rest.rpartition(":") if rest.count(":") else (rest, "", "")
        return _serial(dev or rest, baud or "57600")
    if url.startswith("/") or url.upper().startswith("COM"):
        dev, _, baud = url.partition(",")
        return _serial(dev, baud or "57600")
    scheme, sep, rest = url.partition(":")
    if not sep:
        raise ValueError(f"not a link URL: {url!r} (udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, /dev/ttyX,BAUD)")
    scheme = scheme.lower()
    if scheme == "udp":
        scheme = "udpin"
    if scheme not in ("udpout", "udpin", "tcp", "tcpin"):
        raise ValueError(f"unknown link scheme {scheme!r} (udpout, udpin, tcp, tcpin, or a serial device)")
    host, sep, port = rest.rpartition(":")
    if not sep or not host:
        raise ValueError(f"{scheme} link needs HOST:PORT, got {rest!r}")
    try:
        p = int(port)
    except ValueError:
        raise ValueError(f"port must be an integer, got {port!r}") from None
    if not 0 < p < 65536:
        raise ValueError(f"port must be 1..65535, got {p}")
    return LinkAddress(scheme, host=host, port=p)


def _serial(device: str, baud: str) -> LinkAddress:
    try:
        b = int(baud)
    except ValueError:
        raise ValueError(f"baud must be an integer, got {baud!r}") from None
    if b <= 0:
        raise ValueError(f"baud must be > 0, got {b}")
    if not device:
        raise ValueError("serial link needs a device")
    return LinkAddress("serial", device=device, baud=b)


# ---------------------------------------------------------------- MAVLink 2 signing (service and emulator)

SIGNING_EPOCH_UNIX = 1420070400  # 2015-01-01, the MAVLink 2 signing epoch


def signing_timestamp(unix_s: float) -> int:
    """The 48-bit signing timestamp: 10 microsecond units since 2015-01-01."""
    return int(max(unix_s - SIGNING_EPOCH_UNIX, 0) * 100_000) & ((1 << 48) - 1)


def read_signing_key(path) -> bytes:
    """A 32-byte key from a file: raw bytes, or 64 hex digits (whitespace ignored).
    Raises OSError if unreadable, ValueError if it is not a key (a device such as /dev/zero included:
    it is neither read to its end nor waited on)."""
    from usvlink.config import read_regular_file

    data = read_regular_file(path, 4096)
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == 32:
        return data
    raise ValueError("a signing key file holds 32 raw bytes or 64 hex digits")
