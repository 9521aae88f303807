"""The operator's rules and the reading of failsafes (usvlink.vessel_rules), one rule of docs/service.md
("How the service behaves") per test, on observations alone: no socket, no clock."""
from __future__ import annotations

from dataclasses import replace

from usvlink.mavlink.link import FailsafeReport
from usvlink.vessel_rules import ARM_RETRY_S, MODE_RETRY_S, Decision, Observation, VesselRules

HOLD, LOITER, RTL, GUIDED, MANUAL = 4, 5, 11, 15, 0


def kinds(decisions) -> list:
    return [d.kind for d in decisions]


def events(decisions) -> list:
    return [d.value for d in decisions if d.kind == "event"]


def ready_obs(**kw) -> Observation:
    """A vessel heard, with a fix and a position, armed, in GUIDED."""
    base = dict(vehicle_time_s=10.0, heartbeat_rx=100.0, custom_mode=GUIDED, armed=True, has_gps_fix=True,
                has_position=True)
    return Observation(**{**base, **kw})


def active_rules(confirmed_rx: float = 100.0) -> VesselRules:
    """A vessel steered in GUIDED, its mode last confirmed by the heartbeat at ``confirmed_rx``."""
    r = VesselRules("usv1")
    d = r.startup(ready_obs(heartbeat_rx=confirmed_rx))
    assert r.phase == "active" and r.commanded and events(d) == ["in GUIDED (confirmed by heartbeat), armed"]
    return r


def hb(rx: float, mode: int, armed: bool = True, **kw) -> Observation:
    return ready_obs(heartbeat_rx=rx, custom_mode=mode, armed=armed, **kw)


def report(kind: str, text: str, rx: float, cleared: bool = False) -> FailsafeReport:
    return FailsafeReport(kind, cleared, text, rx)


# ------------------------------------------------------------ start-up

def test_start_up_says_what_each_vessel_lacks():
    r = VesselRules("usv0")
    assert r.startup_report(Observation(vehicle_time_s=0.0, heartbeat_rx=None)) == "no heartbeat"
    assert r.startup(Observation(vehicle_time_s=0.0, heartbeat_rx=None)) == []
    heard = Observation(vehicle_time_s=1.0, heartbeat_rx=5.0, custom_mode=HOLD)
    assert kinds(r.startup(heard)) == ["telemetry"]  # the control-rate streams, asked once it is heard
    assert r.startup(heard) == [] and r.phase == "waiting"
    assert r.startup_report(heard) == "no GPS fix"
    assert r.startup_report(replace(heard, has_gps_fix=True)) == "no position"


def test_armed_in_a_mode_the_service_does_not_set_is_hands_off_at_start_up():
    for mode, name in ((MANUAL, "MANUAL"), (1, "ACRO"), (10, "AUTO")):
        r = VesselRules("usv1")
        d = r.startup(ready_obs(custom_mode=mode))
        assert r.phase == "hands-off" and kinds(d) == ["release", "event"] and not r.commanded
        assert r.hands_off_reason.startswith(f"armed in {name} at start-up")
        assert r.startup(ready_obs(custom_mode=GUIDED)) == []  # for good
        assert r.startup_report(ready_obs()) == f"hands-off ({r.hands_off_reason})"
    for mode in (GUIDED, HOLD, LOITER):  # a restart after our own GUIDED, HOLD or LOITER: taken back
        r = VesselRules("usv1")
        r.startup(ready_obs(custom_mode=mode))
        assert r.phase != "hands-off"


def test_take_armed_takes_a_boat_armed_in_manual_and_our_own_arm_is_never_mistaken_for_one():
    r = VesselRules("usv1", take_armed=True)
    assert kinds(r.startup(ready_obs(custom_mode=MANUAL))) == ["telemetry", "mode"] and r.phase == "to-guided"
    r = VesselRules("usv1")
    assert kinds(r.startup(ready_obs(custom_mode=MANUAL, armed=False))) == ["telemetry", "arm"]
    assert kinds(r.startup(ready_obs(custom_mode=MANUAL, armed=True))) == ["mode"]  # armed by us
    assert r.phase == "to-guided"


def test_a_heartbeat_after_a_silence_waits_for_the_clock_then_a_reboot_is_named_and_hands_off():
    r = active_rules()
    heard_again = hb(200.0, MANUAL, armed=False, clock_unknown=True)
    assert r.on_heartbeat(heard_again) == [Decision("clock")]  # asked once, judged later
    assert r.wants_heartbeats() and not r.on_heartbeat(heard_again) and r.phase == "active"
    d = r.on_reboot(replace(heard_again, reboots=1, reboot_text="its clock went back from 9.6 s to 0.3 s"))
    assert events(d) == ["rebooted (its clock went back from 9.6 s to 0.3 s)",
                         "hands-off: its autopilot rebooted (startup.rejoin_after_reboot: false); never commanded "
                         "again, now an obstacle"]
    assert r.phase == "hands-off" and not r.commanded
    assert not r.on_reboot(replace(heard_again, reboots=1))  # once per reboot


