"""The emulator against ArduRover SITL, without SITL: recorded traces (tests/data/sitl) replayed.

Each trace's commands go into an emulated boat of the same model (rudder = SITL motorboat, skid =
motorboat-skid) and weather, with SITL's parameters; its response must match SITL's within the
tolerances below, which docs/emulator.md (Checked against ArduRover SITL) states with the errors measured
(`python tests/sitl_replay.py` prints them). Re-record with benchmarks/sitl_traces.py.
"""
from __future__ import annotations

import math

import pytest

from sitl_replay import DATA, metrics, read_rows, replay, traces
from usvlink.config import ConfigError, EmulatorConfig, load_dataclass
from usvlink.geo import LocalFrame
from usvlink.mavlink.wire import mavlink as M

from usvlink_sim.motion import Demand, HullState
from usvlink_sim.params import ParamTable
from usvlink_sim.physics import make_hull_model
from usvlink_sim.physics import rudder, skid
from usvlink_sim.vehicle import GUIDED, Boat, BoatSetup

# metric: (absolute tolerance, relative tolerance), or one such pair per model; a difference within either
# passes. A figure SITL reports as never reached (NaN) must be never reached in the emulator too.
TOLERANCES = {
    "step_turn_stop": {
        "rise_s": (0.2, 0.0), "peak_speed_mps": (0.0, 0.05), "cruise_speed_mps": (0.0, 0.02),
        "turn_90pct_s": (0.2, 0.0), "peak_turn_rate_dps": (0.0, 0.10), "turn_speed_mps": (0.1, 0.0),
        "heading_err_deg": (0.5, 0.0), "timeout_after_last_s": (0.15, 0.0), "stop_s": (0.2, 0.0),
        "drift_m": (2.5, 0.0), "drift_speed_mps": (0.05, 0.0),
    },
    # without way on a skid boat turns a little, how much depends on its drift
    "heading_zero": {"turned_deg": {"rudder": (5.0, 0.0), "skid": (12.0, 0.0)}, "moved_m": (1.0, 0.0),
                     "timeout_after_last_s": (0.15, 0.0)},
    "position": {"arrive_s": (1.5, 0.0), "peak_speed_mps": (0.0, 0.15), "hold_max_m": (2.5, 0.0)},
    # held still by creeping on at 1 cm/s (usvlink/tick.py hold_command): how soon and how far it stops, and
    # how far it drifts over 40 s (the emulator's skid boat in calm water takes longer under 0.1 m/s)
    "creep_hold": {"stop_s": {"rudder": (0.3, 0.0), "skid": (2.0, 0.0)}, "stop_m": (0.35, 0.0),
                   "held_far_m": (1.0, 0.0)},
    "position_astern": {"arrive_s": (1.0, 0.0), "turn_90_s": (0.5, 0.0),
                        "turned_20s_deg": {"rudder": (30.0, 0.0), "skid": (5.0, 0.0)},
                        "moved_20s_m": {"rudder": (5.0, 0.0), "skid": (1.0, 0.0)}},
}


def tolerance(kind: str, metric: str, model: str) -> tuple[float, float]:
    t = TOLERANCES[kind][metric]
    return t[model] if isinstance(t, dict) else t


def _ids(ts):
    return [t.name for t in ts]


ALL = traces()


def test_every_model_weather_and_trace_is_recorded_and_small():
    names = {t.name for t in ALL}
    for model in ("motorboat", "motorboat-skid"):
        for weather in ("stock", "calm"):
            for kind in TOLERANCES:
                assert f"{model}_{weather}_{kind}" in names
        assert (DATA / f"{model}_startup.jsonl.gz").exists()
    assert sum(p.stat().st_size for p in DATA.iterdir()) < 1_000_000
    for t in ALL:
        assert t.meta["firmware"].startswith("ArduRover V4.7.0-dev")
        stock = t.meta["weather"] == "stock"
        assert t.meta["params"]["SIM_WIND_SPD"] == (3.0 if stock else 0.0)
        assert t.meta["params"]["SIM_WAVE_ENABLE"] == (1.0 if stock else 0.0)


@pytest.mark.parametrize("trace", ALL, ids=_ids(ALL))
def test_replay_matches_sitl_within_tolerances(trace):
    kind = trace.meta["trace"]
    sitl = metrics(trace, trace.sitl_run())
    emu = metrics(trace, replay(trace))
    bad = []
    for name in TOLERANCES[kind]:
        abs_tol, rel_tol = tolerance(kind, name, trace.model)
        s, e = sitl[name], emu[name]
        if math.isnan(s):
            if not math.isnan(e):
                bad.append(f"{name}: SITL never got there, the emulator did ({e:.3f})")
        elif not (math.isfinite(e) and abs(e - s) <= max(abs_tol, rel_tol * abs(s))):
            bad.append(f"{name}: sitl {s:.3f} emulator {e:.3f}")
    if kind == "heading_zero":  # neither gets to a heading 90 deg off without way on
        assert math.isnan(sitl["within_5deg_s"]) and math.isnan(emu["within_5deg_s"])
    if kind == "position_astern" and trace.model == "skid":
        # drifting astern at a few cm/s, the pivot turns it the wrong way (its yaw rate takes the sign of
        # its speed): it ends stern-on to the target and never gets there, on SITL and here
        assert math.isnan(sitl["arrive_s"]) and sitl["turned_20s_deg"] < 60
    assert not bad, "; ".join(bad)


@pytest.mark.parametrize("trace", [t for t in ALL if t.meta["trace"] == "step_turn_stop"],
                         ids=_ids([t for t in ALL if t.meta["trace"] == "step_turn_stop"]))
