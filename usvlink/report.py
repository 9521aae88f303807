"""metrics.json and figures from a run (a Trajectory, or a run folder's run.jsonl).

Metrics are computed with numpy only; matplotlib (Agg) is imported by the figure
functions alone, so the fleet service and campaign workers never load it.

Figures, in the style of the paper:
- ``snapshots.png`` (Figures 9, 10): the formation at chosen iterations;
- ``trajectories.png``: every boat's whole path;
- ``speeds.png`` (Figure 11): each boat's speed over time;
- ``slot_errors.png`` (Figure 12): each follower's distance to its slot, and the
  leader's distance to the goal (ERRATA 16);
- ``compare_slot_errors.png`` (`usvlink sim --compare`, Figure 12): runs overlaid.
"""
from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from usvlink.config import ConfigError
from usvlink.hull import hull_corners, hull_hull_clearance, hull_obstacle_clearance, rect_rect_clearance
from usvlink.record import LOG_NAME, Trajectory, read_run_log

METRICS_NAME = "metrics.json"
PAPER_SNAPSHOTS = (0, 150, 280, 350, 450)   # Figure 10 (b-e); the last panel is the final state
NO_OBSTACLE_SNAPSHOTS = (0, 20, 40, 80, 120)  # Figure 9 (b-d) and a bit later
COLOURS = ("black", "tab:green", "tab:orange", "tab:purple", "tab:brown", "tab:cyan",
           "tab:olive", "tab:pink", "tab:blue", "tab:gray")


def _first(mask: np.ndarray, iterations: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(iterations[idx[0]]) if len(idx) else None


def _none_if_nan(x: float) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), 6)


def _same_obstacles(traj: Trajectory) -> bool:
    first = traj.obstacles[0]
    return all(o is first or (o.shape == first.shape and np.array_equal(o, first)) for o in traj.obstacles)


def obstacle_clearances(traj: Trajectory) -> np.ndarray:
    """(T, N) smallest hull-to-obstacle-edge gap of each boat at each step (+inf without obstacles)."""
    L, W = traj.header["boat"]["length_m"], traj.header["boat"]["width_m"]
    T, N = traj.headings.shape
    if _same_obstacles(traj):
        obs = traj.obstacles[0]
        if len(obs) == 0:
            return np.full((T, N), np.inf)
        c = hull_obstacle_clearance(traj.positions.reshape(-1, 2), traj.headings.reshape(-1), L, W,
                                    obs[:, :2], obs[:, 2])
        return c.min(axis=1).reshape(T, N)
    out = np.full((T, N), np.inf)
    for k, obs in enumerate(traj.obstacles):
        if len(obs):
            out[k] = hull_obstacle_clearance(traj.positions[k], traj.headings[k], L, W, obs[:, :2], obs[:, 2]).min(axis=1)
    return out


def boat_clearances(traj: Trajectory) -> np.ndarray:
    """(T,) smallest hull-to-hull gap over all pairs at each step (+inf for one boat)."""
    L, W = traj.header["boat"]["length_m"], traj.header["boat"]["width_m"]
    T, N = traj.headings.shape
    if N < 2:
        return np.full(T, np.inf)
    if T * N * N <= 2_000_000:
        p, h = traj.positions, traj.headings
        c = rect_rect_clearance(p[:, :, None, :], h[:, :, None], p[:, None, :, :], h[:, None, :], L, W)
        c[:, np.arange(N), np.arange(N)] = np.inf
        return np.nanmin(c.reshape(T, -1), axis=1)
    return np.array([np.nanmin(hull_hull_clearance(traj.positions[k], traj.headings[k], L, W)) for k in range(T)])


def slot_errors(traj: Trajectory) -> np.ndarray:
    """(T, N): each follower's distance to its slot; column 0 is the leader's distance to the goal (ERRATA 16)."""
    err = np.linalg.norm(traj.positions - traj.slots, axis=-1)
    err[:, 0] = np.linalg.norm(traj.positions[:, 0] - traj.goal, axis=-1)
    return err


