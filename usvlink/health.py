"""Liveness of a running service, for Docker's HEALTHCHECK.

The service calls :func:`write_status` every tick; ``python -m usvlink.health
--max-age-s 5`` exits 0 while the file is fresh and well formed, 1 otherwise
(missing, unreadable, not JSON, no ``time_unix``/``state``/``vessels``, too
old, or the service says ``state: "failed"``). The file's path comes from
``USVLINK_STATUS_FILE`` (default ``/tmp/usvlink-status.json``).

Status file: ``{"time_unix": <float>, "state": "<starting|running|stopping|...>",
"vessels": {"<id>": {...}}, ...}`` — extra keys are the service's business.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Mapping

ENV_VAR = "USVLINK_STATUS_FILE"
DEFAULT_PATH = "/tmp/usvlink-status.json"
UNHEALTHY_STATES = frozenset({"failed"})


def status_path() -> Path:
    return Path(os.environ.get(ENV_VAR) or DEFAULT_PATH)


def write_status(path: str | os.PathLike | None, payload: Mapping[str, Any]) -> None:
    """Atomically replace the status file (a reader never sees half a file). ``path`` None: from the env."""
    p = Path(path) if path is not None else status_path()
    data = json.dumps(payload, separators=(",", ":"), allow_nan=False, default=str).encode()
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def check(path: str | os.PathLike, max_age_s: float, now_unix: float) -> str | None:
    """None when healthy, else why not (pure apart from reading the file)."""
    try:
        body = json.loads(Path(path).read_bytes())
    except FileNotFoundError:
        return f"{path}: no status file"
    except (OSError, ValueError) as e:
        return f"{path}: unreadable: {e}"
    if not isinstance(body, dict):
        return f"{path}: not a JSON object"
    t = body.get("time_unix")
    if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
        return f"{path}: no time_unix"
    if not isinstance(body.get("state"), str):
        return f"{path}: no state"
    if not isinstance(body.get("vessels"), dict):
        return f"{path}: no vessels"
    age = now_unix - t
    if age > max_age_s:
        return f"{path}: stale, written {age:.1f} s ago (limit {max_age_s:g} s)"
    if body["state"] in UNHEALTHY_STATES:
        return f"{path}: service state is {body['state']!r}"
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m usvlink.health", description=__doc__.splitlines()[0])
    ap.add_argument("--max-age-s", type=float, default=5.0, help="older status is unhealthy (default 5)")
    ap.add_argument("--file", help=f"status file (default ${ENV_VAR} or {DEFAULT_PATH})")
    args = ap.parse_args(argv)
    problem = check(args.file or status_path(), args.max_age_s, time.time())
    if problem:
        print(f"unhealthy: {problem}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
