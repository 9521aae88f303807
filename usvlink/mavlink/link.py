"""One vessel's MAVLink link: telemetry in (local ENU), guided commands out.

A :class:`VesselLink` owns one transport, one MAVLink 2 encoder and a parser
that is reset per datagram. It is driven by the service's event loop:
``on_readable(now)`` when its socket has data, ``poll(now)`` every loop turn
(heartbeat, command retries, reconnects). It never blocks and never raises on
bad bytes: BAD_DATA (and bad signatures) are dropped and counted, messages from
any other system or component than the configured autopilot (sysid, comp 1)
are ignored and counted.

Time: the vessel's own clock (time_boot_ms) paces the heartbeat and decides
freshness, so a vessel running ``--speedup N`` sees a 1 Hz heartbeat in *its*
seconds; between messages the clock is extrapolated with the speed-up.
Acknowledgement timeouts are round trips through the network and the
autopilot's message handling, so they run on the wall clock.

Positions are converted to the local ENU frame here, once (``usvlink.geo``).
"""
from __future__ import annotations

import math
import re
import struct
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

from usvlink.autopilot import PARAMS_ASKED
from usvlink.config import MavlinkConfig, VesselConfig
from usvlink.geo import LocalFrame, compass_to_enu_rad, enu_to_compass_rad, hdg_cdeg_to_enu_rad, ned_to_enu, wrap_pi
from usvlink.mavlink.transport import Transport, open_transport
from usvlink.mavlink.wire import FrameParser, mavlink, new_mav, signing_timestamp

# ArduRover custom modes (mode_table in Rover/mode.h)
ROVER_MODES = {
    "MANUAL": 0, "ACRO": 1, "STEERING": 3, "HOLD": 4, "LOITER": 5, "FOLLOW": 6, "SIMPLE": 7,
    "DOCK": 8, "CIRCLE": 9, "AUTO": 10, "RTL": 11, "SMART_RTL": 12, "GUIDED": 15, "INITIALISING": 16,
}
MODE_NAMES = {v: k for k, v in ROVER_MODES.items()}
GUIDED = ROVER_MODES["GUIDED"]
HOLD = ROVER_MODES["HOLD"]
LOITER = ROVER_MODES["LOITER"]
# the modes FS_ACTION can put a boat in (failsafe.cpp); any other mode is someone's hand
FAILSAFE_MODES = frozenset(ROVER_MODES[m] for m in ("HOLD", "LOITER", "RTL", "SMART_RTL"))

AUTOPILOT_COMPONENT = 1
# SET_POSITION_TARGET_GLOBAL_INT type_masks (acceleration-ignore bits set, or ArduRover refuses them)
TYPE_MASK_VELOCITY = 3559  # vx, vy only: course atan2(vy, vx), speed |v|; times out after GUID_TIMEOUT
TYPE_MASK_POSITION = 3580  # lat, lon only: drive there at WP_SPEED, then hold; never times out
TYPE_MASK_HEADING = 2559   # yaw only: turn to that heading at speed 0; times out after GUID_TIMEOUT
FORCE_ARM_MAGIC = 21196

# What ArduRover says about its failsafes (STATUSTEXT):
# - Rover::failsafe_trigger (failsafe.cpp) runs the radio (RC, FS_THR_ENABLE: type "Radio") and GCS
#   (our heartbeats, FS_GCS_ENABLE: "GCS") events together, with one timer and one trigger: "<type>
#   Failsafe" (WARNING) before FS_ACTION's mode change, "<type> Failsafe Cleared" (INFO) when the last
#   event goes off. <type> is whoever called it at that moment, not the cause: read_radio calls it
#   first and five times as often, so with FS_THR_ENABLE on (the default) a GCS failsafe is announced
#   "Radio Failsafe". Only a clearance names a cause: the event that went off last.
# - ekf_check.cpp: "EKF failsafe" (HOLD by FS_EKF_ACTION), "EKF failsafe cleared".
# - AP_BattMonitor::check_failsafes: "Battery <n> is low|critical <V>V used <mAh> mAh" (WARNING) and
#   BATT_FS_LOW_ACT / BATT_FS_CRT_ACT (RTL, HOLD, SmartRTL or disarm); never cleared.
TRIGGER_FAILSAFE_TEXT = re.compile(r"^(\w+) Failsafe( Cleared)?$")
EKF_FAILSAFE_TEXT = re.compile(r"^EKF failsafe( cleared)?$")
BATTERY_FAILSAFE_TEXT = re.compile(r"^Battery \d+ is (low|critical) ")
# our heartbeats paused this long (vessel seconds) could have tripped a GCS failsafe: Rover's
# FS_GCS_TIMEOUT can be as short as 2 s (older firmware: a fixed 2 s, then FS_TIMEOUT)
HEARTBEAT_GAP_FOR_GCS_FAILSAFE_S = 2.0
PARAM_ROUNDS = 3  # PARAM_REQUEST_READ rounds for the autopilot's own word on the boat

