"""`usvlink config list | show | init | schema` and --config falling back to a bundled config.

The commands run as real processes from a temporary folder, as a user outside the
repository would run them; the schema is checked with jsonschema against every
shipped config and against broken ones."""
from __future__ import annotations

import copy
import json
import subprocess
import sys

import jsonschema
import pytest
import yaml

from usvlink import bundled
from usvlink.config import ConfigError, load_dataclass
from usvlink.config_schema import KINDS, check_keywords, config_schema
from usvlink import config as c

from conftest import CONFIGS

PY = [sys.executable, "-m", "usvlink.cli"]
SHIPPED = sorted(CONFIGS.glob("*.yaml"))


def run(*args, cwd, timeout=120):
    return subprocess.run(PY + list(args), capture_output=True, text=True, timeout=timeout, cwd=cwd)


def test_list_names_every_shipped_config_with_its_kind(tmp_path):
    r = run("config", "list", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line.split()[1] for line in r.stdout.splitlines()}
    assert set(rows) == {p.stem for p in SHIPPED}
    assert rows["fleet"] == "fleet" and rows["companion"] == "fleet" and rows["paper-obstacles"] == "scenario"


def test_show_prints_the_file(tmp_path):
    for name in ("fleet", "fleet.yaml"):
        r = run("config", "show", name, cwd=tmp_path)
        assert r.returncode == 0 and r.stdout == (CONFIGS / "fleet.yaml").read_text()
    r = run("config", "show", "nope", cwd=tmp_path)
    assert r.returncode == 2 and "no bundled config 'nope'" in r.stderr and "fleet" in r.stderr
    assert "Traceback" not in r.stderr