def compute_metrics(traj: Trajectory, wall_time_s: float | None = None) -> dict:
    """The run's metrics; see :func:`_metrics`. Lost boats (NaN rows) are left out, quietly."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # all-NaN columns give null, by design
        return _metrics(traj, wall_time_s)


def _metrics(traj: Trajectory, wall_time_s: float | None) -> dict:
    """The run's metrics (keys as in issue 2). Per-boat lists are leader first; per-follower lists
    start with follower 1. ``all_in_slot_iteration`` is the iteration from which every follower
    stays in its slot to the end of the run (null if they are not all in slot at the end)."""
    it = traj.iterations
    moved = slice(1, None) if len(it) > 1 else slice(0, None)  # row 0 is the start, before any step
    in_slot = traj.in_slot[:, 1:].all(axis=1)
    bad = np.flatnonzero(~in_slot[moved])
    if not in_slot[-1] or len(it) < 2:
        all_in_slot = None
    else:
        all_in_slot = int(it[moved][bad[-1] + 1]) if len(bad) else int(it[moved][0])
    obs_c = obstacle_clearances(traj)
    boat_c = boat_clearances(traj)
    contact = (np.nanmin(obs_c, axis=1) <= 0) | (boat_c <= 0)
    err = slot_errors(traj)[moved, 1:]
    reasons = [r for r in traj.stall_reasons if r]
    if wall_time_s is None:
        wall_time_s = traj.end.get("wall_time_s")
    has_obstacles = any(len(o) for o in traj.obstacles)
    return {
        "planner": traj.header.get("planner"),
        "iterations": int(it[-1]),
        "leader_at_goal_iteration": _first(traj.leader_at_goal, it),
        "all_in_slot_iteration": all_in_slot,
        "reached_goal": bool(traj.leader_at_goal[-1]),
        "min_clearance_obstacle_m": ([_none_if_nan(v) for v in np.nanmin(obs_c, axis=0)] if has_obstacles
                                     else [None] * traj.n_boats),
        "min_clearance_boats_m": _none_if_nan(float(np.nanmin(boat_c))),
        "contacts": int(contact.sum()),
        "rms_slot_error_m": [_none_if_nan(v) for v in np.sqrt(np.nanmean(err ** 2, axis=0))],
        "max_slot_error_m": [_none_if_nan(v) for v in np.nanmax(err, axis=0)],
        "repelled_iterations": [int(v) for v in traj.repelled[moved, 1:].sum(axis=0)],
        "stalled": bool(traj.stalled.any()),
        "stall_reason": reasons[0] if reasons else None,
        "wall_time_s": None if wall_time_s is None else round(float(wall_time_s), 3),
    }


def write_metrics(metrics: dict, out: str | Path) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / METRICS_NAME
    path.write_text(json.dumps(metrics, indent=2) + "\n")
    return path


# ---------------------------------------------------------------- figures

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _influence_m(traj: Trajectory) -> float:
    h = traj.header
    if "influence_m" in h:
        return float(h["influence_m"])
    return float(((h.get("scenario") or {}).get("gains") or {}).get("influence_m", 1.0))


def snapshot_iterations(traj: Trajectory) -> list[int]:
    """Which iterations the snapshot figure shows: the paper's, up to the last one."""
    last = int(traj.iterations[-1])
    base = PAPER_SNAPSHOTS if any(len(o) for o in traj.obstacles) else NO_OBSTACLE_SNAPSHOTS
    its = [i for i in base if i < last]
    return its + [last]


def _grid(n: int) -> tuple[int, int]:
    cols = 3 if n > 4 else min(n, 2)
    return math.ceil(n / cols), cols


def _scene_limits(traj: Trajectory) -> tuple[float, float, float, float]:
    pts = [traj.positions.reshape(-1, 2), traj.slots.reshape(-1, 2), traj.goal[None, :]]
    for o in (traj.obstacles[0], traj.obstacles[-1]):
        if len(o):
            r = o[:, 2:3] + _influence_m(traj)
            pts += [o[:, :2] - r, o[:, :2] + r]
    allp = np.vstack(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0) - 2.0, allp.max(axis=0) + 2.0
    return lo[0], hi[0], lo[1], hi[1]


