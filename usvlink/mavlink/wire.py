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

__all__ = ["mavlink", "mavutil", "FrameParser", "new_mav"]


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

    def reset(self) -> None:
        m = self.mav
        m.buf = bytearray()
        m.buf_index = 0
        m.expected_length = mavlink.HEADER_LEN_V1 + 2
        m.have_prefix_error = False

    def parse_datagram(self, data: bytes) -> list:
        self.reset()
        msgs = self._parse(data)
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
