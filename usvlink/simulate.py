"""`usvlink sim`: the paper's kinematic experiments, offline.

``run_scenario(cfg)`` runs one scenario to the end of Algorithm 1 (leader at the
goal and every follower in its slot), to a stall, or to ``max_iterations``, and
returns the trajectory and its metrics. It is pure apart from an optional run
log, so the campaign runs it in worker processes. ``main(args)`` is the CLI.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from usvlink.config import ConfigError, ScenarioConfig, embedded_config_path, load_dataclass, read_yaml
from usvlink.config_schema import config_data
from usvlink.record import (LOG_NAME, RunLogWriter, Trajectory, make_header, make_step, obstacles_rows,
                            step_from_result, trajectory_from_records)

DEFAULT_CONFIG = "paper-obstacles.yaml"
Progress = Callable[[int, int, str], None]


@dataclass
class RunResult:
    config: ScenarioConfig
    metrics: dict
    trajectory: Trajectory
    wall_time_s: float
    log_path: Path | None = None


def run_scenario(cfg: ScenarioConfig, progress: Progress | None = None,
                 log_path: str | Path | None = None) -> RunResult:
    """Run one scenario with its planner; optionally write the run log to ``log_path``."""
    from usvlink.planner import Obstacles, initial_state, planner_step
    from usvlink.planner.params import params_from_scenario
    from usvlink.report import compute_metrics

    t0 = time.perf_counter()
    params = params_from_scenario(cfg)
    step = planner_step(cfg.planner)
    state = initial_state(params, cfg.start.x_m, cfg.start.y_m, math.radians(cfg.start.heading_deg))
    obstacles = Obstacles.from_config(cfg.obstacles)
    moving = bool(np.any(obstacles.velocities != 0))
    goal = np.array([cfg.goal.x_m, cfg.goal.y_m])
    n = state.n_boats
    header = make_header(planner=cfg.planner, dt_s=cfg.dt_s, n_boats=n, boat_length_m=cfg.boat.length_m,
                         boat_width_m=cfg.boat.width_m, goal=goal,
                         obstacles=obstacles_rows(obstacles.centres, obstacles.radii, obstacles.velocities),
                         source="usvlink sim", name=cfg.name, influence_m=cfg.gains.influence_m,
                         scenario=config_data(cfg))
    start = make_step(i=0, t_s=0.0, positions=state.positions, headings=state.headings, speeds=state.speeds,
                      slots=np.vstack([state.positions[:1], state.positions[1:]]), forces=None,
                      reference=["goal"] + ["slot"] * (n - 1), repelled=[False] * n,
                      in_slot=[False] + [True] * (n - 1), leader_at_goal=False)
    records = [start]
    writer = RunLogWriter(log_path, header) if log_path is not None else None
    try:
        if writer:
            writer.write(start)
        every = max(1, cfg.max_iterations // 200)
        for i in range(1, cfg.max_iterations + 1):
            result = step(params, state, goal, obstacles)
            state = result.state
            obs_rows = None
            if moving:  # the planner saw the obstacles where they were; they move on during the step
                obstacles = obstacles.moved(cfg.dt_s)
                obs_rows = obstacles_rows(obstacles.centres, obstacles.radii, obstacles.velocities)
            rec = step_from_result(i, i * cfg.dt_s, result, obs_rows)
            records.append(rec)
            if writer:
                writer.write(rec)
            if progress and (i % every == 0 or result.in_slot.all() or result.stalled):
                d = float(np.hypot(*(goal - state.positions[0])))
                progress(i, cfg.max_iterations, f"leader {d:.1f} m from goal, "
                                                f"{int(result.in_slot[1:].sum())}/{n - 1} followers in slot")
            if result.in_slot.all() or result.stalled:  # Algorithm 1 ends, or the planner gave up
                break
        wall = time.perf_counter() - t0
        traj = trajectory_from_records(header, records, {"wall_time_s": wall})
        metrics = compute_metrics(traj, wall_time_s=wall)
        if writer:
            writer.close({"wall_time_s": round(wall, 6), "iterations": metrics["iterations"]})
    finally:
        if writer:
            writer.close()
    return RunResult(cfg, metrics, traj, wall, Path(log_path) if log_path is not None else None)


# ---------------------------------------------------------------- --compare

def _field_path(cfg_cls: type, name: str) -> list[str]:
    """'follower_max_speed_mps' -> ['limits', 'follower_max_speed_mps']; a dotted path is taken as is."""
    if "." in name:
        return name.split(".")
    hints = typing.get_type_hints(cfg_cls)
    found = [[name]] if any(f.name == name for f in dataclasses.fields(cfg_cls)) else []
    for f in dataclasses.fields(cfg_cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp) and any(g.name == name for g in dataclasses.fields(tp)):
            found.append([f.name, name])
    if len(found) != 1:
        raise ConfigError("--compare", f"{'no' if not found else 'more than one'} scenario field called {name!r}"
                          + (f" ({', '.join('.'.join(p) for p in found)})" if found else ""))
    return found[0]


def parse_compare(spec: str) -> tuple[str, list[Any]]:
    """'FIELD=V1,V2' -> (FIELD, [V1, V2]) with YAML-typed values (read as config files are)."""
    from usvlink.config import parse_yaml

    if "=" not in spec:
        raise ConfigError("--compare", f"expected FIELD=V1,V2, got {spec!r}")
    name, values = spec.split("=", 1)
    try:
        vals = [parse_yaml(v) for v in values.split(",") if v.strip()]
    except ConfigError as e:
        raise ConfigError("--compare", e.problem) from None
    if not name.strip() or len(vals) < 1:
        raise ConfigError("--compare", f"expected FIELD=V1,V2, got {spec!r}")
    return name.strip(), vals


def with_override(data: dict, path: list[str], value: Any) -> dict:
    out = dict(data or {})
    node = out
    for key in path[:-1]:
        node[key] = dict(node.get(key) or {})
        node = node[key]
    node[path[-1]] = value
    return out


# ---------------------------------------------------------------- CLI

class _ProgressLine:
    """One line on stderr, rewritten in place."""

    def __init__(self, label: str, enabled: bool):
        self.label, self.enabled, self.last = label, enabled, 0.0

    def __call__(self, i: int, total: int, text: str) -> None:
        now = time.monotonic()
        if not self.enabled or now - self.last < 0.1:
            return
        self.last = now
        sys.stderr.write(f"\r{self.label}: iteration {i}/{total}, {text}\x1b[K")
        sys.stderr.flush()

    def show(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"\r{self.label}: {text}\x1b[K")
            sys.stderr.flush()

    def done(self, text: str) -> None:
        if self.enabled:
            sys.stderr.write(f"\r{self.label}: {text}\x1b[K\n")
            sys.stderr.flush()


def _run_one(cfg: ScenarioConfig, out: Path, label: str, quiet: bool, figures: bool) -> RunResult:
    from usvlink.report import write_figures, write_metrics

    bar = _ProgressLine(label, not quiet)
    result = run_scenario(cfg, progress=bar, log_path=out / LOG_NAME)
    write_metrics(result.metrics, out)
    if figures:
        write_figures(result.trajectory, out, result.metrics, progress=bar.show)
    bar.done(f"{result.metrics['iterations']} iterations in {result.wall_time_s:.1f} s"
             + (", figures drawn" if figures else ""))
    return result


def _summary(result: RunResult) -> str:
    from usvlink.report import summary_lines

    return "\n".join(summary_lines(result.metrics, result.trajectory))


def main(args: argparse.Namespace) -> int:
    # Load and validate everything before any work or heavy import (matplotlib).
    path = Path(args.config) if args.config else embedded_config_path(DEFAULT_CONFIG)
    data = read_yaml(path)
    try:
        cfg = load_dataclass(ScenarioConfig, data)
        variants: list[tuple[str, ScenarioConfig]] = []
        if args.compare:
            name, values = parse_compare(args.compare)
            fpath = _field_path(ScenarioConfig, name)
            for v in values:
                variants.append((f"{fpath[-1]}={v}", load_dataclass(ScenarioConfig, with_override(data, fpath, v))))
    except ConfigError as e:
        raise ConfigError(e.path, e.problem, source=str(path)) from None
    out = Path(args.out)
    figures = not args.no_figures
    if not variants:
        result = _run_one(cfg, out, "sim", args.quiet, figures)
        print(_summary(result))
        print(f"wrote {out}/metrics.json, {out}/{LOG_NAME}" + (", figures" if figures else ""), file=sys.stderr)
        return 0
    results = []
    for label, vcfg in variants:
        results.append((label, _run_one(vcfg, out / label, f"sim {label}", args.quiet, figures)))
    if figures:
        from usvlink.report import compare_figure

        compare_figure([(label, r.trajectory) for label, r in results], out / "compare_slot_errors.png")
    summary = {label: r.metrics for label, r in results}
    (out / "compare.json").write_text(json.dumps(summary, indent=2) + "\n")
    for label, r in results:
        print(f"{label}:\n  " + _summary(r).replace("\n", "\n  "))
    print(f"wrote {out}/compare.json" + (f", {out}/compare_slot_errors.png" if figures else ""), file=sys.stderr)
    return 0
