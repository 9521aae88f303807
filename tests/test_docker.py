"""docker/: hadolint on the Dockerfile, the compose file against the compose specification, and what
neither linter knows (non-root, healthcheck, no arch-specific bits, the mounted config is a valid fleet file)."""
from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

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


def test_compose_runs_the_emulator_and_a_fleet_service_on_the_shipped_config():
    compose = yaml.safe_load((DOCKER / "compose.yaml").read_text())
    services = compose["services"]
    assert services["emulator"]["command"][0] == "emulate" and services["fleet"]["command"][0] == "fleet"
    for name in ("emulator", "fleet"):
        mounts = [m for m in services[name]["volumes"] if isinstance(m, dict) and m.get("target") == "/config/fleet.yaml"]
        assert mounts and mounts[0]["read_only"]
        source = (DOCKER / mounts[0]["source"]).resolve()
        cfg = load_fleet(source)  # the mounted file is a valid fleet config
    # the fleet shares the emulator's network namespace, which is what loopback links need
    assert services["fleet"]["network_mode"] == "service:emulator"
    assert all("127.0.0.1" in v.link for v in cfg.vessels)
    assert "test" in services["fleet"]["healthcheck"] and services["emulator"]["healthcheck"]["disable"]