def test_init_copies_and_refuses_to_overwrite_unless_forced(tmp_path):
    r = run("config", "init", "fleet", "mine", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    dst = tmp_path / "mine" / "fleet.yaml"
    assert dst.read_text() == (CONFIGS / "fleet.yaml").read_text()
    dst.write_text("# my edits\n")
    r = run("config", "init", "fleet", "mine", cwd=tmp_path)
    assert r.returncode == 1 and "exists" in r.stderr and "--force" in r.stderr
    assert dst.read_text() == "# my edits\n"            # untouched
    r = run("config", "init", "fleet", "mine", "--force", cwd=tmp_path)
    assert r.returncode == 0 and dst.read_text() == (CONFIGS / "fleet.yaml").read_text()


# ---------------------------------------------------------------- schema

@pytest.fixture(scope="module")
def schema():
    r = subprocess.run(PY + ["config", "schema"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    jsonschema.Draft202012Validator.check_schema(s)
    return s


def errors(schema, data):
    return list(jsonschema.Draft202012Validator(schema).iter_errors(data))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.name for p in SHIPPED])
def test_every_shipped_config_validates(schema, path):
    data = yaml.safe_load(path.read_text())
    assert errors(schema, data) == []
    kind = "fleet" if "vessels" in data else "scenario"
    assert errors(config_schema(kind), data) == []
    other = "scenario" if kind == "fleet" else "fleet"
    assert errors(config_schema(other), data)             # and is not the other kind


BROKEN = [
    ("unknown top-level key", lambda d: d.update(colour="red")),
    ("unknown nested key", lambda d: d["limits"].update(speed=1)),
    ("negative radius", lambda d: d["obstacles"][0].update(radius_m=-1.0)),
    ("planner not an enum value", lambda d: d.update(planner="fast")),
    ("string for a number", lambda d: d["limits"].update(leader_speed_mps="1.5")),
    ("sysid out of range", lambda d: d["vessels"][0].update(sysid=300)),
    ("bad vessel id", lambda d: d["vessels"][0].update(id="usv 0")),
    ("no vessels", lambda d: d.update(vessels=[])),
    ("missing mission", lambda d: d.pop("mission")),
    ("boolean for a number", lambda d: d.update(control_rate_hz=True)),
    ("control rate above its range", lambda d: d.update(control_rate_hz=100)),
]


@pytest.mark.parametrize("what,breaks", BROKEN, ids=[b[0] for b in BROKEN])
def test_a_broken_fleet_config_fails_the_schema_and_the_loader(schema, what, breaks):
    data = yaml.safe_load((CONFIGS / "fleet.yaml").read_text())
    broken = copy.deepcopy(data)
    breaks(broken)
    assert errors(schema, broken), what
    with pytest.raises(ConfigError):                        # the loader agrees: never stricter than it
        load_dataclass(c.FleetConfig, broken)


def test_schema_carries_ranges_enums_defaults_and_descriptions(schema):
    d = schema["$defs"]
    sysid = d["VesselConfig"]["properties"]["sysid"]
    assert sysid["type"] == "integer" and (sysid["minimum"], sysid["maximum"]) == (1, 254)
    assert d["ObstacleConfig"]["properties"]["radius_m"]["exclusiveMinimum"] == 0
    assert d["FleetConfig"]["properties"]["planner"]["enum"] == ["paper", "safe"]
    assert d["SafetyConfig"]["properties"]["margin_m"]["default"] == 0.3
    assert "hull" in d["SafetyConfig"]["properties"]["margin_m"]["description"]
    assert d["SafetyConfig"]["properties"]["influence_m"]["type"] == ["number", "null"]
    assert set(d["FleetConfig"]["required"]) == {"fleet", "vessels", "mission", "limits"}
    assert d["ZenohConfig"]["description"].startswith("The fleet bus")


def test_check_keywords_cover_the_loaders_checks():
    assert check_keywords(c.in_range(0.5, 50)) == {"minimum": 0.5, "maximum": 50}
    assert check_keywords(c.above(0, 20)) == {"exclusiveMinimum": 0, "maximum": 20}
    assert check_keywords(c.entries(1, 254)) == {"minItems": 1, "maxItems": 254}
    # every number field's range reaches the schema: a speed of 1e300 is refused by both
    speed = config_schema("fleet")["$defs"]["LimitsConfig"]["properties"]["leader_speed_mps"]
    assert not jsonschema.Draft202012Validator(speed).is_valid(1e300)
    # the schema's vessel-id pattern accepts and rejects what the loader's check does
    validator = jsonschema.Draft202012Validator(check_keywords(c._vessel_id) | {"type": "string"})
    for vid in ("usv0", "a-b_C", "x" * 32, "", "x" * 33, "usv 0", "usv/0", "üsv"):
        assert validator.is_valid(vid) == (c._vessel_id(vid) is None), vid


def test_schema_kinds_are_the_loaders_top_level_classes():
    assert KINDS == {"fleet": c.FleetConfig, "scenario": c.ScenarioConfig}
    assert config_schema("fleet")["$ref"] == "#/$defs/FleetConfig"


# ---------------------------------------------------------------- --config outside the repository

def test_config_outside_the_repository_falls_back_to_the_bundled_one(tmp_path):
    for arg in ("configs/paper-no-obstacles.yaml", "paper-no-obstacles.yaml", "paper-no-obstacles"):
        out = tmp_path / arg.replace("/", "_")
        r = run("sim", "--config", arg, "--out", str(out), "--no-figures", "--quiet", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert f"no file {arg} here; using the bundled config paper-no-obstacles" in r.stderr
        assert json.loads((out / "metrics.json").read_text())["reached_goal"]


def test_a_file_that_exists_wins_and_other_missing_paths_stay_errors(tmp_path):
    (tmp_path / "configs").mkdir()
    mine = yaml.safe_load((CONFIGS / "paper-no-obstacles.yaml").read_text()) | {"max_iterations": 5}
    (tmp_path / "configs" / "paper-no-obstacles.yaml").write_text(yaml.safe_dump(mine))
    r = run("sim", "--config", "configs/paper-no-obstacles.yaml", "--out", "o", "--no-figures", "--quiet",
            cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "bundled" not in r.stderr
    assert json.loads((tmp_path / "o" / "metrics.json").read_text())["iterations"] == 5
    for arg in ("elsewhere/fleet.yaml", "flete.yaml"):
        r = run("sim", "--config", arg, "--out", "o", cwd=tmp_path)
        assert r.returncode == 2 and "cannot read file" in r.stderr and "bundled" not in r.stderr


def test_resolve_config_arg_unit(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert bundled.resolve_config_arg("configs/fleet.yaml", "fleet") == str(bundled.path_of("fleet"))
    assert "using the bundled config fleet" in capsys.readouterr().err
    assert bundled.resolve_config_arg("/no/such/fleet.yaml", "fleet") == "/no/such/fleet.yaml"


def test_a_bare_name_beside_its_copied_out_file_takes_that_file(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    bundled.init("fleet", ".")                          # `usvlink config init fleet .`, then edited
    assert bundled.resolve_config_arg("fleet", "emulate") == "fleet.yaml"
    assert "using fleet.yaml" in capsys.readouterr().err
    assert bundled.resolve_config_arg("configs/fleet", "emulate") == str(bundled.path_of("fleet"))
