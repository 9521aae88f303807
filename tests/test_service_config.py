"""Bad fleet configs and arguments: `usvlink fleet` names the field, exits 2, no traceback, commands nothing."""
from __future__ import annotations

import subprocess
import sys

import pytest
import yaml

from conftest import CONFIGS, REPO
from usvlink.config import load_fleet
from usvlink.service import own_vessel_ids


def base() -> dict:
    return yaml.safe_load((CONFIGS / "fleet.yaml").read_text())


def run_fleet(tmp_path, data, *extra):
    p = tmp_path / "bad.yaml"
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return subprocess.run([sys.executable, "-m", "usvlink.cli", "fleet", "--config", str(p),
                           "--out", str(tmp_path / "run"), *extra],
                          capture_output=True, text=True, timeout=60, cwd=REPO)


def edit(fn):
    d = base()
    fn(d)
    return d


CASES = [
    (edit(lambda d: d["vessels"][1].update(link="udpot:127.0.0.1:14552")), "vessels[1].link", "unknown link scheme"),
    (edit(lambda d: d["vessels"][2].update(sysid=255)), "vessels[2].sysid", "must be between"),
    (edit(lambda d: d["vessels"][3].update(sysid=1)), "vessels[3].sysid", "duplicates"),
    (edit(lambda d: d["mission"].update(waypoints=[{"x_m": 1, "y_m": 2}])), "mission", "exactly one"),
    (edit(lambda d: d["mission"].update(goal={"x_m": 1})), "mission.goal", "both x_m and y_m"),
    (edit(lambda d: d.update(control_rate_hz=0)), "control_rate_hz", "between"),
    (edit(lambda d: d["zenoh"].update(listen=["127.0.0.1:7447"])), "zenoh.listen[0]", "expected <protocol>"),
    (edit(lambda d: d["mavlink"].update(signing_key_file="/nonexistent/key")), "mavlink.signing_key_file", ""),
    (edit(lambda d: d.pop("limits")), "limits", "required"),
]


@pytest.mark.parametrize("data, field, words", CASES, ids=[c[1] for c in CASES])
def test_bad_config_names_the_field_and_exits_2(tmp_path, data, field, words):
    if field == "mavlink.signing_key_file":  # checked when the service opens its links: run the CLI
        r = run_fleet(tmp_path, data)
        assert r.returncode == 2 and field in r.stderr and "Traceback" not in r.stderr, r.stderr
        assert not (tmp_path / "run" / "run.jsonl").exists()
        return
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(Exception) as e:
        load_fleet(p)
    assert getattr(e.value, "path", None) == field and words in e.value.problem


def test_cli_bad_config_and_bad_vessels_argument(tmp_path):
    # one CLI run per kind of failure (process start-up is the cost): YAML syntax, a schema error, --vessels
    r = run_fleet(tmp_path, "fleet: [unclosed\n")
    assert r.returncode == 2 and "invalid YAML" in r.stderr and "Traceback" not in r.stderr
    r = run_fleet(tmp_path, CASES[0][0])
    assert r.returncode == 2 and "vessels[1].link" in r.stderr and "Traceback" not in r.stderr
    r = run_fleet(tmp_path, base(), "--vessels", "usv0,usv9")
    assert r.returncode == 2 and "--vessels" in r.stderr and "usv9" in r.stderr and "Traceback" not in r.stderr
    # a link that cannot be opened (a host that does not resolve) is the config's fault too
    d = base()
    d["vessels"][2]["link"] = "udpout:no-such-host.invalid:14553"
    r = run_fleet(tmp_path, d)
    assert r.returncode == 2 and "vessels[2].link" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_vessel_selection():
    cfg = load_fleet(CONFIGS / "fleet.yaml")
    assert own_vessel_ids(cfg, None) == [v.id for v in cfg.vessels]
    assert own_vessel_ids(cfg, "usv2, usv3") == ["usv2", "usv3"]
    with pytest.raises(Exception) as e:
        own_vessel_ids(cfg, "usv0,nope")
    assert e.value.path == "--vessels"


def test_shipped_fleet_configs_load():
    for name in ("fleet.yaml", "companion.yaml"):
        cfg = load_fleet(CONFIGS / name)
        assert cfg.vessels and cfg.mavlink.sysid == 255
    assert not load_fleet(CONFIGS / "fleet.yaml").zenoh.multicast_scouting
