"""The view's read-only bus participant over real Zenoh sessions: it receives what a service
publishes (states, statuses, event logs) and announces nothing (no token, no publication)."""
from __future__ import annotations

import socket
import time

import pytest

from conftest import free_port
from usvlink.bus import EventLog, FleetBus, VesselState, VesselStatus
from usvlink.config import ZenohConfig


def test_a_read_only_participant_sees_the_picture_and_is_seen_by_nobody():
    port = free_port(socket.SOCK_STREAM)
    with FleetBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), "viewbus", ["usv0"]) as svc, \
            FleetBus(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)), "viewbus", read_only=True) as view:
        state = VesselState(id="usv0", lat_deg=-35.0, lon_deg=149.0, heading_deg=0.0, speed_mps=1.0)
        deadline = time.monotonic() + 20
        snap = view.poll(time.monotonic())
        while time.monotonic() < deadline and not ("usv0" in snap.peers and "usv0" in snap.statuses
                                                   and "usv0" in snap.event_logs and "usv0" in snap.alive):
            assert svc.publish_state(state)
            assert svc.publish_status(VesselStatus(id="usv0", phase="active", status="row", link_age_s=0.1))
            assert svc.publish_events(EventLog(process="usv0", seq=1, events=[[1.0, "usv0", "armed"]]))
            time.sleep(0.05)
            snap = view.poll(time.monotonic())
        assert snap.statuses["usv0"][0].link_age_s == 0.1 and snap.event_logs["usv0"][0].events == [[1.0, "usv0", "armed"]]
        assert "usv0" in snap.alive and snap.counters.get("dropped", 0) == 0
        # the view announces no vessel and cannot publish one; the service's picture is its own
        assert not view.publish_state(state) and not view.publish_status(VesselStatus(id="usv0"))
        assert not svc.publish_events(EventLog(process="usv9"))
        svc_snap = svc.poll(time.monotonic())
        assert svc_snap.alive == frozenset({"usv0"}) and dict(svc_snap.statuses) == {}


def test_a_read_only_participant_drives_no_vessel():
    with pytest.raises(ValueError):
        FleetBus(ZenohConfig(), "viewbus", ["usv0"], read_only=True)
