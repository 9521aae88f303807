"""Each emulated boat streams on its own main loop (sim/streams.py), over real UDP loopback.

A real ArduRover sends streamed telemetry only from its main loop (SCHED_LOOP_RATE, 50 Hz), when an
interval has passed since the last send; boats are out of phase with each other. What a client sees:
each boat's reports on that boat's grid of ticks (time_boot_ms), at the requested long-run rate, and
its datagrams arriving at that boat's own times, not in one burst for the fleet.
"""
from __future__ import annotations

import statistics

import pytest

from conftest import free_port_block
from emulator_harness import GcsClient, M, timed_collect
from usvlink.config import EmulatorConfig
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import LinkAddress

from usvlink_sim.runner import Emulator, ServedBoat
from usvlink_sim.vehicle import BoatSetup

FRAME = LocalFrame.from_degrees(-35.363261, 149.165230)
GPI, ATT, LPN = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED


@pytest.fixture
def fleet():
    started = []

    def _start(n: int, speedup: float, **emu_kw):
        base = free_port_block(n)
        boats = [ServedBoat(BoatSetup(f"b{i + 1}", i + 1, x_m=-5.0 * i), LinkAddress("udp", "127.0.0.1", base + i))
                 for i in range(n)]
        emu = EmulatorConfig(speedup=speedup, boot_delay_s=0.2, gps_fix_delay_s=0.5, ekf_origin_delay_s=0.5,
                             **emu_kw)
        e = Emulator(boats, FRAME, emu).start()
        started.append(e)
        clients = [GcsClient(base + i, target=i + 1) for i in range(n)]
        for c in clients:
            c.heartbeat()
            c.wait("HEARTBEAT", timeout=5)
        return e, clients

    yield _start
    for e in started:
        e.stop()
        assert e.internal_errors == 0


def _stamps(got, boat: int, mtype: str) -> list[tuple[float, int]]:
    return [(t, m.time_boot_ms) for t, i, m in got if i == boat and m.get_type() == mtype]


def test_boats_asked_together_send_at_their_own_phases(fleet):
    n = 4
    e, clients = fleet(n, speedup=1.0, seed=1)
    for c in clients:  # all at once: what differs after this is the boats' own loops
        c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, GPI, 1e5)
    timed_collect(clients, 0.3)
    got = timed_collect(clients, 2.0)
    phase_ms, lag_s, arrival = [], [], []
    for b in range(n):
        gpi = _stamps(got, b, "GLOBAL_POSITION_INT")
        assert len(gpi) >= 15, f"boat {b + 1}: {len(gpi)} reports in 2 s at 10 Hz"
        boot = [tb for _, tb in gpi]
        assert all(y - x == 100 for x, y in zip(boot, boot[1:])), boot  # every 5th tick of 20 ms, no gaps
        assert len({tb % 100 for tb in boot}) == 1  # one phase, stable
        phase_ms.append(boot[0] % 100)
        # the wall time a datagram arrives minus the boat's own stamp: the same for every boat if each
        # boat's datagram leaves at its own tick, not when another boat's are sent
        lag_s.append(statistics.median(t - tb / 1000.0 for t, tb in gpi))
        arrival.append([t for t, _ in gpi])
    # the phases are distinct: spread over more than a few ms (all requests came within a ms or so)
    assert max(phase_ms) - min(phase_ms) >= 5, phase_ms
    assert max(lag_s) - min(lag_s) < 0.004, lag_s
    # and measured at the client, the boats' arrivals are apart as their phases are
    ref = arrival[0][0]
    arrival_phase_ms = [1000 * statistics.median((t - ref + 0.05) % 0.1 - 0.05 for t in ts) for ts in arrival]
    for b in range(1, n):
        expected = (phase_ms[b] - phase_ms[0] + 50) % 100 - 50
        assert arrival_phase_ms[b] == pytest.approx(expected, abs=4.0), (arrival_phase_ms, phase_ms)
    assert max(arrival_phase_ms) - min(arrival_phase_ms) >= 4, arrival_phase_ms


@pytest.mark.parametrize("loop_hz", [50, 100])
def test_long_run_rates_on_the_loop_grid_as_ardupilot(fleet, loop_hz):
    e, (c,) = fleet(1, speedup=5.0, params={"SCHED_LOOP_RATE": loop_hz})
    period_ms = 1000 // loop_hz
    assert c.set_interval(GPI, 10).result == M.MAV_RESULT_ACCEPTED
    assert c.set_interval(ATT, 30).result == M.MAV_RESULT_ACCEPTED   # 33333 us: ArduPilot keeps 33 ms
    assert c.set_interval(LPN, 50).result == M.MAV_RESULT_ACCEPTED   # capped at 0.8 x the loop rate
    c.drain()
    c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, ATT)
    assert c.wait("MESSAGE_INTERVAL").interval_us == 33000
    c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, LPN)
    lpn_ms = max(20, period_ms * 5 // 4)  # 50 Hz asked: 25 ms at a 50 Hz loop, 20 ms at 100 Hz
    assert c.wait("MESSAGE_INTERVAL").interval_us == lpn_ms * 1000
    timed_collect([c], 0.2)
    got = timed_collect([c], 1.2)  # 6 sim s
    gpi = [tb for _, tb in _stamps(got, 0, "GLOBAL_POSITION_INT")]
    att = [tb for _, tb in _stamps(got, 0, "ATTITUDE")]
    assert len(gpi) >= 40 and len(att) >= 120
    # all on the boat's grid: stamps a whole number of loop periods apart, one residue
    assert len({tb % period_ms for tb in gpi + att}) == 1
    assert all(y - x == 100 for x, y in zip(gpi, gpi[1:]))  # 10 Hz exactly: 100 ms is a whole number of ticks
    gaps = {y - x for x, y in zip(att, att[1:])}
    assert gaps <= {period_ms * k for k in range(1, 5)} and len(gaps) >= 2  # 33 ms is not: ticks either side
    # no drift: the clock moves on by 33 ms a report, so n reports span 33 n ms to within a tick
    assert abs((att[-1] - att[0]) - 33 * (len(att) - 1)) <= period_ms
    assert (len(att) - 1) / ((att[-1] - att[0]) / 1000) == pytest.approx(1000 / 33, rel=0.02)
    lpn = [tb for _, tb in _stamps(got, 0, "LOCAL_POSITION_NED")]
    assert abs((lpn[-1] - lpn[0]) - lpn_ms * (len(lpn) - 1)) <= period_ms
    c.send(M.MAVLink_param_request_read_message(1, 1, b"SCHED_LOOP_RATE", -1))
    assert c.wait("PARAM_VALUE", lambda m: m.param_id == "SCHED_LOOP_RATE").param_value == loop_hz
