"""What a config asks for must be possible: one link and sysid per vessel, goals, waypoints and starts
clear of obstacles (hulls included), start layouts and formations whose hulls fit (issue 13, 14)."""
from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

import usvlink.config as config
from conftest import CONFIGS, REPO
from usvlink.config import ConfigError, FleetConfig, ScenarioConfig, load_dataclass
from usvlink.planner.formation import formation_offsets, tightest_slot_pair


def fleet() -> dict:
    return yaml.safe_load((CONFIGS / "fleet.yaml").read_text())


def scenario() -> dict:
    return yaml.safe_load((CONFIGS / "paper-obstacles-safe.yaml").read_text())


def edit(base, fn):
    d = base()
    fn(d)
    return d


def cli(tmp_path, command, data, *extra):
    p = tmp_path / "cfg.yaml"
    p.write_text(yaml.safe_dump(data))
    return subprocess.run([sys.executable, "-m", "usvlink.cli", command, "--config", str(p),
                           "--out", str(tmp_path / "out"), *extra],
                          capture_output=True, text=True, timeout=60, cwd=REPO)


def error_line(r) -> str:
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    return lines[0]


# ---------------------------------------------------------------- fleet files

def two_slots_half_a_metre_apart(d):
    d["vessels"] = d["vessels"][:3]
    d["formation"] = {"slots": [{"bearing_deg": 240, "distance_m": 6.0}, {"bearing_deg": 240, "distance_m": 6.5}]}


def geo_waypoint_on_pontoon(d):
    # the obstacle in lat/lon, the waypoint in local metres: compared in the origin's frame
    d["obstacles"] = [{"lat_deg": -35.363261 + 20 / 111_132.0, "lon_deg": 149.165230, "radius_m": 3.0}]
    d["mission"] = {"waypoints": [{"x_m": 10.0, "y_m": 5.0}, {"x_m": 0.5, "y_m": 21.0}]}


FLEET_BAD = [
    (edit(fleet, lambda d: d["vessels"][3].update(link="udpout:127.0.0.1:14552")), "vessels[3].link",
     "vessels[1].link too"),
    (edit(fleet, lambda d: d["vessels"][3].update(link="udpout:localhost:14552")), "vessels[3].link",
     "vessels[1].link too"),
    (edit(fleet, lambda d: d["vessels"][4].update(id="usv1")), "vessels[4].id", "duplicates vessels[1].id"),
    (edit(fleet, lambda d: d["vessels"][5].update(sysid=2)), "vessels[5].sysid", "duplicates vessels[1].sysid"),
    (edit(fleet, lambda d: d["mission"].update(goal={"x_m": 15.0, "y_m": 21.0})), "mission.goal",
     "inside obstacles[0]"),
    # outside the circle but within half a hull's width of it: no heading puts the hull there
    (edit(fleet, lambda d: d["mission"].update(goal={"x_m": 15.0, "y_m": 23.2})), "mission.goal",
     "hull included"),
    (edit(fleet, geo_waypoint_on_pontoon), "mission.waypoints[1]", "inside obstacles[0]"),
    (edit(fleet, lambda d: d["vessels"][2].update(start={"x_m": 14.0, "y_m": 18.0})), "vessels[2].start",
     "inside obstacles[0]"),
    # no start: the emulator's default column (x = -6 m for vessels[1]) runs into an obstacle astern
    (edit(fleet, lambda d: d["obstacles"].append({"x_m": -6.0, "y_m": 1.0, "radius_m": 0.7})), "vessels[1].start",
     "default column"),
    (edit(fleet, lambda d: d["vessels"][4].update(start={"x_m": -18.5, "y_m": 0.2, "heading_deg": 10})),
     "vessels[4].start", "overlap"),
    (edit(fleet, two_slots_half_a_metre_apart), "formation",
     "slot 1 (formation.slots[0]) and slot 2 (formation.slots[1]) are 0.5 m apart"),
    (edit(fleet, lambda d: d.update(formation={"shape": "column", "spacing_m": 1.0})), "formation",
     "the leader and slot 1 are 1 m apart"),
    (edit(fleet, lambda d: d.update(formation={"slots": [{"bearing_deg": 240, "distance_m": 6.0}]})),
     "formation.slots", "1 slots for 5 followers"),
    (edit(fleet, lambda d: d.update(formation={"shape": "wedge", "boats": 3})), "formation.boats",
     "the fleet has 6 vessels"),
]


@pytest.mark.parametrize("data, path, words", FLEET_BAD, ids=[f"{b[1]}:{b[2]}" for b in FLEET_BAD])
def test_fleet_geometry_errors_name_the_field(data, path, words):
    with pytest.raises(ConfigError) as e:
        load_dataclass(FleetConfig, data)
    assert e.value.path == path and words in e.value.problem, e.value


@pytest.mark.parametrize("command", ["fleet", "emulate"])
def test_fleet_and_emulate_refuse_alike(tmp_path, command):
    for data, path, words in (FLEET_BAD[0], FLEET_BAD[4], FLEET_BAD[7], FLEET_BAD[9], FLEET_BAD[10]):
        line = error_line(cli(tmp_path, command, data))
        assert f"{path}: " in line and words in line, line
        assert not (tmp_path / "out").exists()


def test_overlapping_formation_names_both_slots_and_their_distance(tmp_path):
    line = error_line(cli(tmp_path, "fleet", FLEET_BAD[10][0]))
    assert "formation: slot 1 (formation.slots[0]) and slot 2 (formation.slots[1]) are 0.5 m apart" in line
    assert "overlap by 0.55 m" in line and "hard_margin_m" in line


