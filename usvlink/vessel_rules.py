"""One vessel's operator's rules and autopilot state: a pure state machine.

Observations in (:class:`Observation`: the heartbeat's mode, arming and CRITICAL
state, the failsafe texts, our own heartbeat pauses, the vessel's clock; and at each
tick its telemetry freshness), decisions out (:class:`Decision`: arm, a mode to ask
for, the telemetry rates to ask for, release the vessel for good) and events with
their reasons. No socket, no clock of its own, no I/O: the shell
(usvlink/service.py) builds the observation from the vessel's link and carries the
decisions out.

Phases: waiting -> arming -> to-guided -> active (steered) -> station (LOITER or
HOLD at the goal, by our hand); failsafe (its GCS failsafe acted: an obstacle until
it clears, then back); hands-off (never commanded again).

Times: ``*_rx`` are the shell's monotonic arrival times (only compared with each
other); ``*_vt`` are the vessel's own clock (time_boot_ms), in seconds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Optional

from usvlink.mavlink.link import (FAILSAFE_MODES, GUIDED, HEARTBEAT_GAP_FOR_GCS_FAILSAFE_S, HOLD, LOITER, MODE_NAMES,
                                  FailsafeReport)

ARM_RETRY_S = 2.0    # vessel seconds between normal arm attempts while the EKF is not ready
MODE_RETRY_S = 1.0   # vessel seconds between GUIDED requests until the heartbeat confirms

STARTING_PHASES = ("waiting", "arming", "to-guided")
# the modes this service puts a vessel in (GUIDED to steer, LOITER or HOLD at the goal, HOLD at shutdown):
# a vessel found armed in any other at start-up is someone's hand at work
SERVICE_MODES = frozenset((GUIDED, HOLD, LOITER))
STEERED_PHASES = ("active", "station")


@dataclass(slots=True)
class Observation:
    """What the link knows of the vessel, as the rules need it (built by the shell from its VesselLink)."""

    vehicle_time_s: float            # the vessel's clock now
    heartbeat_rx: Optional[float]    # its newest heartbeat (None: none yet)
    custom_mode: Optional[int] = None
    armed: bool = False
    critical: bool = False           # HEARTBEAT.system_status CRITICAL: a failsafe has acted
    gcs_failsafe: bool = False       # "GCS Failsafe" said and not cleared
    failsafe_rx: Optional[float] = None          # the newest "GCS Failsafe"
    failsafe_cleared_rx: Optional[float] = None  # the newest "GCS Failsafe Cleared"
    failsafe_reports: tuple[FailsafeReport, ...] = ()  # its recent failsafe texts, oldest first
    heartbeat_gap_s: float = 0.0     # our longest heartbeat pause (vessel s) since the rules' confirmed_rx
    has_gps_fix: bool = False
    has_position: bool = False       # a position in the local frame
    arm_text: str = ""               # its newest STATUSTEXT about arming
    reboots: int = 0                 # reboots of its autopilot seen by the link
    reboot_text: str = ""            # how the newest showed ("its clock went back from 812.3 s to 1.2 s")
    clock_unknown: bool = False      # heard again after a silence, no time_boot_ms yet: rebooted or not?

    @property
    def mode_name(self) -> str:
        return "none" if self.custom_mode is None else MODE_NAMES.get(self.custom_mode, str(self.custom_mode))

    @property
    def in_guided(self) -> bool:
        return self.custom_mode == GUIDED


class Decision(NamedTuple):
    """One thing for the shell to do: ("arm", force), ("mode", custom_mode), ("telemetry", None): ask for
    the control-rate streams, ("clock", None): ask for its clock (did it reboot?), ("release", None):
    cancel every command in flight and leave the vessel alone for good, ("event", text, reason):
    ``reason`` names the cause, for the log's field."""

    kind: str
    value: object = None
    reason: str = ""


NOTHING: tuple = ()  # the common answer, shared (no allocation)


