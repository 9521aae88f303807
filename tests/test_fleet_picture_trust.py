"""The shell's part of trusting a vessel (usvlink/fleet_picture.py): a real VesselLink fed by a tiny
pymavlink boat over loopback; every report goes through the position check, the autopilot's own
doubt (EKF_STATUS_REPORT, GPS_RAW_INT) makes the vessel uncertain, a stale one is swept along its
run; the tick holds an uncertain vessel and places it at both tracks."""
from __future__ import annotations

import select
import time

import numpy as np
import pytest

from conftest import free_port
from mavboat import HOME, TinyBoat
from usvlink.config import MavlinkConfig, VesselConfig, load_fleet
from usvlink.fleet_picture import FleetPicture
from usvlink.links import Vessel
from usvlink.mavlink.link import GUIDED, VesselLink
from usvlink.mavlink.wire import mavlink
from usvlink.mission import Mission
from usvlink.tick import ROW, UNCERTAIN, FleetMember, PlannerMemory, TickSetup, control_tick
from usvlink.vessel_rules import VesselRules


def pump(link, secs=0.15):
    end = time.monotonic() + secs
    while time.monotonic() < end:
        r, _, _ = select.select([link.fileno()], [], [], 0.02)
        if r:
            link.on_readable()


def test_reports_and_the_autopilots_doubt_reach_the_tick(repo):
    cfg = load_fleet(repo / "configs" / "fleet.yaml")
    port = free_port()
    boat = TinyBoat(port)
    link = VesselLink(VesselConfig(id="usv1", link=f"udpout:127.0.0.1:{port}", sysid=1),
                      MavlinkConfig(telemetry_timeout_s=1.5), frame=HOME)
    members = [FleetMember(0, "usv0", False), FleetMember(1, "usv1", True)]
    rules = VesselRules("usv1")
    rules.phase, rules.was_fresh = "active", True  # steered: its certainty changes are events
    v = Vessel(members[1], rules, link)
    events = []
    setup = TickSetup.from_config(cfg)
    mission = Mission([np.array([100.0, 0.0])], arrival_radius_m=2.0, station_keeping="position",
                      slot_offsets=setup.params.slot_offsets)
    pic = FleetPicture(cfg, members, [v], mission, 1.0, lambda now, text, vid=None: events.append((vid, text)), HOME)
    try:
        link.send_heartbeat()
        boat.recv_all()
        boat.heartbeat(mode=GUIDED, armed=True)
        t0 = 0
        for k in range(10):  # east at 1.5 m/s, every 100 ms of its clock
            boat.position(t0 + 100 * k, east=0.15 * k, ve=1.5)
            pump(link, 0.02)
        pump(link)
        assert events == []
        boat.position(1000, north=15.0, east=1.5, ve=1.5)  # a 15 m jump north
        pump(link)
        assert len(events) == 1 and events[0][0] == "usv1" and "jumped 15.0 m" in events[0][1], events
        pic.observe(time.monotonic(), None)
        m = members[1]
        assert m.status == UNCERTAIN and len(m.reach) == 2
        (xa, ya, ra), (xb, yb, rb) = m.reach
        assert abs(ya - yb - 15.0) < 0.5 and ra == rb == pytest.approx(setup.hull_radius_m + cfg.position_check.noise_m)
        tr = control_tick(setup, mission, PlannerMemory(), members, ([], [], []), 1.0)
        assert tr.commands == {"usv1": ("heading", m.heading)}  # held, not steered
        assert len(tr.obstacles.radii) == 2
        boat.position(1100, east=1.65, ve=1.5)  # back on its track
        pump(link)
        assert "back on its track" in events[-1][1]
        pic.observe(time.monotonic(), None)
        assert m.status == ROW and m.reach is None
        # the EKF says it has lost its absolute position: uncertain until it has it again
        ok = mavlink.EKF_ATTITUDE | mavlink.EKF_POS_HORIZ_ABS
        boat.send(boat.mav.ekf_status_report_encode(mavlink.EKF_ATTITUDE, 0.1, 0.1, 0.1, 0.1, 0.0))
        pump(link)
        assert "doubts its position (EKF has no absolute position)" in events[-1][1]
        pic.observe(time.monotonic(), None)
        assert m.status == UNCERTAIN and len(m.reach) == 1
        boat.send(boat.mav.ekf_status_report_encode(ok, 0.1, 0.1, 0.1, 0.1, 0.0))
        pump(link)
        assert events[-1][1].endswith("trusts its position again: rejoins")
        boat.send(boat.mav.gps_raw_int_encode(0, 1, 0, 0, 0, 65535, 65535, 0, 65535, 0))  # no fix
        pump(link)
        assert "GPS fix type 1" in events[-1][1]
        boat.send(boat.mav.gps_raw_int_encode(0, 3, 0, 0, 0, 100, 100, 0, 65535, 10))
        pump(link)
        # stale: an obstacle along its run, not at its last report alone
        time.sleep(2.0)
        pic.observe(time.monotonic(), None)
        assert m.status == "stale" and len(m.reach) > 3
        far = max(x for x, _, _ in m.reach)
        assert far > 1.65 + 1.5 * 2.0  # driven on for at least the 2 s since its last report
    finally:
        link.close()
        boat.close()
