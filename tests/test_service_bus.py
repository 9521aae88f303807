"""The service's own states come back through its fleet subscriber (a Zenoh session delivers its own
publications locally): FleetBus skips them by key, before copying or decoding (a real Zenoh session)."""
from __future__ import annotations

import time

from usvlink.bus import FleetBus, VesselState, view
from usvlink.config import ZenohConfig


def test_own_states_are_skipped_before_decoding(monkeypatch):
    decoded = []
    real = view.decode

    def counting_decode(cls, payload):
        decoded.append(cls.__name__)
        return real(cls, payload)

    monkeypatch.setattr(view, "decode", counting_decode)
    with FleetBus(ZenohConfig(), "svcbus", ["usv0"]) as bus:
        state = VesselState(id="usv0", lat_deg=-35.0, lon_deg=149.0, heading_deg=0.0, speed_mps=1.0, mode="GUIDED")
        deadline = time.monotonic() + 5
        snap = bus.poll(time.monotonic())
        while snap.counters.get("states.own", 0) < 3 and time.monotonic() < deadline:
            assert bus.publish_state(state)
            time.sleep(0.02)
            snap = bus.poll(time.monotonic())
    assert snap.counters["states.own"] >= 3  # they did come back, and were counted
    assert "VesselState" not in decoded and "usv0" not in snap.peers