def test_with_rejoin_after_reboot_a_rebooted_vessel_starts_up_again():
    r = VesselRules("usv1", rejoin_after_reboot=True)
    r.startup(ready_obs(heartbeat_rx=100.0))
    d = r.on_reboot(hb(200.0, MANUAL, armed=False, reboots=1, reboot_text="x", vehicle_time_s=0.5))
    assert events(d)[0] == "rebooted (x)" and r.phase == "waiting" and not r.commanded
    assert kinds(r.startup(hb(201.0, MANUAL, armed=False, vehicle_time_s=0.6))) == ["telemetry", "arm"]


def test_a_clock_that_came_back_without_a_reboot_lets_the_heartbeat_be_judged():
    r = active_rules()
    assert r.on_heartbeat(hb(200.0, GUIDED, clock_unknown=True)) == [Decision("clock")]
    assert not r.on_heartbeat(hb(200.0, GUIDED)) and r.phase == "active" and not r.wants_heartbeats()


def test_a_normal_arm_is_retried_until_the_ekf_is_ready_and_never_forced():
    r = VesselRules("usv0")
    obs = ready_obs(custom_mode=HOLD, armed=False, vehicle_time_s=0.0, arm_text="Arm: EKF not ready")
    assert kinds(r.startup(obs)) == ["telemetry", "arm"] and r.phase == "arming"
    assert r.startup_report(obs) == "not armed yet (Arm: EKF not ready)"
    assert r.startup(replace(obs, vehicle_time_s=ARM_RETRY_S - 0.1)) == []  # not before the retry time
    again = r.startup(replace(obs, vehicle_time_s=ARM_RETRY_S))
    assert again == [Decision("arm", False)]
    forced = VesselRules("usv0", force_arm=True)
    assert Decision("arm", True) in forced.startup(obs)  # only with startup.force_arm


def test_guided_is_asked_for_until_the_heartbeat_confirms_it():
    r = VesselRules("usv0")
    obs = ready_obs(custom_mode=HOLD, vehicle_time_s=0.0)
    assert kinds(r.startup(obs)) == ["telemetry", "mode"] and r.phase == "to-guided" and r.commanded
    assert r.startup_report(obs) == "not in GUIDED yet (mode HOLD)"
    assert r.startup(replace(obs, vehicle_time_s=MODE_RETRY_S / 2)) == []
    assert r.startup(replace(obs, vehicle_time_s=MODE_RETRY_S)) == [Decision("mode", GUIDED)]
    done = r.startup(replace(obs, custom_mode=GUIDED, vehicle_time_s=1.5))
    assert r.phase == "active" and events(done) == ["in GUIDED (confirmed by heartbeat), armed"]
    assert r.startup_report(obs) == "ready"


def test_without_startup_arm_a_disarmed_vessel_goes_to_guided():
    r = VesselRules("usv0", arm=False)
    r.startup(ready_obs(custom_mode=HOLD, armed=False))
    assert r.phase == "to-guided"
    assert events(r.startup(ready_obs(armed=False))) == ["in GUIDED (confirmed by heartbeat)"]


# ------------------------------------------------------------ the operator's rules

def test_a_vessel_that_leaves_guided_by_another_hand_is_hands_off_for_good():
    r = active_rules()
    assert r.on_heartbeat(hb(101.0, GUIDED)) == () and r.confirmed_rx == 101.0
    d = r.on_heartbeat(hb(102.0, MANUAL))
    assert kinds(d) == ["release", "event"]  # commands in flight cancelled, off the bus's list
    assert r.phase == "hands-off" and r.hands_off_reason == "left GUIDED by another hand (MANUAL)"
    assert "never commanded again" in events(d)[0]
    assert not r.stopping()  # not even HOLD at shutdown
    assert r.on_heartbeat(hb(103.0, GUIDED)) == () and r.phase == "hands-off"  # back in GUIDED: still hands-off
    assert r.status(fresh=True) == "hands-off" and not r.steered


def test_a_disarmed_vessel_is_hands_off():
    r = active_rules()
    r.on_heartbeat(hb(101.0, GUIDED, armed=False))
    assert r.phase == "hands-off" and r.hands_off_reason == "left GUIDED by another hand (GUIDED, disarmed)"


def test_a_stale_vessel_is_not_commanded_an_obstacle_and_rejoins_when_fresh():
    r = active_rules()
    assert r.on_tick(True, 0.1) is None and r.status(True) == "row"
    assert r.on_tick(False, 1.7) == "telemetry stale (1.7 s): not commanded, an obstacle"
    assert r.status(False) == "stale" and r.lost_contact
    assert r.on_tick(False, 2.0) is None  # said once
    assert r.on_tick(True, 0.05) == "telemetry fresh again: rejoins" and r.status(True) == "row"
    assert r.stopping()