def draw_scene(ax, traj: Trajectory, k: int, *, trails: bool = True, numbers: bool = True) -> None:
    """One snapshot: obstacles with dashed limit rings, the goal, trails, slots, hulls."""
    from matplotlib.patches import Circle, Polygon

    L, W = traj.header["boat"]["length_m"], traj.header["boat"]["width_m"]
    rho0 = _influence_m(traj)
    for x, y, r, *_ in traj.obstacles[k]:
        ax.add_patch(Circle((x, y), r, color="tab:blue", alpha=0.85, zorder=1))
        ax.add_patch(Circle((x, y), r + rho0, fill=False, ls="--", lw=0.8, color="tab:blue", zorder=1))
    start = traj.positions[0, 0]
    ax.plot(*start, "s", color="0.45", ms=6, zorder=2, label="start")
    ax.plot(*traj.goal, "o", color="red", ms=8, zorder=2, label="goal")
    n = traj.n_boats
    for b in range(n):
        col = COLOURS[b % len(COLOURS)]
        if trails and k > 0:
            ax.plot(traj.positions[:k + 1, b, 0], traj.positions[:k + 1, b, 1], "-", lw=0.7, color=col, alpha=0.7)
        if b > 0 and numbers:  # slot: a numbered circle
            sx, sy = traj.slots[k, b]
            ax.add_patch(Circle((sx, sy), 0.9, fill=False, lw=0.9, color="black", zorder=5))
            ax.annotate(str(b), (sx, sy), xytext=(5, 5), textcoords="offset points", fontsize=7, zorder=5)
        if np.all(np.isfinite(traj.positions[k, b])):
            corners = hull_corners(traj.positions[k, b], traj.headings[k, b], L, W)
            bow = 0.5 * (corners[0] + corners[1])
            # hull rectangle with a pointed bow, so heading reads at a glance
            shape = np.vstack([corners[3], corners[0], bow + 0.25 * L * np.array(
                [math.cos(traj.headings[k, b]), math.sin(traj.headings[k, b])]), corners[1], corners[2]])
            ax.add_patch(Polygon(shape, closed=True, color=col, zorder=4))
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)


