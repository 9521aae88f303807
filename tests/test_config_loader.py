"""The YAML loader: every error names its field path; the CLI exits 2 without a traceback."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from usvlink.config import ConfigError, FleetConfig, ScenarioConfig, load_dataclass

BASE = {
    "goal": {"x_m": 48.1, "y_m": 38.1},
    "limits": {"leader_speed_mps": 0.1, "follower_max_speed_mps": 0.2, "max_turn_rate_dps": 15},
}


def scenario(**over):
    d = {**BASE, **over}
    return load_dataclass(ScenarioConfig, d)


def test_minimal_scenario_has_paper_defaults():
    s = scenario()
    assert s.dt_s == 1.0 and s.gains.repulsive == 5.0 and s.formation.shape == "paper-triangle"
    assert s.readings.cap == "when-repelled"


@pytest.mark.parametrize("over, path, words", [
    ({"colour": "red"}, "colour", "unknown key"),
    ({"dt_s": "fast"}, "dt_s", "expected a number"),
    ({"dt_s": -1}, "dt_s", "> 0"),
    ({"obstacles": [{"x_m": 1, "y_m": 1, "radius_m": 1}, {"x_m": 9, "y_m": 9, "radius_m": -2}]},
     "obstacles[1].radius_m", "> 0"),
    ({"formation": {"slots": []}}, "formation.slots", "empty"),
    ({"formation": {}}, "formation", "exactly one"),
    ({"obstacles": [{"x_m": 48, "y_m": 38, "radius_m": 1}]}, "goal", "inside obstacles[0]"),
    ({"planner": "magic"}, "planner", "one of"),
    ({"max_iterations": 2.5}, "max_iterations", "integer"),
    ({"limits": {"leader_speed_mps": 0.1}}, "limits.follower_max_speed_mps", "required"),
    ({"readings": {"cap": "sometimes"}}, "readings.cap", "one of"),
])
def test_errors_name_the_field(over, path, words):
    with pytest.raises(ConfigError) as e:
        scenario(**over)
    assert e.value.path == path
    assert words in e.value.problem


def test_fleet_rejects_duplicate_sysids():
    d = {
        "fleet": "f",
        "vessels": [{"id": "a", "link": "udpout:127.0.0.1:1", "sysid": 1},
                    {"id": "b", "link": "udpout:127.0.0.1:2", "sysid": 1}],
        "mission": {"goal": {"x_m": 1, "y_m": 2}},
        "limits": BASE["limits"],
    }
    with pytest.raises(ConfigError) as e:
        load_dataclass(FleetConfig, d)
    assert e.value.path == "vessels[1].sysid"


def test_geo_point_needs_one_form():
    d = {
        "fleet": "f",
        "vessels": [{"id": "a", "link": "udpout:127.0.0.1:1", "sysid": 1}],
        "mission": {"goal": {"x_m": 1, "lat_deg": 2}},
        "limits": BASE["limits"],
    }
    with pytest.raises(ConfigError) as e:
        load_dataclass(FleetConfig, d)
    assert e.value.path == "mission.goal"


def test_cli_config_error_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(textwrap.dedent("""
        goal: {x_m: 1, y_m: 1}
        limits: {leader_speed_mps: 0.1, follower_max_speed_mps: 0.2, max_turn_rate_dps: 15}
        obstacles: [{x_m: 5, y_m: 5, radius_m: -1}]
    """))
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "sim", "--config", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "obstacles[0].radius_m" in r.stderr
    assert "Traceback" not in r.stderr


def test_cli_yaml_syntax_error_exits_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("goal: {x_m: 1, y_m: [\n")
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "sim", "--config", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "invalid YAML" in r.stderr and "Traceback" not in r.stderr
