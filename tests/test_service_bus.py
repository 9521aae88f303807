"""The service's own publications are not delivered back to it (its fleet subscriber takes other
processes' samples only), while another process does receive them (real Zenoh sessions)."""
from __future__ import annotations

import socket
import time

from conftest import free_port
from usvlink.bus import FleetBus, VesselState, view
from usvlink.config import ZenohConfig


def test_own_states_are_not_echoed_but_reach_other_sessions(monkeypatch):
    decoded = []
    real = view.decode

    def counting_decode(cls, payload):
        decoded.append(cls.__name__)
        return real(cls, payload)

    monkeypatch.setattr(view, "decode", counting_decode)
    port = free_port(socket.SOCK_STREAM)
    with FleetBus(ZenohConfig(listen=(f"tcp/127.0.0.1:{port}",)), "svcbus", ["usv0"]) as bus, \
            FleetBus(ZenohConfig(connect=(f"tcp/127.0.0.1:{port}",)), "svcbus", ["usv1"]) as other:
        state = VesselState(id="usv0", lat_deg=-35.0, lon_deg=149.0, heading_deg=0.0, speed_mps=1.0, mode="GUIDED")
        deadline = time.monotonic() + 5
        seen = other.poll(time.monotonic())
        while "usv0" not in seen.peers and time.monotonic() < deadline:
            assert bus.publish_state(state)
            time.sleep(0.02)
            seen = other.poll(time.monotonic())
        for _ in range(5):
            assert bus.publish_state(state)
        time.sleep(0.2)
        snap = bus.poll(time.monotonic())
    assert "usv0" in seen.peers and seen.counters["states.received"] >= 1      # the other process got it
    assert "usv0" not in snap.peers and snap.counters.get("states.own", 0) == 0  # we did not get it back
    assert decoded.count("VesselState") == seen.counters["states.received"]   # decoded by the other side only