def test_our_own_station_mode_is_not_another_hand():
    r = active_rules()
    r.to_station_mode(LOITER)
    assert r.phase == "station" and r.steered
    assert r.on_heartbeat(hb(101.0, GUIDED)) == ()  # its heartbeat has not caught up yet
    assert r.on_heartbeat(hb(102.0, LOITER)) == () and r.confirmed_rx == 102.0
    r.on_heartbeat(hb(103.0, GUIDED))  # now someone else's hand
    assert r.phase == "hands-off" and r.hands_off_reason == "left LOITER by another hand (GUIDED)"


# ------------------------------------------------------------ failsafes

def test_a_gcs_failsafe_is_ours_to_recover_an_obstacle_until_it_clears_then_guided():
    r = active_rules()
    fs = [report("GCS", "GCS Failsafe", 104.0)]
    d = r.on_heartbeat(hb(105.0, HOLD, critical=True, gcs_failsafe=True, failsafe_rx=104.0, failsafe_reports=fs))
    assert r.phase == "failsafe" and events(d) == [
        "GCS failsafe: left GUIDED for HOLD by itself; an obstacle until it clears, then back to GUIDED"]
    assert r.status(True) == "failsafe" and not r.steered  # an obstacle, not commanded
    assert r.wants_heartbeats()  # its texts matter between heartbeats
    # while the failsafe is on, nothing is asked of it
    assert r.on_heartbeat(hb(106.0, HOLD, critical=True, gcs_failsafe=True, failsafe_rx=104.0,
                             failsafe_reports=fs)) == ()
    cleared = fs + [report("GCS", "GCS Failsafe Cleared", 107.0, cleared=True)]
    obs = hb(107.5, HOLD, failsafe_rx=104.0, failsafe_cleared_rx=107.0, failsafe_reports=cleared, vehicle_time_s=20.0)
    assert r.on_heartbeat(obs) == [Decision("mode", GUIDED)]
    assert r.on_heartbeat(replace(obs, vehicle_time_s=20.5)) == ()  # retried once a vessel second
    assert r.on_heartbeat(replace(obs, vehicle_time_s=21.0)) == [Decision("mode", GUIDED)]
    back = r.on_heartbeat(replace(obs, heartbeat_rx=108.0, custom_mode=GUIDED))
    assert r.phase == "active"
    assert events(back) == ["failsafe cleared: back in GUIDED (confirmed by heartbeat), rejoins"]
    assert r.confirmed_rx == 108.0


def test_a_radio_failsafe_while_our_heartbeats_reach_the_boat_is_hands_off_naming_it():
    r = active_rules()
    fs = [report("Radio", "Radio Failsafe", 104.0)]
    r.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=fs))
    assert r.phase == "hands-off" and r.hands_off_reason == "Radio failsafe put it in HOLD"


def test_a_failsafe_text_before_the_heartbeat_that_shows_its_mode_waits_for_that_heartbeat():
    """The autopilot says "Radio Failsafe" and changes mode together, but the text can come before the
    next heartbeat: judged on the text alone the boat, still reported in GUIDED, read as "left it in
    GUIDED" (seen once in a loaded CI run). The heartbeat after the text tells what the failsafe did."""
    r = active_rules()
    fs = [report("Radio", "Radio Failsafe", 104.0)]
    assert not r.on_heartbeat(hb(103.0, GUIDED, failsafe_reports=fs)) and r.phase == "active"
    # a heartbeat read at the same moment as the text (one batch of datagrams) may be the one before it
    assert not r.on_heartbeat(hb(104.0, GUIDED, failsafe_reports=fs)) and r.phase == "active"
    r.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=fs))
    assert r.phase == "hands-off" and r.hands_off_reason == "Radio failsafe put it in HOLD"
    # a failsafe that leaves the mode as it is is named so once a heartbeat after it says so
    r = active_rules()
    fs = [report("Battery", "Battery 1 is low 10.10V used 5 mAh", 104.0)]
    assert not r.on_heartbeat(hb(103.0, GUIDED, failsafe_reports=fs)) and r.phase == "active"
    r.on_heartbeat(hb(105.0, GUIDED, failsafe_reports=fs))
    assert r.phase == "hands-off" and r.hands_off_reason.startswith("Battery failsafe left it in GUIDED")


