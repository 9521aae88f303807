"""Where a lost vessel may be (usvlink.reach): its run-out and the circles covering it."""
from __future__ import annotations

import math

import numpy as np

from usvlink.reach import LostReach, capsule_circles, run_out_m


def test_run_out_drives_on_for_drive_s_then_brakes_to_a_stop():
    assert run_out_m(2.0, 1.0, 4.5, 1.0) == 2.0
    assert run_out_m(2.0, 4.5, 4.5, 1.0) == 9.0
    assert run_out_m(2.0, 5.5, 4.5, 1.0) == 9.0 + 2.0 - 0.5
    assert run_out_m(2.0, 60.0, 4.5, 1.0) == 9.0 + 2.0  # stopped: v^2 / 2a after the drive
    assert run_out_m(0.0, 60.0, 4.5, 1.0) == 0.0


def test_the_circles_cover_the_hull_swept_along_the_run_and_nothing_far_beside_it():
    r = 0.64
    circles = capsule_circles(3.0, 4.0, 0.0, 2.0, 11.0, r)
    c = np.array([(x, y) for x, y, _ in circles])
    radii = np.array([rad for _, _, rad in circles])
    assert np.allclose(c[0], (3.0, 4.0)) and np.allclose(c[-1], (3.0, 15.0))
    # every point of the capsule (hull radius round the run) is inside some circle
    for s in np.linspace(-r, 11.0 + r, 300):
        for d in np.linspace(-r, r, 21):
            if s < 0 and math.hypot(s, d) > r or s > 11.0 and math.hypot(s - 11.0, d) > r:
                continue
            p = np.array([3.0 + d, 4.0 + s])
            assert (np.hypot(*(c - p).T) <= radii + 1e-9).any(), (s, d)
    assert radii.max() <= 1.25 * r + 1e-12  # one circle round it all would be 6.1 m across the lane
    assert capsule_circles(3.0, 4.0, 0.0, 0.0, 0.0, r) == [(3.0, 4.0, r)]


def test_a_lost_vessels_region_grows_with_the_age_of_its_report():
    lost = LostReach(drive_s=4.5, brake_decel_mps2=1.0, hull_radius_m=0.64, lookahead_s=0.5)
    far = [max(y for _, y, _ in lost.circles(0.0, 0.0, 0.0, 2.0, age)) for age in (1.5, 3.0, 6.0, 30.0)]
    assert far == [4.0, 7.0, 11.0, 11.0]


def test_a_peer_whose_bus_state_is_old_is_swept_along_its_last_velocity():
    from types import SimpleNamespace

    from usvlink.bus import VesselState
    from usvlink.bus.view import PeerState
    from usvlink.bus_bridge import peer_member
    from usvlink.geo import LocalFrame
    from usvlink.tick import ROW, FleetMember

    frame = LocalFrame.from_degrees(-35.363261, 149.165230)
    lat, lon = frame.to_global(10.0, 0.0)
    state = VesselState(id="usv3", lat_deg=lat * 1e-7, lon_deg=lon * 1e-7, heading_deg=0.0, speed_mps=2.0,
                        vn_mps=2.0, ve_mps=0.0, mode="GUIDED", commanded=True, fresh=True)
    lost = LostReach(drive_s=4.5, brake_decel_mps2=1.0, hull_radius_m=0.64, lookahead_s=0.5)
    m = FleetMember(3, "usv3", False)
    peer_member(m, SimpleNamespace(peers={"usv3": PeerState(state, 100.0, True)}), frame, 101.0, 1.0, 1.5, lost)
    assert m.status == ROW and m.reach is None  # recent: carried forward, steered by its process
    peer_member(m, SimpleNamespace(peers={"usv3": PeerState(state, 100.0, True)}), frame, 104.0, 1.0, 1.5, lost)
    assert m.status == "peer-stale" and len(m.reach) > 3
    assert abs(max(y for _, y, _ in m.reach) - 2.0 * 4.5) < 0.05  # 3.5 s old: driven on, seen 0.5 s ahead
    assert all(abs(x - 10.0) < 0.01 for x, _, _ in m.reach)
    peer_member(m, SimpleNamespace(peers={"usv3": PeerState(state, 100.0, False)}), frame, 101.0, 1.0, 1.5, lost)
    assert m.status == "peer-gone" and len(m.reach) > 1  # its process is gone: it may drive on too
