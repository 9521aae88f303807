"""The usual parts of a release: `usvlink --version`, the changelog, the licence."""
from __future__ import annotations

import re
import subprocess
import sys
from importlib import metadata

import usvlink

from conftest import REPO


def _pyproject_version() -> str:
    return re.search(r'^version = "([^"]+)"', (REPO / "pyproject.toml").read_text(), re.M).group(1)


def test_version_flag_prints_the_package_metadata_version(tmp_path):
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "--version"], capture_output=True, text=True,
                       timeout=60, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"usvlink {metadata.version('usvlink')}"
    assert usvlink.__version__ == metadata.version("usvlink")
    assert re.fullmatch(r"\d+\.\d+\.\d+", usvlink.__version__)


def test_changelog_has_unreleased_and_the_current_version_first():
    text = (REPO / "CHANGELOG.md").read_text()
    headings = re.findall(r"^## \[([^\]]+)\]", text, re.M)
    assert headings[0] == "Unreleased"
    assert headings[1] == _pyproject_version()     # the newest release is the version pyproject says
    assert re.search(rf"^## \[{re.escape(headings[1])}\] - \d{{4}}-\d\d-\d\d$", text, re.M)


def test_license_is_mit_as_pyproject_says():
    text = (REPO / "LICENSE").read_text()
    assert text.startswith("MIT License") and "the usvlink authors" in text
    assert re.search(r'^license = "MIT"$', (REPO / "pyproject.toml").read_text(), re.M)


def test_readme_states_the_version_policy():
    readme = (REPO / "README.md").read_text()
    section = readme[readme.index("## Versions"):]
    for word in ("major", "minor", "patch", "CHANGELOG.md"):
        assert word in section


def test_every_source_package_ships_and_none_is_named_sim():
    """A package folder left out of pyproject's list is missing from the wheel (sim/physics once was), and a
    top-level `sim` would clash with any other project's."""
    import tomllib

    tool = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed, dirs = set(tool["packages"]), tool["package-dir"]
    assert "sim" not in listed and dirs["usvlink_sim"] == "sim"
    for name, folder in (("usvlink", "usvlink"), ("usvlink_sim", "sim")):
        for init in (REPO / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(REPO / folder).parts
            assert ".".join((name, *rel)) in listed, f"{init.parent} is not packaged"