# a time_boot_ms this much older than the newest is no reordered datagram: the autopilot rebooted
REBOOT_CLOCK_STEP_MS = 1000

MAV_RESULT_ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
MAV_RESULT_IN_PROGRESS = getattr(mavlink, "MAV_RESULT_IN_PROGRESS", 5)


def firmware_version(flight_sw_version: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version (major, minor, patch, release type in its four bytes) as
    ArduPilot prints it: 4.7.0-dev."""
    major, minor, patch, kind = ((flight_sw_version >> s) & 0xFF for s in (24, 16, 8, 0))
    suffix = {0: "-dev", 64: "-alpha", 128: "-beta", 192: "-rc"}.get(kind, "")
    return f"{major}.{minor}.{patch}{suffix}"


@dataclass(frozen=True)
class FailsafeReport:
    """One failsafe STATUSTEXT of the vessel's (see parse_failsafe_text)."""

    kind: str      # "Radio", "GCS" (failsafe_trigger's type), "EKF", "Battery"
    cleared: bool  # "... Cleared"
    text: str
    rx: float      # monotonic


def parse_failsafe_text(text: str) -> Optional[tuple[str, bool]]:
    """(kind, cleared) of an ArduRover failsafe STATUSTEXT, or None for any other text."""
    m = TRIGGER_FAILSAFE_TEXT.match(text)
    if m:
        return m.group(1), m.group(2) is not None
    m = EKF_FAILSAFE_TEXT.match(text)
    if m:
        return "EKF", m.group(1) is not None
    if BATTERY_FAILSAFE_TEXT.match(text):
        return "Battery", False
    return None


@dataclass
class Telemetry:
    """The newest position report, in the local frame (None until the frame is known)."""

    time_boot_ms: int
    lat_e7: int
    lon_e7: int
    x_m: Optional[float]
    y_m: Optional[float]
    vx_mps: float  # east
    vy_mps: float  # north
    course_rad: Optional[float]  # ENU, from GLOBAL_POSITION_INT.hdg (None: unknown)
    rx_monotonic: float  # when the datagram carrying it arrived (wall, monotonic)

    @property
    def speed_mps(self) -> float:
        return math.hypot(self.vx_mps, self.vy_mps)


def autopilot_endpoint(vessel: VesselConfig) -> Optional[tuple[str, int]]:
    """(address, port) of a udpin vessel's configured autopilot_address, resolved; None if not given."""
    if not vessel.autopilot_address:
        return None
    import socket

    host, _, port = vessel.autopilot_address.rpartition(":")
    return socket.gethostbyname(host), int(port)


def carried_forward(x_m: float, y_m: float, vx_mps: float, vy_mps: float, age_s: float,
                    cap_s: float) -> tuple[float, float]:
    """A reported position moved on by its reported velocity for its age (0 to ``cap_s`` seconds)."""
    age = min(max(age_s, 0.0), cap_s)
    return x_m + vx_mps * age, y_m + vy_mps * age


@dataclass
class PendingCommand:
    """A COMMAND_LONG waiting for its COMMAND_ACK; retried on timeout."""

    command: int
    params: tuple
    deadline: float
    retries_left: int
    attempts: int = 1
    result: str = "pending"  # "accepted", "rejected", "timeout", "superseded", "cancelled"
    mav_result: Optional[int] = None

    @property
    def done(self) -> bool:
        return self.result != "pending"


@dataclass
class LinkCounters:
    rx_bytes: int = 0
    rx_datagrams: int = 0
    rx_messages: int = 0
    foreign_messages: int = 0  # other sysids or components: ignored
    foreign_datagrams: int = 0  # udpin: from another address than the autopilot's: dropped unread
    tx_messages: int = 0
    heartbeats_sent: int = 0
    position_reports: int = 0  # GLOBAL_POSITION_INT accepted
    velocity_targets: int = 0
    heading_targets: int = 0
    position_targets: int = 0
    stop_targets: int = 0


class VesselLink:
    """The service's end of one vessel's MAVLink connection."""

    def __init__(self, vessel: VesselConfig, mav_cfg: MavlinkConfig, *, speedup: float = 1.0,
                 frame: LocalFrame | None = None, tlog_path: str | Path | None = None,
                 signing_key: bytes | None = None, transport: Transport | None = None,
                 clock: Callable[[], float] = time.monotonic, unix_clock: Callable[[], float] = time.time):
        self.vessel = vessel
        self.id = vessel.id
        self.sysid = vessel.sysid
        self.cfg = mav_cfg
        self.speedup = speedup
        self.frame = frame
        self.clock = clock
        self.unix_clock = unix_clock
        self.transport = transport or open_transport(vessel.link, autopilot_endpoint(vessel))
        self.mav = new_mav(mav_cfg.sysid, mav_cfg.compid)
        self.parser = FrameParser(self.mav)
        self.counters = LinkCounters()
        self._tlog = open(tlog_path, "ab") if tlog_path else None
        self._tlog_flushed = 0.0
        # what we know about the vessel
        self.heartbeat: Optional[object] = None  # the last HEARTBEAT message
        self.heartbeat_rx: Optional[float] = None  # monotonic
        self.custom_mode: Optional[int] = None
        self.armed = False
        self.gps_fix_type: Optional[int] = None
        self.telemetry: Optional[Telemetry] = None
        self.yaw_rad: Optional[float] = None  # ENU, from ATTITUDE
        self.yaw_rate_rps = 0.0               # ENU (counter-clockwise), from ATTITUDE
        self.yaw_time_boot_ms = 0
        self.statustexts: list[str] = []
        # the vessel's failsafes as it reports them: its STATUSTEXTs, and HEARTBEAT.system_status
        # (ArduRover says MAV_STATE_CRITICAL while the radio/GCS failsafe has acted, or the EKF's)
        self.failsafe_reports: list[FailsafeReport] = []  # the newest 20
        self.gcs_failsafe = False  # "GCS Failsafe" said and not cleared
        self.failsafe_rx: Optional[float] = None  # monotonic: the newest "GCS Failsafe"
        self.failsafe_cleared_rx: Optional[float] = None  # monotonic: the newest "GCS Failsafe Cleared"
        self.critical = False
        self._heartbeat_sent_vt: Optional[float] = None  # our newest heartbeat, in vessel seconds
        self._heartbeat_gaps: list[tuple[float, float]] = []  # (monotonic end, vessel s) of long pauses
        self._clock_ref: Optional[tuple[float, float]] = None  # (vehicle s, monotonic) of the newest time_boot_ms
        self._newest_time_boot_ms: Optional[int] = None
        # heard again after a silence (longer than the telemetry timeout): until a time_boot_ms says
        # whether it rebooted meanwhile, what its heartbeat says is not judged (VesselRules)
        self.clock_unknown = False
        self._last_rx: Optional[float] = None  # monotonic: the newest message from the autopilot
        self.reboots = 0
        self.reboot_text = ""  # how the newest reboot showed
        self._next_heartbeat_vt: Optional[float] = None
        self.pending: list[PendingCommand] = []
        self._interval_requests: list[tuple[int, float]] = []  # (message id, interval us) not sent yet
        # the vessel's own spacing of its position reports (time_boot_ms), the shortest since
        # take_shortest_position_gap_s: how fast it streams, whatever the network or our pauses did to arrivals
        self._shortest_position_gap_s = math.inf
        self.listeners: list[Callable[[object, float], None]] = []  # called with every accepted message
        # the autopilot's own word on the boat (usvlink.autopilot), asked once its heartbeat is heard
        self.autopilot_params: dict[str, float] = {}
        self.firmware: Optional[str] = None  # from AUTOPILOT_VERSION, asked with the parameters
        self._param_rounds = 0
        self._param_next_ask = -math.inf
        if signing_key is not None:
            self.setup_signing(signing_key)

    # ------------------------------------------------------------ signing

    def setup_signing(self, key: bytes, sign_outgoing: bool = True,
                      allow_unsigned_callback: Callable | None = None, link_id: int = 0) -> None:
        """MAVLink 2 signing with a 32-byte key; unsigned or badly signed input then counts as bad."""
        if len(key) != 32:
            raise ValueError("a MAVLink 2 signing key is 32 bytes")
        s = self.mav.signing
        s.secret_key = key
        s.sign_outgoing = sign_outgoing
        s.allow_unsigned_callback = allow_unsigned_callback
        s.link_id = link_id
        s.timestamp = signing_timestamp(self.unix_clock())

    # ------------------------------------------------------------ clocks

    def vehicle_time_s(self, now: float) -> float:
        """The vessel's clock (time_boot_ms, s), extrapolated with the speed-up between messages."""
        if self._clock_ref is None:
            return now * self.speedup
        vt, at = self._clock_ref
        return vt + (now - at) * self.speedup

    def telemetry_age_s(self, now: float) -> float:
        """Age of the newest position in the vessel's seconds (inf before the first)."""
        if self.telemetry is None:
            return math.inf
        return self.vehicle_time_s(now) - self.telemetry.time_boot_ms / 1000.0

    def pose_now(self, now: float, carry: bool = True) -> tuple[float, float, Optional[float]]:
        """Position (local x, y) and heading (ENU rad: ATTITUDE's yaw, else the course; None if unknown)
        carried forward from their reports to ``now`` with the reported velocity and yaw rate: boats report
        at phases of their own, so at a tick the first reports of a set are up to a period old (0.2 m at
        2 m/s, 6 deg at 60 deg/s at 10 Hz). ``carry=False``: as last reported. Needs a position; never
        carried further than the telemetry timeout."""
        t = self.telemetry
        cap = self.cfg.telemetry_timeout_s if carry else 0.0
        x, y = carried_forward(t.x_m, t.y_m, t.vx_mps, t.vy_mps, self.telemetry_age_s(now), cap)
        heading = t.course_rad
        if self.yaw_rad is not None:
            yaw_age = min(max(self.vehicle_time_s(now) - self.yaw_time_boot_ms / 1000.0, 0.0), cap)
            heading = wrap_pi(self.yaw_rad + self.yaw_rate_rps * yaw_age)
        return x, y, heading

    def is_fresh(self, now: float) -> bool:
        t = self.telemetry
        return t is not None and t.x_m is not None and self.telemetry_age_s(now) <= self.cfg.telemetry_timeout_s

    @property
    def has_gps_fix(self) -> bool:
        if self.gps_fix_type is not None:
            return self.gps_fix_type >= 3
        t = self.telemetry
        return t is not None and (t.lat_e7 != 0 or t.lon_e7 != 0)  # ArduPilot reports 0,0 before a fix

    @property
    def in_guided(self) -> bool:
        return self.custom_mode == GUIDED

    @property
    def mode_name(self) -> str:
        return "none" if self.custom_mode is None else MODE_NAMES.get(self.custom_mode, str(self.custom_mode))

    # ------------------------------------------------------------ input

    def fileno(self) -> int:
        return self.transport.fileno()

    def on_readable(self, now: float | None = None) -> list:
        """Read everything waiting; return the accepted messages (from our vessel's autopilot)."""
        now = self.clock() if now is None else now
        out = []
        tr = self.transport
        chunks = tr.recv()
        sources = getattr(tr, "sources", None)  # a udpin link not yet locked onto its autopilot's address
        for i, chunk in enumerate(chunks):
            source = sources[i] if sources else None
            if source is not None and tr.peer is not None and source != tr.peer:
                tr.foreign_datagrams += 1  # came in the same read as the one it locked onto
                continue
            self.counters.rx_bytes += len(chunk)
            if tr.datagram:
                self.counters.rx_datagrams += 1
                msgs = self.parser.parse_datagram(chunk)
            else:
                msgs = self.parser.parse_stream(chunk)
            ours = [m for m in msgs if m.get_srcSystem() == self.sysid and m.get_srcComponent() == AUTOPILOT_COMPONENT]
            self.counters.foreign_messages += len(msgs) - len(ours)
            if source is not None:
                if not ours:  # not our autopilot's: never answered
                    tr.foreign_datagrams += 1
                    continue
                tr.lock(source)
            for m in msgs:
                self._tlog_write(m.get_msgbuf())
            for m in ours:
                self.counters.rx_messages += 1
                if self._last_rx is not None and (now - self._last_rx) * self.speedup > self.cfg.telemetry_timeout_s:
                    self.clock_unknown = True  # heard again after a silence: rebooted meanwhile?
                self._last_rx = now
                self._handle(m, now)
                out.append(m)
                for cb in self.listeners:
                    cb(m, now)
        self.counters.foreign_datagrams = getattr(tr, "foreign_datagrams", 0)
        return out

    @property
    def bad_frames(self) -> int:
        """Dropped input: BAD_DATA, bad CRC or signature, and datagrams cut inside a frame."""
        return self.parser.bad_frames + self.parser.truncated_datagrams

    def _set_clock(self, time_boot_ms: int, now: float) -> None:
        self._clock_ref = (time_boot_ms / 1000.0, now)

    def _vehicle_clock(self, time_boot_ms: int, now: float) -> bool:
        """Take a message's time_boot_ms as the vessel's clock; False for a reordered older datagram
        (dropped). Far older than the newest: the autopilot rebooted."""
        newest = self._newest_time_boot_ms
        if newest is not None and time_boot_ms < newest:
            if newest - time_boot_ms < REBOOT_CLOCK_STEP_MS:
                return False
            self._rebooted(f"its clock went back from {newest / 1000:.1f} s to {time_boot_ms / 1000:.1f} s",
                           time_boot_ms)
        self._newest_time_boot_ms = time_boot_ms
        self.clock_unknown = False
        self._set_clock(time_boot_ms, now)
        return True

    def request_clock(self, now: float | None = None) -> None:
        """Ask for the autopilot's clock now (REQUEST_MESSAGE SYSTEM_TIME): heard again after a silence,
        did it reboot meanwhile?"""
        self.command_long(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYSTEM_TIME, now=now)

    def _rebooted(self, how: str, time_boot_ms: int) -> None:
        """Its clock started again: what the old autopilot said (mode, arming, fix, failsafes) is
        forgotten until the new one says it, its last position stays but is older than anything on
        the new clock (stale), and no command of ours in flight reaches the new autopilot."""
        self.reboots += 1
        self.reboot_text = how
        self.cancel_commands()
        self.heartbeat = self.heartbeat_rx = self.custom_mode = self.gps_fix_type = None
        self.armed = self.critical = self.gcs_failsafe = False
        self.failsafe_reports = []
        self.autopilot_params = {}  # asked again of the new autopilot once it is heard
        self._param_rounds, self._param_next_ask = 0, -math.inf
        before_boot_ms = time_boot_ms - int(self.cfg.telemetry_timeout_s * 1000) - 1
        if self.telemetry is not None:
            self.telemetry.time_boot_ms = min(self.telemetry.time_boot_ms, before_boot_ms)
        self.yaw_time_boot_ms = min(self.yaw_time_boot_ms, before_boot_ms)
        self._heartbeat_sent_vt = None
        self._heartbeat_gaps = []
        self._shortest_position_gap_s = math.inf

    def _handle(self, m, now: float) -> None:
        t = m.get_type()
        if t == "GLOBAL_POSITION_INT":
            if not self._vehicle_clock(m.time_boot_ms, now):
                return  # reordered datagram: keep the newer one
            x = y = None
            if self.frame is not None and (m.lat != 0 or m.lon != 0):
                x, y = self.frame.to_local(m.lat, m.lon)
            ve, vn = ned_to_enu(m.vx / 100.0, m.vy / 100.0)
            course = None if m.hdg == 65535 else hdg_cdeg_to_enu_rad(m.hdg)
            prev = self.telemetry
            if prev is not None and m.time_boot_ms > prev.time_boot_ms:
                gap_s = (m.time_boot_ms - prev.time_boot_ms) / 1000.0
                self._shortest_position_gap_s = min(self._shortest_position_gap_s, gap_s)
            self.telemetry = Telemetry(m.time_boot_ms, m.lat, m.lon, x, y, ve, vn, course, now)
            self.counters.position_reports += 1
        elif t == "SYSTEM_TIME":
            self._vehicle_clock(m.time_boot_ms, now)
        elif t == "ATTITUDE":
            self._vehicle_clock(m.time_boot_ms, now)  # (a few ms older than a position sent before it: kept)
            self.yaw_rad = compass_to_enu_rad(m.yaw)
            self.yaw_rate_rps = -m.yawspeed  # body z is down: positive yawspeed turns clockwise
            self.yaw_time_boot_ms = m.time_boot_ms
        elif t == "HEARTBEAT":
            self.heartbeat = m
            self.heartbeat_rx = now
            self.custom_mode = m.custom_mode
            self.armed = bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            self.critical = m.system_status == mavlink.MAV_STATE_CRITICAL
            if self.gcs_failsafe and not self.critical:  # cleared, though its STATUSTEXT was lost
                self.gcs_failsafe = False
                self.failsafe_cleared_rx = now
        elif t == "GPS_RAW_INT":
            self.gps_fix_type = m.fix_type
        elif t == "AUTOPILOT_VERSION":
            self.firmware = firmware_version(m.flight_sw_version)
        elif t == "PARAM_VALUE":
            name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
            name = name.rstrip("\x00")
            if name in PARAMS_ASKED and math.isfinite(m.param_value):
                self.autopilot_params[name] = float(f"{m.param_value:.7g}")  # a float32's digits: 0.9, not 0.8999999762
        elif t == "COMMAND_ACK":
            for p in self.pending:
                if not p.done and p.command == m.command:
                    if m.result == MAV_RESULT_IN_PROGRESS:
                        p.deadline = now + self.cfg.command_timeout_s
                        break
                    p.mav_result = m.result
                    p.result = "accepted" if m.result == MAV_RESULT_ACCEPTED else "rejected"
                    break
            self.pending = [p for p in self.pending if not p.done]
            self._next_interval_request(now)
        elif t == "STATUSTEXT":
            text = m.text if isinstance(m.text, str) else m.text.decode("utf-8", "replace")
            text = text.rstrip("\x00")
            self.statustexts.append(text)
            del self.statustexts[:-20]
            parsed = parse_failsafe_text(text)
            if parsed is not None:
                self._failsafe_text(*parsed, text, now)

    def _failsafe_text(self, kind: str, cleared: bool, text: str, now: float) -> None:
        self.failsafe_reports.append(FailsafeReport(kind, cleared, text, now))
        del self.failsafe_reports[:-20]
        if kind in ("EKF", "Battery"):
            return
        if cleared:  # failsafe_trigger's events went off together
            self.gcs_failsafe = False
            if kind == "GCS":
                self.failsafe_cleared_rx = now
        elif kind == "GCS":
            self.gcs_failsafe = True
            self.failsafe_rx = now

    def failsafe_reports_since(self, since: float) -> list[FailsafeReport]:
        return [r for r in self.failsafe_reports if r.rx >= since]

    def heartbeat_gap_s(self, since: float, now: float) -> float:
        """The longest pause in our heartbeats to the vessel (vessel seconds) that ended at or after
        ``since`` (monotonic), the one still open at ``now`` included: did the vessel go without them
        long enough for its GCS failsafe? (A pause of the service, or a send that failed.)"""
        gaps = [g for end, g in self._heartbeat_gaps if end >= since]
        if self._heartbeat_sent_vt is not None:
            gaps.append(self.vehicle_time_s(now) - self._heartbeat_sent_vt)
        return max(gaps, default=0.0)

    def relocalise(self, frame: LocalFrame) -> None:
        """Set the local frame (e.g. from the leader's first fix) and convert the newest fix."""
        self.frame = frame
        t = self.telemetry
        if t is not None and (t.lat_e7 != 0 or t.lon_e7 != 0):
            t.x_m, t.y_m = frame.to_local(t.lat_e7, t.lon_e7)

    # ------------------------------------------------------------ periodic

    def poll(self, now: float | None = None) -> None:
        """Heartbeat when due by the vessel's clock; retry or time out commands; reconnect."""
        now = self.clock() if now is None else now
        self.transport.poll(now)
        vt = self.vehicle_time_s(now)
        period = 1.0 / self.cfg.heartbeat_hz
        nxt = self._next_heartbeat_vt
        if nxt is None or vt >= nxt or nxt - vt > 2 * period:  # > 2 periods ahead: the vessel rebooted
            self.send_heartbeat()
            self._next_heartbeat_vt = vt + period
            last = self._heartbeat_sent_vt
            if last is not None and vt - last >= HEARTBEAT_GAP_FOR_GCS_FAILSAFE_S:
                self._heartbeat_gaps.append((now, vt - last))
                del self._heartbeat_gaps[:-10]
            self._heartbeat_sent_vt = vt
        for p in self.pending:
            if not p.done and now >= p.deadline:
                if p.retries_left > 0:
                    p.retries_left -= 1
                    p.attempts += 1
                    p.deadline = now + self.cfg.command_timeout_s
                    self._send_command_long(p.command, p.params, confirmation=p.attempts - 1)
                else:
                    p.result = "timeout"
        self.pending = [p for p in self.pending if not p.done]
        self._next_interval_request(now)
        self._ask_params(now)
        if self._tlog is not None and now - self._tlog_flushed > 1.0:
            self._tlog.flush()
            self._tlog_flushed = now

    def _ask_params(self, now: float) -> None:
        """PARAM_REQUEST_READ for what the autopilot has not answered yet (usvlink.autopilot.PARAMS_ASKED),
        once its heartbeat is heard, in up to PARAM_ROUNDS rounds a command timeout apart (a parameter
        this firmware lacks is never answered)."""
        if self.heartbeat_rx is None or self._param_rounds >= PARAM_ROUNDS or now < self._param_next_ask:
            return
        missing = [n for n in PARAMS_ASKED if n not in self.autopilot_params]
        if not missing:
            return
        self._param_rounds += 1
        self._param_next_ask = now + self.cfg.command_timeout_s
        for name in missing:
            self.send(self.mav.param_request_read_encode(self.sysid, 1, name.encode("ascii"), -1))
        if self.firmware is None:  # MAV_CMD_REQUEST_MESSAGE; its COMMAND_ACK waits for nobody
            self._send_command_long(mavlink.MAV_CMD_REQUEST_MESSAGE,
                                    (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0))

    def next_deadline(self, now: float) -> float:
        """When poll() next has something to do (monotonic)."""
        t = now + 0.5
        if self._next_heartbeat_vt is not None:
            t = min(t, now + max(self._next_heartbeat_vt - self.vehicle_time_s(now), 0.0) / self.speedup)
        for p in self.pending:
            t = min(t, p.deadline)
        return t

    # ------------------------------------------------------------ output

    def send(self, msg) -> bool:
        s = self.mav.signing
        if s.sign_outgoing:  # keep the 48-bit timestamp near the wall clock and strictly increasing
            s.timestamp = max(s.timestamp, signing_timestamp(self.unix_clock()))
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.counters.tx_messages += 1
        self._tlog_write(buf)
        return self.transport.send(buf)

    def send_heartbeat(self) -> None:
        self.counters.heartbeats_sent += 1
        self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                            mavlink.MAV_STATE_ACTIVE))

    def _send_command_long(self, command: int, params: tuple, confirmation: int = 0) -> None:
        p = tuple(params) + (0.0,) * (7 - len(params))
        self.send(self.mav.command_long_encode(self.sysid, AUTOPILOT_COMPONENT, command, confirmation, *p))

    def command_long(self, command: int, *params: float, now: float | None = None,
                     retries: int | None = None) -> PendingCommand:
        """Send a COMMAND_LONG and track its acknowledgement (retried on timeout)."""
        now = self.clock() if now is None else now
        for p in self.pending:  # a newer request for the same command replaces the old one
            if p.command == command:
                p.result = "superseded"
        self.pending = [p for p in self.pending if not p.done]
        pc = PendingCommand(command, tuple(params), now + self.cfg.command_timeout_s,
                            self.cfg.command_retries if retries is None else retries)
        self.pending.append(pc)
        self._send_command_long(command, pc.params)
        return pc

    def set_mode(self, mode: int, now: float | None = None) -> PendingCommand:
        """MAV_CMD_DO_SET_MODE; confirm from the heartbeat's custom_mode, not only the ack."""
        return self.command_long(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                 mode, now=now)

    def arm(self, force: bool = False, now: float | None = None) -> PendingCommand:
        return self.command_long(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, FORCE_ARM_MAGIC if force else 0,
                                 now=now)

    def request_telemetry(self, rate_hz: float, now: float | None = None) -> None:
        """GLOBAL_POSITION_INT and ATTITUDE at rate_hz (vessel seconds), MAV_CMD_SET_MESSAGE_INTERVAL,
        one after the other: COMMAND_ACK names only the command, so two in flight could not be told
        apart (and a second request would supersede the first, which would then never be retried)."""
        interval_us = 1e6 / rate_hz
        self._interval_requests = [(msg_id, interval_us) for msg_id in
                                   (mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, mavlink.MAVLINK_MSG_ID_ATTITUDE)]
        self._next_interval_request(now)

    def _interval_in_flight(self) -> bool:
        return any(p.command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL and not p.done for p in self.pending)

    def _next_interval_request(self, now: float | None) -> None:
        if self._interval_requests and not self._interval_in_flight():
            msg_id, interval_us = self._interval_requests.pop(0)
            self.command_long(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, interval_us, now=now)

    def take_shortest_position_gap_s(self) -> float:
        """The shortest time_boot_ms gap between two position reports since the last call (inf: none)."""
        gap_s, self._shortest_position_gap_s = self._shortest_position_gap_s, math.inf
        return gap_s

    def cancel_commands(self) -> None:
        """Drop every command waiting for its acknowledgement or its turn: no retry is ever sent."""
        for p in self.pending:
            p.result = "cancelled"
        self.pending = []
        self._interval_requests = []

    def telemetry_request_pending(self) -> bool:
        """Is a telemetry-rate request still queued or waiting for its acknowledgement?"""
        return bool(self._interval_requests) or self._interval_in_flight()

    def _time_boot_ms(self, now: float) -> int:
        return int(self.vehicle_time_s(now) * 1000) & 0xFFFFFFFF

    def send_velocity(self, vx_east_mps: float, vy_north_mps: float, now: float | None = None) -> None:
        """A velocity-only guided target (type_mask 3559): course atan2, speed |v|; expires after GUID_TIMEOUT."""
        now = self.clock() if now is None else now
        self.counters.velocity_targets += 1
        self.send(self.mav.set_position_target_global_int_encode(
            self._time_boot_ms(now), self.sysid, AUTOPILOT_COMPONENT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            TYPE_MASK_VELOCITY, 0, 0, 0.0, vy_north_mps, vx_east_mps, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def send_heading(self, heading_enu_rad: float, now: float | None = None) -> None:
        """A heading-only guided target (type_mask 2559): stop and turn on the spot to that heading;
        expires after GUID_TIMEOUT. A velocity target cannot say this: Rover takes the course of a
        zero vector as atan2(0, 0), north, and would turn the boat north."""
        now = self.clock() if now is None else now
        self.counters.heading_targets += 1
        self.send(self.mav.set_position_target_global_int_encode(
            self._time_boot_ms(now), self.sysid, AUTOPILOT_COMPONENT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            TYPE_MASK_HEADING, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, enu_to_compass_rad(heading_enu_rad), 0.0))

    def send_stop(self, now: float | None = None) -> None:
        """A zero velocity in the boat's own frame (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED, type_mask
        3559): Rover turns the course atan2(0, 0) by its own yaw, so it keeps its heading at speed 0 (SITL's
        speed controller then backs it off at 7-10 cm/s); expires after GUID_TIMEOUT."""
        now = self.clock() if now is None else now
        self.counters.stop_targets += 1
        self.send(self.mav.set_position_target_local_ned_encode(
            self._time_boot_ms(now), self.sysid, AUTOPILOT_COMPONENT, mavlink.MAV_FRAME_BODY_NED,
            TYPE_MASK_VELOCITY, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))

    def send_position(self, x_m: float, y_m: float, now: float | None = None) -> None:
        """A position-only guided target (type_mask 3580) at a local point; held, never expires."""
        if self.frame is None:
            raise RuntimeError("no local frame yet")
        now = self.clock() if now is None else now
        lat, lon = self.frame.to_global(x_m, y_m)
        self.counters.position_targets += 1
        self.send(self.mav.set_position_target_global_int_encode(
            self._time_boot_ms(now), self.sysid, AUTOPILOT_COMPONENT, mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            TYPE_MASK_POSITION, int(round(lat)), int(round(lon)), 0.0, 0, 0, 0, 0, 0, 0, 0, 0))

    # ------------------------------------------------------------ tlog

    def _tlog_write(self, buf: bytes) -> None:
        if self._tlog is not None:  # pymavlink tlog: big-endian uint64 unix microseconds, then the frame
            self._tlog.write(struct.pack(">Q", int(self.unix_clock() * 1e6)) + bytes(buf))

    def close(self) -> None:
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None
        self.transport.close()