def snapshots_figure(traj: Trajectory, path: Path, iterations: Sequence[int] | None = None) -> Path:
    plt = _plt()
    its = list(iterations) if iterations is not None else snapshot_iterations(traj)
    index = {int(i): k for k, i in enumerate(traj.iterations)}
    its = [i for i in its if i in index]
    rows, cols = _grid(len(its))
    x0, x1, y0, y1 = _scene_limits(traj)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.2 * rows), squeeze=False)
    letters = "abcdefghijkl"
    zoom = not any(len(o) for o in traj.obstacles)   # Figure 9: close-ups of the formation
    for a, (ax, i) in enumerate(zip(axes.flat, its)):
        k = index[i]
        draw_scene(ax, traj, k)
        if zoom:
            pts = np.vstack([traj.positions[k], traj.slots[k]])
            pts = pts[np.isfinite(pts).all(axis=1)]
            centre, half = pts.mean(axis=0), max(np.ptp(pts, axis=0).max() / 2 + 3.0, 6.0)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
        else:
            ax.set_xlim(x0, x1)
            ax.set_ylim(y0, y1)
        ax.set_title(f"({letters[a]}) iteration {i}" + (" (final)" if i == its[-1] and a else ""), fontsize=10)
        ax.set_xlabel("x east (m)", fontsize=8)
        ax.set_ylabel("y north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(its):]:
        ax.axis("off")
    fig.suptitle(f"{traj.header.get('name') or 'run'}: planner {traj.header.get('planner')} "
                 "(numbered circles: slots; shapes: boats; dashed: limit distance)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trajectories_figure(traj: Trajectory, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    draw_scene(ax, traj, len(traj.iterations) - 1)
    x0, x1, y0, y1 = _scene_limits(traj)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    for b in range(traj.n_boats):
        ax.plot([], [], "-", color=COLOURS[b % len(COLOURS)], label="leader" if b == 0 else f"follower {b}")
    ax.legend(fontsize=8, loc="upper left")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(f"paths, {int(traj.iterations[-1])} iterations")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _per_boat_figure(series: list[tuple[str, np.ndarray, np.ndarray]], n: int, ylabel, title: str,
                     path: Path, leader_ylabel: str | None = None) -> Path:
    """One panel per boat; ``series`` = (label, t (T,), values (T, N)) overlaid in every panel."""
    plt = _plt()
    rows, cols = _grid(n)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 2.9 * rows), squeeze=False)
    letters = "abcdefghijklmnopqrstuvwxyz"
    for b, ax in enumerate(axes.flat):
        if b >= n:
            ax.axis("off")
            continue
        for s, (label, t, v) in enumerate(series):
            ax.plot(t, v[:, b], lw=0.9, label=label, color=("tab:blue", "tab:red", "tab:green", "tab:orange")[s % 4])
        name = "leader" if b == 0 else f"follower {b}"
        ax.set_title(f"({letters[b % 26]}) {name}", fontsize=10)
        ax.set_xlabel("iteration", fontsize=8)
        ax.set_ylabel(leader_ylabel if (b == 0 and leader_ylabel) else ylabel, fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(True, lw=0.3, alpha=0.5)
        if len(series) > 1:
            ax.legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def speeds_figure(traj: Trajectory, path: Path) -> Path:
    return _per_boat_figure([("speed", traj.iterations, traj.speeds)], traj.n_boats, "speed (m/s)",
                            "linear speed of each boat (Figure 11)", path)


def slot_errors_figure(traj: Trajectory, path: Path) -> Path:
    return _per_boat_figure([("error", traj.iterations, slot_errors(traj))], traj.n_boats, "distance to slot (m)",
                            "position errors (Figure 12); leader: distance to the goal (ERRATA 16)", path,
                            leader_ylabel="distance to goal (m)")


def compare_figure(runs: list[tuple[str, Trajectory]], path: str | Path) -> Path:
    """Figure 12: slot errors of several runs (e.g. v_m = 0.1 and 0.2 m/s) overlaid."""
    n = min(t.n_boats for _, t in runs)
    series = [(label, t.iterations, slot_errors(t)[:, :n]) for label, t in runs]
    return _per_boat_figure(series, n, "distance to slot (m)",
                            "position errors, compared (Figure 12); leader: distance to the goal (ERRATA 16)",
                            Path(path), leader_ylabel="distance to goal (m)")


def write_figures(traj: Trajectory, out: str | Path, metrics: dict | None = None) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    return [snapshots_figure(traj, out / "snapshots.png"),
            trajectories_figure(traj, out / "trajectories.png"),
            speeds_figure(traj, out / "speeds.png"),
            slot_errors_figure(traj, out / "slot_errors.png")]


def main(args: argparse.Namespace) -> int:
    """`usvlink report RUN_DIR`: metrics.json and figures from RUN_DIR/run.jsonl."""
    run_dir = Path(args.run_dir)
    log = run_dir / LOG_NAME
    if not log.is_file():
        raise ConfigError("run_dir", f"no {LOG_NAME} in {run_dir}")
    try:
        traj = read_run_log(log)
    except (ValueError, KeyError) as e:
        raise ConfigError("run_dir", f"unreadable run log {log}: {e}") from None
    metrics = compute_metrics(traj)
    write_metrics(metrics, run_dir)
    paths = write_figures(traj, run_dir, metrics)
    print(json.dumps(metrics, indent=2))
    print(f"wrote {run_dir / METRICS_NAME}, " + ", ".join(p.name for p in paths))
    return 0
