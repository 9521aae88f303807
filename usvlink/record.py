"""The run log: JSONL, one header line, one line per step, one end line.

Written by `usvlink sim` and by the fleet service, read by `usvlink report`.
Every line is a JSON object with a ``kind``:

- ``header``: ``format`` (``usvlink-run/1``), ``planner``, ``dt_s``, ``n_boats``,
  ``boat`` {length_m, width_m}, ``goal`` [x, y], ``obstacles`` [[x, y, r, vx, vy], ...],
  optional ``vessels`` (ids, leader first), ``scenario`` (the config), ``source``.
- ``step``: ``i`` (iteration; 0 is the start), ``t_s``, per boat (leader first):
  ``positions`` [[x, y]], ``headings`` (rad), ``speeds`` (m/s), ``slots`` [[x, y]],
  ``forces`` {attraction, repulsion, total: [[fx, fy]]}, ``reference`` ("goal" |
  "slot"), ``repelled``, ``in_slot``; ``leader_at_goal``, ``stalled``, ``stall_reason``;
  ``obstacles`` only when they differ from the previous step's. Unknown values are null.
- ``end``: ``wall_time_s`` and anything else the writer knows at the end.

Local ENU metres, radians counter-clockwise from +x, like the planner.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

FORMAT = "usvlink-run/1"
LOG_NAME = "run.jsonl"
RUN_FILES = (LOG_NAME, "summary.json", "tlogs")  # what makes a folder a run's
FORCE_NAMES = ("attraction", "repulsion", "total")


def _nums(a: Any, digits: int = 6) -> Any:
    """An array as nested lists of rounded floats, NaN as null."""
    arr = np.round(np.asarray(a, dtype=float), digits)
    if np.isnan(arr).any():
        return np.where(np.isnan(arr), None, arr).tolist()
    return arr.tolist()


def obstacles_rows(centres: np.ndarray, radii: np.ndarray, velocities: np.ndarray | None = None) -> list:
    """Obstacles as [[x, y, r, vx, vy], ...] for a log line."""
    m = len(radii)
    v = np.zeros((m, 2)) if velocities is None else np.asarray(velocities, float).reshape(-1, 2)
    return _nums(np.column_stack([np.asarray(centres, float).reshape(-1, 2), radii, v]) if m else np.zeros((0, 5)))


def make_header(*, planner: str, dt_s: float, n_boats: int, boat_length_m: float, boat_width_m: float,
                goal: Any, obstacles: list, source: str, **extra: Any) -> dict:
    return {"kind": "header", "format": FORMAT, "planner": planner, "dt_s": dt_s, "n_boats": n_boats,
            "boat": {"length_m": boat_length_m, "width_m": boat_width_m},
            "goal": _nums(goal), "obstacles": obstacles, "source": source, **extra}


def make_step(*, i: int, t_s: float, positions: Any, headings: Any, speeds: Any, slots: Any,
              forces: dict | None, reference: Any, repelled: Any, in_slot: Any,
              leader_at_goal: bool, stalled: bool = False, stall_reason: str | None = None,
              obstacles: list | None = None, **extra: Any) -> dict:
    n = len(positions)
    zeros = np.zeros((n, 2))
    forces = forces or {}
    rec = {"kind": "step", "i": int(i), "t_s": round(float(t_s), 6),
           "positions": _nums(positions), "headings": _nums(headings), "speeds": _nums(speeds),
           "slots": _nums(slots),
           "forces": {k: _nums(forces.get(k, zeros)) for k in FORCE_NAMES},
           "reference": [str(r) for r in reference], "repelled": [bool(b) for b in repelled],
           "in_slot": [bool(b) for b in in_slot], "leader_at_goal": bool(leader_at_goal),
           "stalled": bool(stalled), "stall_reason": stall_reason, **extra}
    if obstacles is not None:
        rec["obstacles"] = obstacles
    return rec


def step_from_result(i: int, t_s: float, result: Any, obstacles: list | None = None) -> dict:
    """A step line from a planner StepResult."""
    s = result.state
    return make_step(i=i, t_s=t_s, positions=s.positions, headings=s.headings, speeds=s.speeds,
                     slots=result.slots, forces=result.forces, reference=result.reference,
                     repelled=result.repelled, in_slot=result.in_slot, leader_at_goal=result.leader_at_goal,
                     stalled=result.stalled, stall_reason=result.stall_reason, obstacles=obstacles)


class RunLogWriter:
    """Writes a run log line by line (flushed, so a killed run leaves a readable log)."""

    def __init__(self, path: str | Path, header: dict):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = self.path.open("w")
        self.write(header)

    def write(self, record: dict) -> None:
        assert self._f is not None, "run log closed"
        self._f.write(json.dumps(record, separators=(",", ":")) + "\n")

    def close(self, end: dict | None = None) -> None:
        if self._f is None:
            return
        if end is not None:
            self.write({"kind": "end", **end})
        self._f.close()
        self._f = None

    def __enter__(self) -> "RunLogWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass
class Trajectory:
    """A run as arrays over steps (index k = the k-th recorded line, k = 0 the start)."""

    header: dict
    iterations: np.ndarray      # (T,)
    t_s: np.ndarray             # (T,)
    positions: np.ndarray       # (T, N, 2)
    headings: np.ndarray        # (T, N)
    speeds: np.ndarray          # (T, N)
    slots: np.ndarray           # (T, N, 2)
    forces: dict                # name -> (T, N, 2)
    reference: np.ndarray       # (T, N) str
    repelled: np.ndarray        # (T, N) bool
    in_slot: np.ndarray         # (T, N) bool
    leader_at_goal: np.ndarray  # (T,) bool
    stalled: np.ndarray         # (T,) bool
    stall_reasons: list         # (T,) str | None
    obstacles: list             # (T,) of (M, 5) arrays [x, y, r, vx, vy]
    end: dict = field(default_factory=dict)

    @property
    def n_boats(self) -> int:
        return self.positions.shape[1]

    @property
    def goal(self) -> np.ndarray:
        return np.asarray(self.header["goal"], float)


def trajectory_from_records(header: dict, steps: list[dict], end: dict | None = None) -> Trajectory:
    """Arrays from parsed header and step lines (null -> NaN)."""
    def col(name: str) -> np.ndarray:
        return np.array([s[name] for s in steps], dtype=float)  # None -> NaN

    obstacles = []
    current = np.array(header.get("obstacles") or np.zeros((0, 5)), dtype=float).reshape(-1, 5)
    for s in steps:
        if "obstacles" in s and s["obstacles"] is not None:
            current = np.array(s["obstacles"] or np.zeros((0, 5)), dtype=float).reshape(-1, 5)
        obstacles.append(current)
    forces = {k: np.array([s["forces"][k] for s in steps], dtype=float) for k in FORCE_NAMES}
    return Trajectory(
        header=header,
        iterations=np.array([s["i"] for s in steps], dtype=int),
        t_s=np.array([s["t_s"] for s in steps], dtype=float),
        positions=col("positions"),
        headings=col("headings"),
        speeds=col("speeds"),
        slots=col("slots"),
        forces=forces,
        reference=np.array([s["reference"] for s in steps], dtype=object),
        repelled=np.array([s["repelled"] for s in steps], dtype=bool),
        in_slot=np.array([s["in_slot"] for s in steps], dtype=bool),
        leader_at_goal=np.array([s["leader_at_goal"] for s in steps], dtype=bool),
        stalled=np.array([s.get("stalled", False) for s in steps], dtype=bool),
        stall_reasons=[s.get("stall_reason") for s in steps],
        obstacles=obstacles,
        end=end or {},
    )


def read_run_log(path: str | Path) -> Trajectory:
    """Read a run log; a truncated last line (a killed writer) is ignored."""
    return trajectory_from_records(*read_run_records(path))


def read_run_records(path: str | Path) -> tuple[dict, list[dict], dict]:
    """A run log's (header, step lines, end line or {}), as parsed JSON; a truncated last line is ignored."""
    header: dict | None = None
    steps: list[dict] = []
    end: dict = {}
    with Path(path).open() as f:
        for line in f:
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError:
                continue
            kind = rec.get("kind")
            if kind == "header":
                header = rec
            elif kind == "step":
                steps.append(rec)
            elif kind == "end":
                end = rec
    if header is None:
        raise ValueError(f"{path}: no header line")
    if not steps:
        raise ValueError(f"{path}: no step lines")
    return header, steps, end


def fresh_run_dir(path: Path) -> Path:
    """A folder of one's own for a run: ``path`` if it is new or holds no run (RUN_FILES), else the first
    of ``path-2``, ``path-3``, ... that is. Made here: mkdir is atomic, so two services started together
    onto one --out never share a new folder."""
    path = Path(path)
    for n in range(1, 10_000):
        p = path if n == 1 else path.with_name(f"{path.name}-{n}")
        try:
            p.mkdir(parents=True)
            return p
        except FileExistsError:
            if p.is_dir() and not any((p / f).exists() for f in RUN_FILES):
                return p
    raise FileExistsError(f"{path}: no free run folder name (up to -9999)")
