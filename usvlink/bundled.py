"""The configs shipped with usvlink, and `usvlink config list | show | init | schema`.

They ship as the package ``usvlink._configs`` (the repository's configs/ folder,
mapped in pyproject.toml) and are read through importlib.resources
(:func:`usvlink.config.embedded_config_path`), so an installed usvlink finds
them without the source tree. A config is named by its file name with or
without ``.yaml`` (``fleet``, ``fleet.yaml``).
"""
from __future__ import annotations

import sys
from pathlib import Path

from usvlink.config import ConfigError, embedded_config_path, read_yaml

SUFFIX = ".yaml"


def names() -> list[str]:
    """The bundled configs' names (file names without .yaml), sorted."""
    root = embedded_config_path(".")
    return sorted(p.name[: -len(SUFFIX)] for p in root.iterdir() if p.name.endswith(SUFFIX))


def bundled_name(text: str) -> str | None:
    """The bundled config ``text`` names (``fleet``, ``fleet.yaml``), or None."""
    stem = text[: -len(SUFFIX)] if text.endswith(SUFFIX) else text
    return stem if stem in names() else None


def path_of(name: str) -> Path:
    """The file of a bundled config; an unknown name is a ConfigError naming NAME."""
    stem = bundled_name(name)
    if stem is None:
        raise ConfigError("NAME", f"no bundled config {name!r} (bundled: {', '.join(names())})")
    return embedded_config_path(stem + SUFFIX)


def kind(name: str) -> str:
    """'fleet' (for `usvlink fleet` and `emulate`) or 'scenario' (for `usvlink sim`)."""
    data = read_yaml(path_of(name))
    return "fleet" if isinstance(data, dict) and "vessels" in data else "scenario"


def summary(name: str, width: int = 90) -> str:
    """The first sentence of the config's leading comment, cut to ``width`` characters."""
    words = []
    for line in path_of(name).read_text().splitlines():
        if not line.startswith("#"):
            break
        words += line.lstrip("#").split()
    text = " ".join(words)
    end = text.find(". ")
    text = text if end < 0 else text[: end + 1]
    return text if len(text) <= width else text[: width - 3].rstrip() + "..."


def resolve_config_arg(text: str, command: str) -> str:
    """A --config argument as given, or, when no such file exists and it names a bundled config
    (``fleet``, ``fleet.yaml``, ``configs/fleet.yaml``), the bundled file (said on stderr).

    Only a bare name or a name under ``configs/`` falls back: any other missing path is the
    user's and stays an error. A bare ``fleet`` beside a ``fleet.yaml`` (say, one that `usvlink
    config init fleet .` copied out and the user edited) is that file, not the bundled one."""
    p = Path(text)
    if p.exists() or p.parent not in (Path("."), Path("configs")):
        return text
    own = p.with_name(p.name + SUFFIX)
    if not p.name.endswith(SUFFIX) and own.is_file():
        print(f"usvlink {command}: no file {text} here; using {own}", file=sys.stderr)
        return str(own)
    stem = bundled_name(p.name)
    if stem is None:
        return text
    found = path_of(stem)
    print(f"usvlink {command}: no file {text} here; using the bundled config {stem} ({found})", file=sys.stderr)
    return str(found)


def init(name: str, folder: str | Path, force: bool = False) -> Path:
    """Copy a bundled config into ``folder`` (created if missing) as NAME.yaml; FileExistsError
    when the file is there and not ``force``."""
    src = path_of(name)
    dst = Path(folder) / src.name
    if dst.exists() and not force:
        raise FileExistsError(str(dst))
    dst.parent.mkdir(parents=True, exist_ok=True)
    dst.write_text(src.read_text())
    return dst


def main(args) -> int:
    """`usvlink config ...`."""
    action = args.config_command
    if action == "list":
        rows = [(n, kind(n), summary(n)) for n in names()]
        width = max(len(n) for n, _, _ in rows)
        for n, k, s in rows:
            print(f"{n:<{width}}  {k:<8}  {s}")
        return 0
    if action == "show":
        sys.stdout.write(path_of(args.name).read_text())
        return 0
    if action == "init":
        try:
            dst = init(args.name, args.dir, force=args.force)
        except FileExistsError as e:
            print(f"usvlink config init: {e} exists; --force overwrites it", file=sys.stderr)
            return 1
        print(f"usvlink config init: wrote {dst}", file=sys.stderr)
        return 0
    if action == "schema":
        import json

        from usvlink.config_schema import config_schema

        print(json.dumps(config_schema(args.kind), indent=2))
        return 0
    raise AssertionError(action)
