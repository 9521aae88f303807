"""Config files that cannot hurt: every command that takes --config refuses what is not a small UTF-8
YAML file with one line naming the file, exit 2, no traceback, and does not hang on a device."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml

from conftest import CONFIGS, REPO
from usvlink.config import MAX_CONFIG_BYTES, ConfigError, load_fleet, parse_yaml, read_config_text

COMMANDS = {
    "sim": ["sim"],
    "fleet": ["fleet"],
    "emulate": ["emulate"],
    "obstacle add": ["obstacle", "add", "--lat", "-35.36", "--lon", "149.16", "--radius-m", "2", "--wait-s", "0.1"],
    "obstacle remove": ["obstacle", "remove", "--id", "x", "--wait-s", "0.1"],
}


def usvlink(tmp_path, command: str, config: str, timeout: float = 30) -> subprocess.CompletedProcess:
    """`python -m usvlink.cli COMMAND --config CONFIG` as a user runs it (a timeout is a hang: the test fails)."""
    return subprocess.run([sys.executable, "-m", "usvlink.cli", *COMMANDS[command], "--config", config,
                           "--out", str(tmp_path / "out")] if command in ("sim", "fleet", "emulate") else
                          [sys.executable, "-m", "usvlink.cli", *COMMANDS[command], "--config", config],
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)


def fleet_text() -> str:
    return (CONFIGS / "fleet.yaml").read_text()


def bad_files(tmp_path) -> dict[str, tuple[str, str]]:
    """case -> (path, words the error must contain)."""
    d = tmp_path / "files"
    d.mkdir()
    binary = d / "binary.yaml"
    binary.write_bytes(bytes(range(256)) * 8)
    utf16 = d / "utf16.yaml"
    utf16.write_text(fleet_text(), encoding="utf-16")           # with its BOM
    utf16le = d / "utf16le.yaml"
    utf16le.write_text(fleet_text(), encoding="utf-16-le")     # no BOM: NUL bytes between ASCII letters
    latin1 = d / "latin1.yaml"
    latin1.write_bytes(fleet_text().replace("# The demo fleet", "# Flotte de démonstration").encode("latin-1"))
    big = d / "big.yaml"
    big.write_text(fleet_text() + "#" * (2 * MAX_CONFIG_BYTES) + "\n")    # 2 MiB of comment: valid YAML
    folder = d / "folder.yaml"
    folder.mkdir()
    return {
        "binary": (str(binary), "is not text"),
        "utf-16": (str(utf16), "UTF-16"),
        "utf-16-le": (str(utf16le), "UTF-16"),
        "latin-1": (str(latin1), "is not UTF-8"),
        "2 MiB": (str(big), "1 MiB"),
        "directory": (str(folder), "is a directory"),
        "missing": (str(d / "nope.yaml"), "No such file"),
        "/dev/zero": ("/dev/zero", "not a regular file"),
        "/dev/urandom": ("/dev/urandom", "not a regular file"),
    }


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_refuses_unreadable_files_in_one_line(tmp_path, command):
    for case, (path, words) in bad_files(tmp_path).items():
        r = usvlink(tmp_path, command, path, timeout=20)      # /dev/zero, /dev/urandom: must not hang
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2, (case, r.stderr)
        assert "Traceback" not in r.stderr, (case, r.stderr)
        assert len(lines) == 1 and path in lines[0] and words in lines[0], (case, r.stderr)
        assert not (tmp_path / "out").exists(), case


def test_a_fifo_neither_hangs_nor_is_read(tmp_path):
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)                 # no writer: a plain open() would wait for one forever
    r = usvlink(tmp_path, "fleet", str(fifo), timeout=20)
    assert r.returncode == 2 and "not a regular file" in r.stderr and "Traceback" not in r.stderr


def test_reader_caps_what_it_reads(tmp_path):
    p = tmp_path / "exact.yaml"
    p.write_text("a: 1\n" + "#" * (MAX_CONFIG_BYTES - 6) + "\n")
    assert len(p.read_bytes()) == MAX_CONFIG_BYTES
    assert parse_yaml(read_config_text(p)) == {"a": 1}            # 1 MiB itself is fine
    p.write_text("a: 1\n" + "#" * (MAX_CONFIG_BYTES - 5) + "\n")
    with pytest.raises(ConfigError, match="1 MiB"):
        read_config_text(p)
    bom = tmp_path / "bom.yaml"
    bom.write_bytes(b"\xef\xbb\xbfa: 1\n")                         # a UTF-8 BOM is UTF-8
    assert parse_yaml(read_config_text(bom)) == {"a": 1}


DUPLICATES = [
    ("fleet: demo\nfleet: other\n", "fleet"),
    ("mission:\n  goal: {x_m: 1, y_m: 2}\n  arrival_radius_m: 2\n  arrival_radius_m: 30\n", "mission.arrival_radius_m"),
    ("vessels:\n  - {id: a, sysid: 1, link: 'udpout:127.0.0.1:1'}\n  - {id: b, sysid: 2, sysid: 3, link: x}\n",
     "vessels[1].sysid"),
    ("emulator:\n  motion: {max_speed_mps: 3.0}\n  motion: {max_speed_mps: 9.0}\n", "emulator.motion"),
]


@pytest.mark.parametrize("text, path", DUPLICATES, ids=[d[1] for d in DUPLICATES])
def test_duplicate_keys_are_errors_naming_the_key_path(text, path):
    with pytest.raises(ConfigError) as e:
        parse_yaml(text)
    assert e.value.path == path and "duplicate key" in e.value.problem


def test_merge_keys_and_aliases_are_not_duplicates():
    data = parse_yaml("base: &b {x_m: 1, y_m: 2}\ngoal:\n  <<: *b\n  y_m: 5\nother: *b\n")
    assert data["goal"] == {"x_m": 1, "y_m": 5} and data["other"] == {"x_m": 1, "y_m": 2}


def test_deep_nesting_is_an_error_not_a_crash():
    with pytest.raises(ConfigError, match="invalid YAML"):
        parse_yaml("a: " + "[" * 100_000 + "]" * 100_000 + "\n")


def test_cli_duplicate_key_names_it(tmp_path):
    text = fleet_text().replace("control_rate_hz: 10\n", "control_rate_hz: 10\ncontrol_rate_hz: 50\n")
    p = tmp_path / "dup.yaml"
    p.write_text(text)
    for command in ("fleet", "emulate"):
        r = usvlink(tmp_path, command, str(p))
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        line, = r.stderr.strip().splitlines()
        assert "control_rate_hz: duplicate key" in line and str(p) in line


def test_shipped_configs_still_load():
    for name in ("fleet.yaml", "companion.yaml"):
        load_fleet(CONFIGS / name)
    for name in ("paper-obstacles.yaml", "paper-no-obstacles.yaml", "paper-obstacles-safe.yaml"):
        assert yaml.safe_load((CONFIGS / name).read_text()) == parse_yaml(read_config_text(CONFIGS / name))


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/urandom"])
def test_a_signing_key_file_that_is_a_device_is_refused_not_read(tmp_path, device):
    p = tmp_path / "keyed.yaml"
    p.write_text(fleet_text().replace("mavlink: {sysid: 255", f"mavlink: {{signing_key_file: {device}, sysid: 255"))
    for command in ("fleet", "emulate"):
        r = usvlink(tmp_path, command, str(p), timeout=20)      # read to its end: a hang or all memory
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        line, = r.stderr.strip().splitlines()
        assert "mavlink.signing_key_file: is not a regular file" in line


@pytest.mark.parametrize("argv, field", [
    (["campaign", "--seeds", "1", "--safety", "margin_m=[", "--out", "OUT"], "--safety"),
    (["campaign", "--seeds", "1", "--safety", "margin_m=1e9", "--out", "OUT"], "safety.margin_m"),
    (["sim", "--compare", "follower_max_speed_mps=[0.1", "--out", "OUT"], "--compare"),
])
def test_values_on_the_command_line_are_read_like_config_files(tmp_path, argv, field):
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", *[str(tmp_path / "o") if a == "OUT" else a for a in argv]],
                       capture_output=True, text=True, timeout=60, cwd=REPO)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    line, = r.stderr.strip().splitlines()
    assert f"{field}: " in line


def test_a_nest_of_aliases_is_refused_at_once(tmp_path):
    # "billion laughs": 9 levels of 9 aliases, 387 million strings if anything walks or prints it in full
    nest = ['  - &l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    nest += [f"  - &l{k} [{', '.join([f'*l{k - 1}'] * 9)}]" for k in range(1, 9)]
    p = tmp_path / "laughs.yaml"
    p.write_text(fleet_text().replace("fleet: demo\n", "fleet:\n" + "\n".join(nest) + "\n"))
    r = usvlink(tmp_path, "fleet", str(p), timeout=20)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    line, = r.stderr.strip().splitlines()
    assert "fleet: expected a string" in line and len(line) < 400