def test_velocity_timeout_stops_and_loiters_as_sitl(trace):
    """Rover's "target not received last 3secs, stopping", then a boat loiters: it brakes, and drifts on."""
    for run in (trace.sitl_run(), replay(trace)):
        texts = [text for _, text in run.texts]
        assert texts.count("target not received last 3secs, stopping") == 1
        assert metrics(trace, run)["drift_speed_mps"] > 0.0  # nothing holds a stopped boat still


def test_rudder_boat_has_no_yaw_rate_without_way_on_and_skid_pivots_only_at_rest():
    assert rudder.yaw_rate(1.0, 0.0) == 0.0
    assert rudder.yaw_rate(1.0, 1.0) == pytest.approx(2 * 1.0 / 1.8)  # full rudder: the 1.8 m circle
    assert skid.yaw_rate(1.0, 0.0) == pytest.approx(math.radians(5 * math.pi))
    assert abs(skid.yaw_rate(1.0, 0.01)) < 0.02  # drifting at 1 cm/s: barely turns
    for model, turns in (("rudder", False), ("skid", True)):
        state = HullState(0.0, 0.0, 0.0)
        emu = EmulatorConfig(model=model)
        hull = make_hull_model(state, emu, ParamTable(model=model))
        for _ in range(100):
            hull.step(Demand(0.0, heading_rad=math.pi / 2), 0.05)
        assert (abs(state.heading_rad) > math.radians(20)) == turns, model


def test_stock_weather_rolls_and_pitches_but_does_not_push():
    """SITL's motor boat has no sail: its wind moves nothing, its waves only roll and pitch it."""
    out = {}
    for weather in ("calm", "stock"):
        state = HullState(0.0, 0.0, 0.0)
        hull = make_hull_model(state, EmulatorConfig(model="rudder", weather=weather), ParamTable(model="rudder"))
        tilt = 0.0
        for _ in range(400):
            hull.step(Demand(2.0, heading_rad=0.0), 0.05)
            tilt = max(tilt, max(abs(a) for a in hull.roll_pitch()))
        out[weather] = (state.x_m, state.y_m, tilt)
    assert out["calm"][2] == 0.0 and math.radians(3) < out["stock"][2] < math.radians(12)
    assert out["stock"][:2] == pytest.approx(out["calm"][:2], abs=0.05)


@pytest.mark.parametrize("model", ["motorboat", "motorboat-skid"])
def test_sitl_startup_timing_matches_the_recording(model):
    """As the service starts a boat: arm once a second until accepted, then GUIDED once a second."""
    rec = read_rows(DATA / f"{model}_startup.jsonl.gz")[0]
    emu = EmulatorConfig(model="rudder" if model == "motorboat" else "skid", startup_timing="sitl", boot_spread_s=0.0)
    boat = Boat(BoatSetup("b", 1), LocalFrame.from_degrees(-35.363261, 149.165230), emu)
    got = {}
    t = 0.0
    while t < 60.0 and "guided_accepted_s" not in got:
        t = round(t + 0.05, 3)
        boat.advance(t)
        if boat.booted and "first_heartbeat_s" not in got:
            got["first_heartbeat_s"] = t
        if "first_heartbeat_s" in got and "first_latlon_s" not in got:
            if boat._b_global_position().lat != 0:
                got["first_latlon_s"] = t
        if "first_heartbeat_s" in got and abs(t - round(t)) < 1e-9:
            if "arm_accepted_s" not in got:
                if boat.arm(force=False):
                    got["arm_accepted_s"] = t
            elif boat.set_mode(GUIDED):
                got["guided_accepted_s"] = t
    texts = [m.text for m in boat.outbox if m.get_type() == "STATUSTEXT"]
    assert "Flight mode change failed" in texts and "EKF3 IMU0 is using GPS" in texts
    for k in ("first_heartbeat_s", "first_latlon_s", "arm_accepted_s", "guided_accepted_s"):
        assert got[k] == pytest.approx(rec[k], abs=1.0), k


def test_fast_startup_stays_the_default():
    emu = EmulatorConfig()
    assert (emu.model, emu.weather, emu.startup_timing) == ("kinematic", "calm", "fast")
    boat = Boat(BoatSetup("b", 1), LocalFrame.from_degrees(-35.0, 149.0), emu)
    boat.advance(4.0)
    assert boat.arm(force=False) and boat.set_mode(GUIDED)
    assert M.MAV_TYPE_SURFACE_BOAT == boat._b_heartbeat().type


@pytest.mark.parametrize("emulator,path", [
    ({"weather": "stock"}, "emulator.weather"),            # stock weather is SITL's, for the rudder and skid boats
    ({"model": "sailboat"}, "emulator.model"),
    ({"model": "rudder", "startup_timing": "slow"}, "emulator.startup_timing"),
    ({"model": "rudder", "params": {"ATC_STR_ANG_P": 0.5}}, "emulator.params.ATC_STR_ANG_P"),  # out of range
])
def test_emulator_model_fields_are_checked(emulator, path):
    with pytest.raises(ConfigError) as e:
        emu = load_dataclass(EmulatorConfig, emulator, "emulator")
        ParamTable(emu.params, model=emu.model)
    assert e.value.path == path


def test_kinematic_boat_has_none_of_the_controller_parameters():
    assert "ATC_STR_RAT_FF" not in ParamTable() and "WP_PIVOT_ANGLE" not in ParamTable()
    assert ParamTable(model="rudder")["ATC_STR_RAT_FF"] == 0.75 and ParamTable(model="skid")["ATC_STR_RAT_FF"] == 0.2
    assert ParamTable(model="rudder")["WP_SPEED"] == 5.0 and ParamTable()["WP_SPEED"] == 2.0
