"""docker/: hadolint on the Dockerfile, the compose file against the compose specification, the systemd
units through systemd-analyze and a parser, and what no linter knows (non-root in dialout, healthcheck,
no arch-specific bits, one agent per boat with only its own certificate, the mounted config valid)."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import REPO
from usvlink.config import load_fleet

DOCKER = REPO / "docker"


def tool(name: str) -> str:
    """The linters come with the test extra, in the venv beside this interpreter."""
    beside = Path(sys.executable).parent / name
    found = str(beside) if beside.exists() else shutil.which(name)
    assert found, f"{name} not installed (pip install -e '.[test]')"
    return found


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) with continuation lines joined and comments dropped."""
    text = re.sub(r"\\\n\s*", " ", (DOCKER / "Dockerfile").read_text())
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            word, _, rest = line.partition(" ")
            out.append((word.upper(), rest.strip()))
    return out


def test_hadolint_is_clean():
    r = subprocess.run([tool("hadolint"), "--no-color", str(DOCKER / "Dockerfile")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.strip() == "", r.stdout + r.stderr


def test_compose_file_follows_the_compose_spec():
    r = subprocess.run([tool("check-jsonschema"), "--builtin-schema", "vendor.compose-spec",
                        str(DOCKER / "compose.yaml")], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_image_is_slim_multi_arch_non_root_with_the_usvlink_healthcheck():
    ins = instructions()
    froms = [a for i, a in ins if i == "FROM"]
    assert froms and all(re.match(r"python:3\.\d+-slim", f) for f in froms)
    assert not any("--platform" in a for i, a in ins if i == "FROM")
    body = " ".join(a for _, a in ins)
    assert not re.search(r"amd64|x86_64|aarch64|arm64|armhf|armv7", body), "arch-specific bits"
    users = [a for i, a in ins if i == "USER"]
    assert users and users[-1].split(":")[0] not in ("0", "root")
    (health,) = [a for i, a in ins if i == "HEALTHCHECK"]
    assert '"usvlink.health"' in health and '"--max-age-s"' in health
    # everything the image copies from the build context exists
    for i, a in ins:
        if i == "COPY" and "--from" not in a:
            for src in a.split()[:-1]:
                assert (REPO / src).exists(), src


def mounts(service: dict) -> dict[str, dict]:
    """target -> the bind mount, for a service's long-form volumes."""
    return {m["target"]: m for m in service["volumes"] if isinstance(m, dict)}


def test_compose_runs_one_agent_per_boat_the_emulator_and_a_router_on_a_secured_bus():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    assert services["emulator"]["command"][0] == "emulate" and services["router"]["command"][0] == "router"
    cfg_mount = mounts(services["emulator"])["/config/fleet.yaml"]
    assert cfg_mount["read_only"]
    cfg = load_fleet((DOCKER / cfg_mount["source"]).resolve())  # the mounted file is a valid fleet config
    assert cfg.zenoh.tls is not None and cfg.zenoh.mode == "client"
    certs = cfg.zenoh.tls.certs_dir
    agents = {name: svc for name, svc in services.items() if name.startswith("agent-")}
    driven = []
    for name, svc in agents.items():
        cmd = svc["command"]
        assert cmd[0] == "fleet" and cmd[cmd.index("--config") + 1] == "/config/fleet.yaml"
        vid = cmd[cmd.index("--vessels") + 1]
        driven.append(vid)
        m = mounts(svc)
        # its own certificate and key, the CA's certificate, and no other identity's key
        assert {t for t in m if t.startswith(certs)} == {f"{certs}/ca.pem", f"{certs}/{vid}.pem", f"{certs}/{vid}.key"}
        assert all(mt["read_only"] for t, mt in m.items() if t.startswith(certs))
        assert m["/config/fleet.yaml"]["source"] == cfg_mount["source"]
        assert "network_mode" not in svc and "test" in svc["healthcheck"]
        assert {"emulator", "router"} <= set(svc["depends_on"])
    assert sorted(driven) == sorted(v.id for v in cfg.vessels)  # one agent per boat, each boat once
    # the emulator's boats on their own links: every vessel's link points at the emulator's container
    from usvlink.mavlink.wire import parse_link_url

    links = [parse_link_url(v.link) for v in cfg.vessels]
    assert all(a.host == "emulator" for a in links) and len({a.port for a in links}) == len(links)
    # the agents reach each other only through the router, which listens where they connect
    router_cmd = services["router"]["command"]
    listen = router_cmd[router_cmd.index("--listen") + 1]
    assert all(ep.startswith("tls/router:") and ep.rsplit(":", 1)[1] == listen.rsplit(":", 1)[1]
               for ep in cfg.zenoh.connect)
    assert set(mounts(services["router"])) >= {f"{certs}/ca.pem", f"{certs}/router.pem", f"{certs}/router.key"}
    assert services["emulator"]["healthcheck"]["disable"]


def test_image_user_opens_serial_devices():
    (run,) = [a for i, a in instructions() if i == "RUN" and "useradd" in a]
    assert re.search(r"--groups\s+dialout\b", run), run


def unit(name: str):
    import configparser

    parser = configparser.ConfigParser(strict=True, interpolation=None)
    parser.optionxform = str  # systemd keys are case-sensitive
    parser.read_string((DOCKER / name).read_text())
    return parser


SYSTEMD_SERVICE_KEYS = {"Type", "User", "Group", "SupplementaryGroups", "ExecStart", "KillSignal", "TimeoutStopSec",
                        "Restart", "RestartSec", "StateDirectory", "RuntimeDirectory", "Environment",
                        "NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp", "ReadWritePaths"}


def test_systemd_units_parse_and_run_the_agent_and_the_router():
    from usvlink.cli import build_parser

    for name, command in (("usvlink@.service", "fleet"), ("usvlink-router.service", "router")):
        u = unit(name)
        assert set(u.sections()) == {"Unit", "Service", "Install"}
        svc = u["Service"]
        assert set(svc) <= SYSTEMD_SERVICE_KEYS, set(svc) - SYSTEMD_SERVICE_KEYS
        assert svc["User"] not in ("root", "0") and svc["KillSignal"] == "SIGTERM"
        argv = svc["ExecStart"].replace("%i", "usv1").split()
        assert argv[0].endswith("/usvlink")
        args = build_parser().parse_args(argv[1:])  # the command line is one our CLI takes
        assert args.command == command
        assert u["Install"]["WantedBy"] == "multi-user.target"
    agent = unit("usvlink@.service")["Service"]
    assert "dialout" in agent["SupplementaryGroups"].split()
    assert build_parser().parse_args(agent["ExecStart"].replace("%i", "usv1").split()[1:]).vessels == "usv1"


def test_systemd_analyze_verifies_the_units(tmp_path):
    analyze = shutil.which("systemd-analyze")
    if analyze is None:  # the parser test above still runs
        pytest.skip("systemd-analyze not installed")
    for src, dst in (("usvlink@.service", "usvlink@usv1.service"), ("usvlink-router.service", "usvlink-router.service")):
        text = (DOCKER / src).read_text()
        # the unit's binary is installed on a boat, not here: stand in an executable that exists
        (tmp_path / dst).write_text(text.replace("/opt/usvlink/bin/usvlink", sys.executable))
        r = subprocess.run([analyze, "verify", str(tmp_path / dst)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 and not (r.stdout + r.stderr).strip(), r.stdout + r.stderr