def test_what_may_repeat_and_what_is_not_known_at_load():
    # serial devices repeat in a companion config: each companion's own UART
    cfg = config.load_fleet(CONFIGS / "companion.yaml")
    assert cfg.vessels[0].link == cfg.vessels[1].link
    # origin null: a local goal cannot be placed against lat/lon obstacles (the leader's first fix is the origin)
    d = fleet()
    d["origin"] = None
    d["obstacles"] = [{"lat_deg": -35.363261, "lon_deg": 149.165230, "radius_m": 3.0}]
    d["mission"] = {"goal": {"x_m": 0.0, "y_m": 0.0}}
    d["vessels"] = [dict(v, start={"x_m": -10.0 * i - 10, "y_m": 0.0}) for i, v in enumerate(d["vessels"])]
    load_dataclass(FleetConfig, d)
    # ... but lat/lon against lat/lon is checked
    d["mission"] = {"goal": {"lat_deg": -35.363261, "lon_deg": 149.165231}}
    with pytest.raises(ConfigError) as e:
        load_dataclass(FleetConfig, d)
    assert e.value.path == "mission.goal"


def test_a_goal_just_clear_of_an_obstacle_is_fine():
    d = fleet()
    d["mission"]["goal"] = {"x_m": 15.0, "y_m": 23.5}       # 0.5 m from the edge: the hull fits beside it
    load_dataclass(FleetConfig, d)


# ---------------------------------------------------------------- scenario files and the soft margin

def test_tightest_pair_is_exact():
    # column at 1.2 m with 1.0 m hulls: 0.2 m between bow and stern, between every neighbour pair
    offs = formation_offsets(load_dataclass(config.FormationConfig, {"shape": "column", "spacing_m": 1.2}), 4)
    pair = tightest_slot_pair(offs, 1.0, 0.8)
    assert (pair.b - pair.a) == 1 and pair.distance_m == pytest.approx(1.2)
    assert pair.clearance_m == pytest.approx(0.2)
    assert tightest_slot_pair(offs[:0], 1.0, 0.8) is None
    # the near-pair prefilter finds the same pair as all pairs (300 boats in a diamond)
    big = formation_offsets(load_dataclass(config.FormationConfig, {"shape": "diamond", "spacing_m": 2.0}), 300)
    p = tightest_slot_pair(big, 1.0, 0.8)
    from usvlink.hull import hull_hull_clearance
    import numpy as np
    pos = np.vstack([[0.0, 0.0], big])
    assert p.clearance_m == pytest.approx(float(hull_hull_clearance(pos, np.zeros(len(pos)), 1.0, 0.8).min()))


SCENARIO_BAD = [
    (edit(scenario, lambda d: d.update(formation={"shape": "line-abreast", "spacing_m": 0.7, "boats": 3})),
     "formation", "the leader and slot 1 are 0.7 m apart"),
    (edit(scenario, lambda d: d.update(formation={"shape": "column", "spacing_m": 1.04, "boats": 4})),
     "formation", "less than safety.hard_margin_m (0.05 m)"),
    # followers start in their slots: slot 4 (dead astern, 5.2 m) starts inside an obstacle there
    (edit(scenario, lambda d: d["obstacles"].append({"x_m": -5.2, "y_m": 0.0, "radius_m": 0.6})), "start",
     "the hull of slot 4"),
    (edit(scenario, lambda d: d["obstacles"].append({"x_m": 0.0, "y_m": 0.9, "radius_m": 0.6})), "start",
     "the leader's hull"),
    (edit(scenario, lambda d: d.update(goal={"x_m": 45.0, "y_m": 25.8})), "goal", "hull included"),
]


@pytest.mark.parametrize("data, path, words", SCENARIO_BAD, ids=[f"{b[1]}:{b[2]}" for b in SCENARIO_BAD])
def test_scenario_geometry_errors(data, path, words):
    with pytest.raises(ConfigError) as e:
        load_dataclass(ScenarioConfig, data)
    assert e.value.path == path and words in e.value.problem, e.value


def test_sim_refuses_an_overlapping_formation(tmp_path):
    line = error_line(cli(tmp_path, "sim", SCENARIO_BAD[0][0], "--no-figures", "--quiet"))
    assert "formation: the leader and slot 1 are 0.7 m apart" in line and "overlap by 0.1 m" in line


def test_fits_only_without_the_soft_margin_is_a_warning_once(tmp_path):
    # column at 1.2 m: 0.2 m between hulls, above the hard margin (0.05), below the soft one (0.3)
    d = edit(scenario, lambda d: d.update(formation={"shape": "column", "spacing_m": 1.2, "boats": 3},
                                          obstacles=[], max_iterations=2))
    r = cli(tmp_path, "sim", d, "--no-figures", "--quiet", "--compare", "follower_max_speed_mps=0.1,0.2")
    assert r.returncode == 0, r.stderr
    warnings = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1, r.stderr      # three loads (the file, two variants), one line
    assert "formation: the leader and slot 1 are 1.2 m apart" in warnings[0]
    assert "only without the soft margin (safety.margin_m 0.3 m)" in warnings[0]
    # with a soft margin the formation meets, no warning
    d["safety"]["margin_m"] = 0.15
    r = cli(tmp_path, "sim", d, "--no-figures", "--quiet")
    assert r.returncode == 0 and "warning" not in r.stderr, r.stderr


def test_fleet_warns_of_a_formation_inside_the_soft_margin(capsys):
    config._WARNED.clear()
    d = fleet()
    d["formation"] = {"shape": "line-abreast", "spacing_m": 1.0}      # 0.2 m between 0.8 m beams
    load_dataclass(FleetConfig, d)
    load_dataclass(FleetConfig, d)
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "usvlink: config warning: formation: the leader and slot 1" in err[0]
