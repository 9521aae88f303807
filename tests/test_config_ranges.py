"""Every number in a config has a physical range; out of it (1e300 m/s, heartbeat_hz: 1e9, NaN) is an error
naming the field path, exit 2, one line, no traceback. What the shipped configs, tests and benchmarks
use stays in range."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
import typing

import pytest
import yaml

import usvlink.config as config
from conftest import CONFIGS, REPO
from usvlink.config import ConfigError, EmulatorConfig, FleetConfig, Range, ScenarioConfig, load_dataclass


def schemas() -> list[type]:
    return [v for v in vars(config).values()
            if isinstance(v, type) and dataclasses.is_dataclass(v) and v.__module__ == config.__name__
            and v is not Range]


def numeric(tp) -> bool:
    args = typing.get_args(tp)
    return tp in (int, float) or (bool(args) and any(a in (int, float) for a in args))


def test_every_number_has_a_range():
    missing = []
    for cls in schemas():
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if numeric(hints[f.name]):
                check = f.metadata.get("check")
                if not (isinstance(check, Range) and check.hi < 1e300):
                    missing.append(f"{cls.__name__}.{f.name}")
    assert not missing, f"numbers without a physical range: {missing}"


def fleet() -> dict:
    return yaml.safe_load((CONFIGS / "fleet.yaml").read_text())


def edit(fn):
    d = fleet()
    fn(d)
    return d


BAD = [
    (edit(lambda d: d["limits"].update(leader_speed_mps=1e300)), "limits.leader_speed_mps", "<= 20"),
    (edit(lambda d: d["limits"].update(follower_max_speed_mps=float("nan"))), "limits.follower_max_speed_mps",
     "finite"),
    (edit(lambda d: d["limits"].update(max_turn_rate_dps=float("inf"))), "limits.max_turn_rate_dps", "finite"),
    (edit(lambda d: d["mavlink"].update(heartbeat_hz=1e9)), "mavlink.heartbeat_hz", "between 0.2 and 50"),
    (edit(lambda d: d.update(control_rate_hz=1e9)), "control_rate_hz", "between 0.5 and 50"),
    (edit(lambda d: d["mavlink"].update(telemetry_timeout_s=1e300)), "mavlink.telemetry_timeout_s", "<= 60"),
    (edit(lambda d: d["emulator"].update(speedup=1e6)), "emulator.speedup", "<= 1000"),
    (edit(lambda d: d["obstacles"][1].update(radius_m=1e300)), "obstacles[1].radius_m", "<= 1000"),
    (edit(lambda d: d["gains"].update(repulsive=1e300)), "gains.repulsive", "<= 1000"),
    (edit(lambda d: d["safety"].update(margin_m=-1)), "safety.margin_m", "between 0 and 100"),
    (edit(lambda d: d["mission"]["goal"].update(x_m=1e300)), "mission.goal.x_m", "between"),
    (edit(lambda d: d["formation"].update(spacing_m=0)), "formation.spacing_m", "> 0"),
    (edit(lambda d: d["emulator"].update(seed=-1)), "emulator.seed", "between 0"),
    (edit(lambda d: d["vessels"][2].update(sysid=10 ** 400)), "vessels[2].sysid", "integer of 401 digits"),
    (edit(lambda d: d.update(steering={"atc_str_ang_p": 1e9})), "steering.atc_str_ang_p", "<= 20"),
    (edit(lambda d: d["startup"].update(wait_timeout_s=1e300)), "startup.wait_timeout_s", "<= 3600"),
    (edit(lambda d: d["emulator"].update(motion={"max_turn_rate_dps": 1e5})), "emulator.motion.max_turn_rate_dps",
     "<= 360"),
    # lists too: the load-time geometry and the planner are sized for a fleet, not for what 1 MiB can list
    (edit(lambda d: d.update(obstacles=[{"x_m": 100.0 + i, "y_m": -50.0, "radius_m": 0.1} for i in range(10_001)])),
     "obstacles", "at most 10000 entries"),
    (edit(lambda d: d["vessels"].extend({"id": f"v{i}", "link": f"udpout:127.0.0.1:{20000 + i}", "sysid": 7}
                                        for i in range(249))), "vessels", "at most 254 entries"),
]


@pytest.mark.parametrize("data, path, words", BAD, ids=[b[1] for b in BAD])
def test_out_of_range_numbers_name_the_field(data, path, words):
    with pytest.raises(ConfigError) as e:
        load_dataclass(FleetConfig, data)
    assert e.value.path == path and words in e.value.problem, e.value


def run(tmp_path, command, text, *extra):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    return subprocess.run([sys.executable, "-m", "usvlink.cli", command, "--config", str(p),
                           "--out", str(tmp_path / "out"), *extra],
                          capture_output=True, text=True, timeout=60, cwd=REPO)


@pytest.mark.parametrize("field, text", [
    ("limits.leader_speed_mps", "leader_speed_mps: 1e300"),
    ("limits.leader_speed_mps", "leader_speed_mps: 1.0e+300"),
    ("limits.leader_speed_mps", "leader_speed_mps: " + "9" * 400),    # an integer no float holds
    ("limits.leader_speed_mps", "leader_speed_mps: .nan"),
    ("mavlink.heartbeat_hz", None),
])
@pytest.mark.parametrize("command", ["fleet", "emulate"])
def test_cli_refuses_absurd_numbers(tmp_path, command, field, text):
    src = (CONFIGS / "fleet.yaml").read_text()
    src = src.replace("leader_speed_mps: 1.5", text) if text else src.replace("heartbeat_hz: 1.0", "heartbeat_hz: 1e9")
    r = run(tmp_path, command, src)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    line, = r.stderr.strip().splitlines()
    assert field in line and ("<= 20" in line or "finite" in line or "between 0.2 and 50" in line), line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text", ["1e9", "1.0e9", "1E9", "+1e9", "1.0e+9", ".5e10"])
def test_exponents_are_numbers(text):
    # PyYAML (YAML 1.1) reads 1e9 and 1.0e9 as text; written so, a number must still be a number (and checked)
    from usvlink.config import parse_yaml

    assert isinstance(parse_yaml(f"a: {text}")["a"], float)
    d = fleet()
    d["mavlink"]["heartbeat_hz"] = parse_yaml(f"a: {text}")["a"]
    with pytest.raises(ConfigError) as e:
        load_dataclass(FleetConfig, d)
    assert e.value.path == "mavlink.heartbeat_hz" and "between 0.2 and 50" in e.value.problem


def test_ints_and_strings_stay_what_they_were():
    from usvlink.config import parse_yaml

    assert parse_yaml("a: 12\nb: 1_000\nc: 0x10\nd: e9\ne: '1e9'\nf: 1.5\ng: 1e\n") == \
        {"a": 12, "b": 1000, "c": 16, "d": "e9", "e": "1e9", "f": 1.5, "g": "1e"}


def test_sim_scenario_numbers_have_ranges_too(tmp_path):
    text = (CONFIGS / "paper-obstacles.yaml").read_text().replace("max_turn_rate_dps: 15", "max_turn_rate_dps: 1e300")
    r = run(tmp_path, "sim", text, "--no-figures", "--quiet")
    assert r.returncode == 2 and "limits.max_turn_rate_dps: must be > 0 and <= 360" in r.stderr
    assert "Traceback" not in r.stderr


def test_what_is_used_stays_legal():
    # the paper's 0.1 m/s, benchmarks' speed-up of 200 (emulator_load's ladder runs to 500), 50 Hz control
    d = fleet()
    d["control_rate_hz"] = 50
    d["mavlink"]["heartbeat_hz"] = 50
    d["emulator"].update(speedup=500, contact_check_hz=200, seed=2**32 - 1)
    d["limits"] = {"leader_speed_mps": 0.1, "follower_max_speed_mps": 0.1, "max_turn_rate_dps": 15}
    load_dataclass(FleetConfig, d)
    assert load_dataclass(EmulatorConfig, {"speedup": 200}).speedup == 200
    s = load_dataclass(ScenarioConfig, {"goal": {"x_m": 48.1, "y_m": 38.1}, "max_iterations": 100_000,
                                        "limits": {"leader_speed_mps": 0.1, "follower_max_speed_mps": 0.2,
                                                   "max_turn_rate_dps": 15}, "dt_s": 0.1,
                                        "safety": {"margin_m": 0.0, "hard_margin_m": 0.0, "grid_cell_m": 0.25}})
    assert s.limits.leader_speed_mps == 0.1