@dataclass(eq=False, slots=True)
class VesselRules:
    """The operator's rules for one vessel we drive; see the module docstring."""

    id: str
    arm: bool = True          # startup.arm
    force_arm: bool = False   # startup.force_arm
    take_armed: bool = False  # startup.take_armed
    rejoin_after_reboot: bool = False  # startup.rejoin_after_reboot
    phase: str = "waiting"
    hands_off_reason: str = ""
    expected_mode: Optional[int] = None  # the mode we put it in (hands-off when it leaves it)
    leaving_mode: Optional[int] = None   # the mode we are taking it out of, until the heartbeat confirms
    commanded: bool = False  # we changed its mode or sent it targets: HOLD at shutdown
    confirmed_rx: float = -math.inf      # the last heartbeat showing expected_mode
    lost_contact: bool = False  # stale since then (a failsafe's STATUSTEXT may have been lost with the link)
    failsafe_mode: Optional[int] = None  # the mode the vessel's own failsafe put it in
    resume_phase: str = "active"         # what a cleared failsafe returns to
    next_arm_vt: float = -math.inf
    next_mode_vt: float = -math.inf
    intervals_requested: bool = False
    was_fresh: bool = False
    arm_sent: bool = False  # we asked it to arm: armed from then on is our doing
    reboots_seen: int = 0
    heartbeat_deferred: bool = False  # a heartbeat waits for the vessel's clock to be judged

    # ------------------------------------------------------------ start-up

    @staticmethod
    def missing(obs: Observation) -> str:
        """What the vessel still lacks before it can be armed ("" when nothing)."""
        if obs.heartbeat_rx is None:
            return "no heartbeat"
        if not obs.has_gps_fix:
            return "no GPS fix"
        if not obs.has_position:
            return "no position"
        return ""

    def startup(self, obs: Observation) -> list:
        """Advance start-up by one step: telemetry rates once it is heard, arm (retried, forced only if
        configured), GUIDED (asked until the heartbeat confirms it)."""
        out = []
        vt = obs.vehicle_time_s
        if self.phase not in STARTING_PHASES:
            return out
        if (obs.heartbeat_rx is not None and obs.armed and not self.take_armed and not self.arm_sent
                and not self.commanded and obs.custom_mode not in SERVICE_MODES):
            return self.hands_off(f"armed in {obs.mode_name} at start-up, a mode this service does not set "
                                  f"(startup.take_armed: false)")
        if self.phase == "waiting":
            if obs.heartbeat_rx is not None and not self.intervals_requested:
                out.append(Decision("telemetry"))
                self.intervals_requested = True
            if self.missing(obs):
                return out
            self.phase = "arming"
        if self.phase == "arming":
            if obs.armed or not self.arm:
                self.phase = "to-guided"
            else:
                if vt >= self.next_arm_vt:
                    out.append(Decision("arm", self.force_arm))
                    self.arm_sent = True
                    self.next_arm_vt = vt + ARM_RETRY_S
                return out
        if self.phase == "to-guided":
            if obs.in_guided and (obs.armed or not self.arm):
                self.phase = "active"
                self.confirmed_rx = obs.heartbeat_rx  # failsafes before we had it are not ours to judge
                self.expected_mode = GUIDED
                self.commanded = True
                self.was_fresh = True
                out.append(Decision("event", "in GUIDED (confirmed by heartbeat)" + (", armed" if obs.armed else "")))
            elif vt >= self.next_mode_vt:
                out.append(Decision("mode", GUIDED))
                self.commanded = True  # from here on it gets HOLD at shutdown
                self.next_mode_vt = vt + MODE_RETRY_S
        return out

    def startup_report(self, obs: Observation) -> str:
        if self.phase == "hands-off":
            return f"hands-off ({self.hands_off_reason})"
        if self.phase == "waiting":
            return self.missing(obs) or "waiting"
        if self.phase == "arming":
            return "not armed yet" + (f" ({obs.arm_text})" if obs.arm_text else "")
        if self.phase == "to-guided":
            return f"not in GUIDED yet (mode {obs.mode_name})"
        return "ready"

    # ------------------------------------------------------------ heartbeats

    def wants_heartbeats(self) -> bool:
        """Does a new observation matter even without a new heartbeat? (In a failsafe, the texts do; a
        heartbeat put off until the vessel's clock is known is judged as soon as it is.)"""
        return self.phase == "failsafe" or self.heartbeat_deferred

    def on_reboot(self, obs: Observation) -> list:
        """Its autopilot rebooted (the link saw its clock start again): named, and hands-off unless
        startup.rejoin_after_reboot, which starts the vessel up again (arm, GUIDED) to rejoin."""
        if obs.reboots == self.reboots_seen:
            return NOTHING
        self.reboots_seen = obs.reboots
        said = Decision("event", f"rebooted ({obs.reboot_text})")
        if self.phase == "hands-off":
            return [said]
        if self.phase in STARTING_PHASES and not self.commanded:  # not ours yet: its start-up begins again
            self.phase = "waiting"
            self.intervals_requested = self.arm_sent = False
            self.next_arm_vt = self.next_mode_vt = -math.inf
            return [said]
        if not self.rejoin_after_reboot:
            return [said, *self.hands_off("its autopilot rebooted (startup.rejoin_after_reboot: false)")]
        self.phase = "waiting"
        self.commanded = False
        self.expected_mode = self.leaving_mode = self.failsafe_mode = None
        self.intervals_requested = self.arm_sent = self.lost_contact = self.was_fresh = False
        self.heartbeat_deferred = False
        self.next_arm_vt = self.next_mode_vt = -math.inf  # its clock started again
        return [said, Decision("event", "starting it up again to rejoin (startup.rejoin_after_reboot); an obstacle "
                                        "meanwhile")]

    def on_heartbeat(self, obs: Observation) -> list:
        """Hands-off when a vessel we steer leaves the mode we put it in by someone else's hand, or
        reports a failsafe of its own; the failsafe phase when its GCS failsafe did it. Heard again after a
        silence, its heartbeat waits until its clock says whether it rebooted meanwhile (on_reboot)."""
        was_deferred = self.heartbeat_deferred
        self.heartbeat_deferred = obs.clock_unknown and self.phase != "hands-off"
        if self.heartbeat_deferred:
            return NOTHING if was_deferred else [Decision("clock")]
        if self.phase == "failsafe":
            return self._failsafe_step(obs)
        if self.phase not in STEERED_PHASES or obs.heartbeat_rx is None:
            return NOTHING
        own = self._boat_failsafe(obs)
        if own is not None:
            return self.hands_off(own)
        if obs.custom_mode == self.expected_mode:
            self.leaving_mode = None  # our own mode change is confirmed
            if obs.armed:
                self.confirmed_rx = obs.heartbeat_rx
                self.lost_contact = False
                return NOTHING
        elif obs.custom_mode == self.leaving_mode:
            return NOTHING  # we asked for another mode; its heartbeat has not caught up yet
        got = obs.mode_name + ("" if obs.armed else ", disarmed")
        was = MODE_NAMES.get(self.expected_mode, self.expected_mode)
        if obs.armed and obs.custom_mode in FAILSAFE_MODES and self._gcs_failsafe_seen(obs):
            self.phase = "failsafe"
            self.failsafe_mode = obs.custom_mode
            self.resume_phase = "station" if self.expected_mode != GUIDED else "active"
            self.next_mode_vt = -math.inf
            return [Decision("event", f"GCS failsafe: left {was} for {got} by itself; an obstacle until it "
                                      f"clears, then back to {was}", "GCS failsafe")]
        if obs.critical:
            return self.hands_off(f"a failsafe of its own put it in {got} (CRITICAL heartbeat; "
                                  f"no failsafe STATUSTEXT received)")
        return self.hands_off(f"left {was} by another hand ({got})")

    def _ours_possible(self, obs: Observation) -> bool:
        """Could our heartbeats have stopped reaching the vessel since it last confirmed our mode? Its
        telemetry went stale (a link loss is both ways), or we paused sending them long enough."""
        return self.lost_contact or obs.heartbeat_gap_s >= HEARTBEAT_GAP_FOR_GCS_FAILSAFE_S

    def _reports_since_confirmed(self, obs: Observation) -> list:
        return [r for r in obs.failsafe_reports if r.rx >= self.confirmed_rx]

    def _gcs_failsafe_seen(self, obs: Observation) -> bool:
        """Did the vessel's GCS failsafe act since it last confirmed our mode? "GCS Failsafe" (or
        "... Cleared" when the trigger was lost), or a "Radio Failsafe" text or CRITICAL heartbeat
        while our heartbeats could not reach it: Rover announces its GCS failsafe as "Radio
        Failsafe" (see usvlink.mavlink.link), and a text may be lost with the link."""
        texts = [t for t in (obs.failsafe_rx, obs.failsafe_cleared_rx) if t is not None]
        if obs.gcs_failsafe or any(t >= self.confirmed_rx for t in texts):
            return True
        triggered = obs.critical or any(not r.cleared for r in self._reports_since_confirmed(obs))
        return triggered and self._ours_possible(obs)

    def _boat_failsafe(self, obs: Observation) -> Optional[str]:
        """A failsafe of the vessel's own reported since it last confirmed our mode, as a hands-off
        reason naming it; None if none. Battery and EKF failsafes say so; the radio failsafe by its
        clearance ("Radio Failsafe Cleared": the RC link was what went last), or by "Radio Failsafe"
        while our heartbeats were reaching the vessel (then the GCS failsafe cannot have done it)."""
        for r in reversed(self._reports_since_confirmed(obs)):
            if r.kind in ("Battery", "EKF") or (r.kind != "GCS" and (r.cleared or not self._ours_possible(obs))):
                if obs.armed and obs.custom_mode == self.expected_mode and not r.cleared \
                        and (obs.heartbeat_rx is None or obs.heartbeat_rx <= r.rx):
                    # the autopilot says its failsafe and changes mode together; the heartbeat after
                    # the text tells what it did (named on the text alone, a HOLD read as "left it");
                    # one read in the same datagram batch may have been sent before the text
                    return None
                if not obs.armed:
                    did = "disarmed it"
                elif obs.custom_mode == self.expected_mode:
                    did = f"left it in {obs.mode_name}"
                else:
                    did = f"put it in {obs.mode_name}"
                return f"{r.kind} failsafe {did}" + (f": {r.text}" if r.kind == "Battery" else "")
        return None

    def _failsafe_step(self, obs: Observation) -> list:
        """In its own failsafe mode: wait until the failsafe clears (our heartbeats reach it again), then
        ask for the mode we had it in, until the heartbeat confirms; any other mode change meanwhile
        is the operator's: hands-off."""
        own = self._boat_failsafe(obs)
        if own is not None:
            return self.hands_off(own)
        target = GUIDED if self.resume_phase == "active" else self.expected_mode
        if obs.custom_mode == target and obs.armed:
            self.phase = self.resume_phase
            self.confirmed_rx = obs.heartbeat_rx
            self.lost_contact = False
            self.leaving_mode = None
            return [Decision("event", f"failsafe cleared: back in {MODE_NAMES[target]} (confirmed by heartbeat), "
                                      f"rejoins")]
        if obs.custom_mode != self.failsafe_mode or not obs.armed:
            got = obs.mode_name + ("" if obs.armed else ", disarmed")
            return self.hands_off(f"changed to {got} by another hand during its failsafe")
        if obs.gcs_failsafe or obs.critical:
            return NOTHING
        if obs.vehicle_time_s >= self.next_mode_vt:
            self.next_mode_vt = obs.vehicle_time_s + MODE_RETRY_S
            return [Decision("mode", target)]
        return NOTHING

    def hands_off(self, reason: str) -> list:
        """Never command the vessel again, not even HOLD at shutdown, nor retry what was in flight (a
        GUIDED request over the operator's mode)."""
        self.phase = "hands-off"
        self.hands_off_reason = reason
        self.commanded = False
        return [Decision("release"),
                Decision("event", f"hands-off: {reason}; never commanded again, now an obstacle", reason)]

    # ------------------------------------------------------------ each tick

    def on_tick(self, fresh: bool, age_s: float) -> Optional[str]:
        """Freshness at a tick: steered only while fresh; an event when that changes."""
        steered_phase = self.phase in STEERED_PHASES
        event = None
        if steered_phase and fresh != self.was_fresh:
            event = ("telemetry fresh again: rejoins" if fresh else
                     f"telemetry stale ({age_s:.1f} s): not commanded, an obstacle")
        self.was_fresh = fresh
        if steered_phase and not fresh:
            self.lost_contact = True
        return event

    def status(self, fresh: bool) -> str:
        """This tick: "row" (steered), else why the vessel is an obstacle ("stale", "hands-off", a phase)."""
        if self.phase in STEERED_PHASES:
            return "row" if fresh else "stale"
        return self.phase if self.phase == "hands-off" or fresh else "stale"

    @property
    def steered(self) -> bool:
        return self.phase in STEERED_PHASES

    def to_station_mode(self, mode: int) -> None:
        """We put it in LOITER or HOLD at the goal: our own hand, its new expected mode."""
        self.leaving_mode = self.expected_mode
        self.expected_mode = mode
        self.phase = "station"

    def stopping(self) -> bool:
        """Shutdown's HOLD goes to it: commanded and not hands-off."""
        return self.commanded and self.phase != "hands-off"