def test_radio_failsafe_after_a_link_loss_or_a_heartbeat_pause_is_taken_as_ours():
    """Rover announces its GCS failsafe as "Radio Failsafe" (FS_THR_ENABLE on): after a link loss (stale
    telemetry) or a 2 s pause of our heartbeats it is read as a GCS failsafe."""
    fs = [report("Radio", "Radio Failsafe", 104.0)]
    stale = active_rules()
    stale.on_tick(False, 2.0)
    stale.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=fs))
    assert stale.phase == "failsafe"
    paused = active_rules()
    paused.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=fs, heartbeat_gap_s=2.0))
    assert paused.phase == "failsafe"
    short = active_rules()
    short.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=fs, heartbeat_gap_s=1.9))
    assert short.phase == "hands-off"


def test_a_failsafe_taken_as_ours_that_clears_as_radio_was_the_radios_hands_off():
    r = active_rules()
    r.on_tick(False, 2.0)
    fs = [report("Radio", "Radio Failsafe", 104.0)]
    r.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=fs))
    assert r.phase == "failsafe"
    fs = fs + [report("Radio", "Radio Failsafe Cleared", 109.0, cleared=True)]
    d = r.on_heartbeat(hb(110.0, HOLD, failsafe_reports=fs))
    assert r.phase == "hands-off" and r.hands_off_reason == "Radio failsafe put it in HOLD"
    assert Decision("mode", GUIDED) not in d  # never asked for GUIDED


def test_battery_and_ekf_failsafes_are_hands_off_their_reasons_naming_them():
    battery = active_rules()
    text = "Battery 1 is low 10.10V used 5 mAh"
    battery.on_heartbeat(hb(105.0, RTL, failsafe_reports=[report("Battery", text, 104.0)]))
    assert battery.hands_off_reason == f"Battery failsafe put it in RTL: {text}"
    ekf = active_rules()
    ekf.on_heartbeat(hb(105.0, HOLD, critical=True, failsafe_reports=[report("EKF", "EKF failsafe", 104.0)]))
    assert ekf.hands_off_reason == "EKF failsafe put it in HOLD"
    none = active_rules()  # FS action none: still in GUIDED, it stops when our targets time out
    none.on_heartbeat(hb(105.0, GUIDED, failsafe_reports=[report("EKF", "EKF failsafe", 104.0)]))
    assert none.hands_off_reason == "EKF failsafe left it in GUIDED"
    disarmed = active_rules()
    disarmed.on_heartbeat(hb(105.0, GUIDED, armed=False, failsafe_reports=[report("Battery", text, 104.0)]))
    assert disarmed.hands_off_reason == f"Battery failsafe disarmed it: {text}"


def test_a_failsafe_reported_before_we_took_the_boat_is_not_ours_to_judge():
    r = active_rules(confirmed_rx=100.0)
    early = [report("EKF", "EKF failsafe", 90.0)]
    assert r.on_heartbeat(hb(101.0, GUIDED, failsafe_reports=early)) == () and r.phase == "active"


def test_hold_with_a_critical_heartbeat_and_no_text_and_no_link_loss_is_a_failsafe_of_its_own():
    r = active_rules()
    r.on_heartbeat(hb(105.0, HOLD, critical=True))
    assert r.phase == "hands-off"
    assert r.hands_off_reason == ("a failsafe of its own put it in HOLD (CRITICAL heartbeat; "
                                  "no failsafe STATUSTEXT received)")
    lost = active_rules()  # the same after a link loss: its text may have been lost with the link
    lost.on_tick(False, 2.0)
    lost.on_heartbeat(hb(105.0, HOLD, critical=True))
    assert lost.phase == "failsafe"


def test_a_mode_change_during_a_gcs_failsafe_is_hands_off_for_good():
    r = active_rules()
    fs = [report("GCS", "GCS Failsafe", 104.0)]
    r.on_heartbeat(hb(105.0, HOLD, critical=True, gcs_failsafe=True, failsafe_rx=104.0, failsafe_reports=fs))
    d = r.on_heartbeat(hb(106.0, MANUAL, gcs_failsafe=True, failsafe_rx=104.0, failsafe_reports=fs))
    assert kinds(d) == ["release", "event"]
    assert r.hands_off_reason == "changed to MANUAL by another hand during its failsafe"


def test_a_gcs_failsafe_at_a_station_returns_to_the_station_mode():
    r = active_rules()
    r.to_station_mode(LOITER)
    r.on_heartbeat(hb(101.0, LOITER))
    fs = [report("GCS", "GCS Failsafe", 104.0)]
    r.on_heartbeat(hb(105.0, HOLD, gcs_failsafe=True, failsafe_rx=104.0, failsafe_reports=fs))
    assert r.phase == "failsafe" and r.resume_phase == "station"
    obs = hb(108.0, HOLD, failsafe_rx=104.0, failsafe_cleared_rx=107.0, failsafe_reports=fs)
    assert r.on_heartbeat(obs) == [Decision("mode", LOITER)]
    r.on_heartbeat(replace(obs, heartbeat_rx=109.0, custom_mode=LOITER))
    assert r.phase == "station"
