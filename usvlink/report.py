"""metrics.json and figures from a run (a Trajectory, or a run folder's run.jsonl).

Metrics are computed with numpy only; matplotlib (Agg) is imported by the figure
functions alone, so the fleet service and campaign workers never load it.

Figures (x axis: iterations for `usvlink sim` runs, as in the paper; vessel
seconds for fleet runs; boats named by their vessel ids where the log has them):
- ``snapshots.png``: the formation at chosen moments (the paper's Figures 9, 10);
- ``trajectories.png``: every boat's whole path;
- ``speeds.png``: each boat's speed over time (Figure 11);
- ``slot_errors.png``: each follower's distance to its slot, and the leader's
  distance to the goal (Figure 12, with ERRATA 16's reading for the leader);
- ``clearances.png``: each hull's gap to the nearest obstacle edge and to the
  nearest other hull over time, with the safe planner's margins;
- ``compare_slot_errors.png`` (`usvlink sim --compare`): runs' slot errors overlaid.
Titles say what a figure shows; which paper figure it matches is said here and in
docs/planner.md, not on the figure.
"""
from __future__ import annotations

import argparse
import json
import math
import warnings
from pathlib import Path
from typing import Callable, Sequence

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


def boat_clearances_by_boat(traj: Trajectory) -> np.ndarray:
    """(T, N) each boat's smallest hull-to-hull gap to any other boat at each step (+inf for one boat)."""
    L, W = traj.header["boat"]["length_m"], traj.header["boat"]["width_m"]
    T, N = traj.headings.shape
    if N < 2:
        return np.full((T, N), np.inf)
    if T * N * N <= 2_000_000:
        p, h = traj.positions, traj.headings
        c = rect_rect_clearance(p[:, :, None, :], h[:, :, None], p[:, None, :, :], h[:, None, :], L, W)
        c[:, np.arange(N), np.arange(N)] = np.inf
        return np.nanmin(c, axis=2)
    return np.array([np.nanmin(hull_hull_clearance(traj.positions[k], traj.headings[k], L, W), axis=1)
                     for k in range(T)])


def boat_clearances(traj: Trajectory) -> np.ndarray:
    """(T,) smallest hull-to-hull gap over all pairs at each step (+inf for one boat)."""
    return np.nanmin(boat_clearances_by_boat(traj), axis=1)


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


Progress = Callable[[str], None]


def _influence_m(traj: Trajectory) -> float | None:
    """The paper's limit distance rho_0, if the log says it (a fleet log does not)."""
    h = traj.header
    if "influence_m" in h:
        return float(h["influence_m"])
    gains = (h.get("scenario") or {}).get("gains")
    return float(gains["influence_m"]) if gains and "influence_m" in gains else None


def timed(traj: Trajectory) -> bool:
    """Whether the run is plotted against time (fleet runs) rather than iterations (`usvlink sim`)."""
    return traj.header.get("source") != "usvlink sim" and bool(np.isfinite(traj.t_s).all())


def time_axis(traj: Trajectory) -> tuple[np.ndarray, str]:
    """(x values per step, axis label): vessel seconds for fleet runs, iterations for sim runs."""
    if timed(traj):
        return traj.t_s, "time (s)"
    return traj.iterations, "iteration"


def moment(traj: Trajectory, k: int) -> str:
    """Step k as a reader wants it: 't = 32.5 s' or 'iteration 150'."""
    return f"t = {traj.t_s[k]:.1f} s" if timed(traj) else f"iteration {int(traj.iterations[k])}"


def boat_names(traj: Trajectory) -> list[str]:
    """Vessel ids where the log has them (fleet runs), else leader / follower N."""
    ids = traj.header.get("vessels")
    if ids and len(ids) == traj.n_boats:
        return [str(v) for v in ids]
    return ["leader"] + [f"follower {b}" for b in range(1, traj.n_boats)]


def _panel_name(traj: Trajectory, b: int) -> str:
    name = boat_names(traj)[b]
    return f"{name} (leader)" if b == 0 and name != "leader" else name


def margins(traj: Trajectory) -> list[tuple[str, float]]:
    """The safe planner's clearances to draw, (label, metres), from the log's settings; a fleet log
    without them gets SafetyConfig's defaults, said in the label. Empty for the paper planner."""
    h = traj.header
    if h.get("planner") != "safe":
        return []
    safety = h.get("safety") or (h.get("scenario") or {}).get("safety")
    note = ""
    if safety is None:
        from usvlink.config import SafetyConfig

        d = SafetyConfig()
        safety, note = {"margin_m": d.margin_m, "hard_margin_m": d.hard_margin_m}, "; default, not in the log"
    return [(f"margin {safety['margin_m']:g} m (kept by repulsion{note})", float(safety["margin_m"])),
            (f"hard margin {safety['hard_margin_m']:g} m (the filter's floor{note})",
             float(safety["hard_margin_m"]))]


def snapshot_indices(traj: Trajectory) -> list[int]:
    """Which steps the snapshot figure shows: for sim runs the paper's iterations, for fleet runs
    five moments evenly spread in time; the last step always."""
    last = len(traj.iterations) - 1
    if timed(traj):
        t0, t1 = traj.t_s[0], traj.t_s[-1]
        ks = [int(np.searchsorted(traj.t_s, t0 + f * (t1 - t0))) for f in (0.0, 0.2, 0.4, 0.6, 0.8)]
    else:
        base = PAPER_SNAPSHOTS if any(len(o) for o in traj.obstacles) else NO_OBSTACLE_SNAPSHOTS
        index = {int(i): k for k, i in enumerate(traj.iterations)}
        ks = [index[i] for i in base if i in index]
    return sorted({k for k in ks if k < last}) + [last]


def _grid(n: int) -> tuple[int, int]:
    cols = 3 if n > 4 else min(n, 2)
    return math.ceil(n / cols), cols


def _scene_limits(traj: Trajectory) -> tuple[float, float, float, float]:
    pts = [traj.positions.reshape(-1, 2), traj.slots.reshape(-1, 2), traj.goal[None, :]]
    ring = _influence_m(traj) or 0.0
    for o in (traj.obstacles[0], traj.obstacles[-1]):
        if len(o):
            r = o[:, 2:3] + ring
            pts += [o[:, :2] - r, o[:, :2] + r]
    allp = np.vstack(pts)
    allp = allp[np.isfinite(allp).all(axis=1)]
    lo, hi = allp.min(axis=0) - 2.0, allp.max(axis=0) + 2.0
    return lo[0], hi[0], lo[1], hi[1]


def _colour(b: int) -> str:
    return COLOURS[b % len(COLOURS)]


def draw_scene(ax, traj: Trajectory, k: int, *, trails: bool = True, numbers: bool = True) -> None:
    """One snapshot: obstacles (with dashed limit rings where the log gives rho_0), the goal,
    trails, slots (circles labelled with the follower), hulls with a pointed bow."""
    from matplotlib.patches import Circle, Polygon

    L, W = traj.header["boat"]["length_m"], traj.header["boat"]["width_m"]
    rho0 = _influence_m(traj)
    for x, y, r, *_ in traj.obstacles[k]:
        ax.add_patch(Circle((x, y), r, color="tab:blue", alpha=0.85, zorder=1))
        if rho0:
            ax.add_patch(Circle((x, y), r + rho0, fill=False, ls="--", lw=0.8, color="tab:blue", zorder=1))
    start = traj.positions[0, 0]
    ax.plot(*start, "s", color="0.45", ms=6, zorder=2)
    ax.plot(*traj.goal, "o", color="red", ms=8, zorder=2)
    names = boat_names(traj)
    short = names if traj.header.get("vessels") else [str(b) for b in range(traj.n_boats)]
    for b in range(traj.n_boats):
        col = _colour(b)
        if trails and k > 0:
            ax.plot(traj.positions[:k + 1, b, 0], traj.positions[:k + 1, b, 1], "-", lw=0.7, color=col, alpha=0.7)
        if b > 0 and numbers and np.all(np.isfinite(traj.slots[k, b])):  # slot: a labelled circle
            sx, sy = traj.slots[k, b]
            ax.add_patch(Circle((sx, sy), 0.9, fill=False, lw=0.9, color="black", zorder=5))
            ax.annotate(short[b], (sx, sy), xytext=(5, 5), textcoords="offset points", fontsize=7, zorder=5)
        if np.all(np.isfinite(traj.positions[k, b])):
            corners = hull_corners(traj.positions[k, b], traj.headings[k, b], L, W)
            bow = 0.5 * (corners[0] + corners[1])
            # hull rectangle with a pointed bow, so heading reads at a glance
            shape = np.vstack([corners[3], corners[0], bow + 0.25 * L * np.array(
                [math.cos(traj.headings[k, b]), math.sin(traj.headings[k, b])]), corners[1], corners[2]])
            ax.add_patch(Polygon(shape, closed=True, color=col, zorder=4))
    ax.set_aspect("equal")
    ax.grid(True, lw=0.3, alpha=0.5)


def scene_legend_handles(traj: Trajectory) -> list:
    """Legend entries for :func:`draw_scene`: each boat by name, then the scene's symbols."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles = [Line2D([], [], color=_colour(b), lw=4, label=_panel_name(traj, b)) for b in range(traj.n_boats)]
    handles += [Line2D([], [], ls="", marker="s", color="0.45", label="leader's start"),
                Line2D([], [], ls="", marker="o", color="red", ms=8, label="goal"),
                Line2D([], [], ls="", marker="o", mfc="none", mec="black", ms=9, label="slot (labelled by follower)")]
    if any(len(o) for o in traj.obstacles):
        handles.append(Patch(color="tab:blue", alpha=0.85, label="obstacle"))
        rho0 = _influence_m(traj)
        if rho0:
            handles.append(Line2D([], [], ls="--", lw=0.8, color="tab:blue", label=f"limit distance {rho0:g} m"))
    return handles


def _run_title(traj: Trajectory) -> str:
    h = traj.header
    name = h.get("name") or (f"fleet {h['fleet']}" if h.get("fleet") else "run")
    return f"{name}: planner {h.get('planner')}"


def snapshots_figure(traj: Trajectory, path: Path, iterations: Sequence[int] | None = None) -> Path:
    plt = _plt()
    if iterations is None:
        ks = snapshot_indices(traj)
    else:
        index = {int(i): k for k, i in enumerate(traj.iterations)}
        ks = [index[int(i)] for i in iterations if int(i) in index]
    rows, cols = _grid(len(ks))
    x0, x1, y0, y1 = _scene_limits(traj)
    handles = scene_legend_handles(traj)
    legend_rows = math.ceil(len(handles) / 6)
    fig, axes = plt.subplots(rows, cols, figsize=(4.6 * cols, 4.2 * rows + 0.3 * legend_rows), squeeze=False)
    letters = "abcdefghijkl"
    zoom = not any(len(o) for o in traj.obstacles)   # no obstacles: close-ups of the formation
    for a, (ax, k) in enumerate(zip(axes.flat, ks)):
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
        ax.set_title(f"({letters[a]}) {moment(traj, k)}" + (" (final)" if k == ks[-1] and a else ""), fontsize=10)
        ax.set_xlabel("x east (m)", fontsize=8)
        ax.set_ylabel("y north (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(ks):]:
        ax.axis("off")
    fig.suptitle(f"{_run_title(traj)}: the formation at {len(ks)} moments", fontsize=10)
    fig.legend(handles=handles, loc="lower center", ncol=min(6, len(handles)), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.045 * legend_rows / rows, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trajectories_figure(traj: Trajectory, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 6.5))
    k = len(traj.iterations) - 1
    draw_scene(ax, traj, k)
    x0, x1, y0, y1 = _scene_limits(traj)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.legend(handles=scene_legend_handles(traj), fontsize=7, loc="upper left")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    span = f"{traj.t_s[-1] - traj.t_s[0]:.0f} s" if timed(traj) else f"{int(traj.iterations[-1])} iterations"
    ax.set_title(f"{_run_title(traj)}: paths over {span}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _per_boat_figure(traj: Trajectory, series: list[tuple[str, np.ndarray, np.ndarray]], n: int, ylabel,
                     title: str, path: Path, leader_ylabel: str | None = None, xlabel: str | None = None) -> Path:
    """One panel per boat; ``series`` = (label, x (T,), values (T, N)) overlaid in every panel."""
    plt = _plt()
    rows, cols = _grid(n)
    fig, axes = plt.subplots(rows, cols, figsize=(4.4 * cols, 2.9 * rows), squeeze=False)
    letters = "abcdefghijklmnopqrstuvwxyz"
    xlabel = xlabel or time_axis(traj)[1]
    for b, ax in enumerate(axes.flat):
        if b >= n:
            ax.axis("off")
            continue
        for s, (label, x, v) in enumerate(series):
            ax.plot(x, v[:, b], lw=0.9, label=label, color=("tab:blue", "tab:red", "tab:green", "tab:orange")[s % 4])
        ax.set_title(f"({letters[b % 26]}) {_panel_name(traj, b)}", fontsize=10)
        ax.set_xlabel(xlabel, fontsize=8)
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
    x, _ = time_axis(traj)
    return _per_boat_figure(traj, [("speed", x, traj.speeds)], traj.n_boats, "speed (m/s)",
                            f"{_run_title(traj)}: speed of each boat", path)


def slot_errors_figure(traj: Trajectory, path: Path) -> Path:
    x, _ = time_axis(traj)
    return _per_boat_figure(traj, [("error", x, slot_errors(traj))], traj.n_boats, "distance to slot (m)",
                            f"{_run_title(traj)}: each follower's distance to its slot; the leader's to the goal",
                            path, leader_ylabel="distance to goal (m)")


def compare_figure(runs: list[tuple[str, Trajectory]], path: str | Path) -> Path:
    """Slot errors of several runs (e.g. v_m = 0.1 and 0.2 m/s) overlaid."""
    n = min(t.n_boats for _, t in runs)
    first = runs[0][1]
    series = [(label, time_axis(t)[0], slot_errors(t)[:, :n]) for label, t in runs]
    return _per_boat_figure(first, series, n, "distance to slot (m)",
                            "each follower's distance to its slot, compared; the leader's to the goal",
                            Path(path), leader_ylabel="distance to goal (m)")


def clearances_figure(traj: Trajectory, path: Path) -> Path:
    """Each hull's gap to the nearest obstacle edge (top) and to the nearest other hull (bottom) over
    time, one line per boat, with contact (0) and the safe planner's margins drawn. The y axis is
    linear to 1 m and logarithmic beyond, so that the margins and a 20 m gap both show."""
    plt = _plt()
    x, xlabel = time_axis(traj)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # lost boats: NaN rows
        panels = [(what, np.where(np.isfinite(c), c, np.nan)) for what, c in (
            ("hull to the nearest obstacle edge", obstacle_clearances(traj)),
            ("hull to the nearest other hull", boat_clearances_by_boat(traj)))]
    panels = [(what, c) for what, c in panels if not np.isnan(c).all()]   # no obstacles, or one boat
    lines = margins(traj)
    fig, axes = plt.subplots(max(1, len(panels)), 1, figsize=(10.5, 1.0 + 3.0 * max(1, len(panels))),
                             sharex=True, squeeze=False)
    axes = axes[:, 0]
    if not panels:
        axes[0].text(0.5, 0.5, "no obstacles and one boat: nothing to clear", ha="center", va="center",
                     transform=axes[0].transAxes)
    names = boat_names(traj)
    for ax, (what, finite) in zip(axes, panels):
        for b in range(traj.n_boats):
            ax.plot(x, finite[:, b], lw=0.9, color=_colour(b), label=_panel_name(traj, b))
        ax.axhline(0.0, color="red", lw=1.0, label="contact (0 m)")
        for (label, m), ls in zip(lines, (":", "--")):
            ax.axhline(m, color="0.3", lw=0.9, ls=ls, label=label)
        k, b = np.unravel_index(np.nanargmin(finite), finite.shape)
        low = finite[k, b]
        ax.plot(x[k], low, "v", color="red", ms=6)
        ax.set_title(f"{what}: closest {low:.2f} m, {names[b]} at {moment(traj, k)}", fontsize=10)
        ax.set_yscale("symlog", linthresh=1.0, linscale=1.5)
        y0, y1 = min(-0.1, low - 0.1), max(2.0, float(np.nanmax(finite)) * 1.2)
        ax.set_ylim(y0, y1)
        ticks = [t for t in (-5, -2, -1, -0.5, 0, 0.25, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500) if y0 <= t <= y1]
        ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
        ax.minorticks_off()
        ax.set_ylabel("clearance (m)", fontsize=8)
        ax.grid(True, lw=0.3, alpha=0.5)
        ax.tick_params(labelsize=7)
        if ax is axes[0]:
            ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    axes[-1].set_xlabel(xlabel, fontsize=8)
    fig.suptitle(f"{_run_title(traj)}: clearances of the hull rectangles", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


FIGURES = (("snapshots.png", snapshots_figure), ("trajectories.png", trajectories_figure),
           ("speeds.png", speeds_figure), ("slot_errors.png", slot_errors_figure),
           ("clearances.png", clearances_figure))


def write_figures(traj: Trajectory, out: str | Path, metrics: dict | None = None,
                  progress: Progress | None = None) -> list[Path]:
    """Every figure of :data:`FIGURES` into ``out``; ``progress`` is told each file before it is drawn."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for i, (name, figure) in enumerate(FIGURES, start=1):
        if progress is not None:
            progress(f"plotting {name} ({i}/{len(FIGURES)})")
        paths.append(figure(traj, out / name))
    return paths


def progress_printer(label: str) -> Progress:
    """A Progress that writes ``label: text`` to stderr, in place on a terminal, a line each otherwise."""
    import sys

    def show(text: str) -> None:
        if sys.stderr.isatty():
            sys.stderr.write(f"\r{label}: {text}\x1b[K")
        else:
            sys.stderr.write(f"{label}: {text}\n")
        sys.stderr.flush()

    return show


def summary_lines(metrics: dict, traj: Trajectory) -> list[str]:
    """A run in a few lines for the terminal (metrics.json holds the rest)."""
    index = {int(i): k for k, i in enumerate(traj.iterations)}

    def when(i: int | None) -> str:
        return moment(traj, index[i]) if i in index else f"iteration {i}"

    names = boat_names(traj)
    span = f"{traj.t_s[-1] - traj.t_s[0]:.1f} s" if timed(traj) else f"{metrics['iterations']} iterations"
    goal = (f"the leader reached the goal at {when(metrics['leader_at_goal_iteration'])}"
            if metrics["leader_at_goal_iteration"] is not None else "the leader did not reach the goal")
    slot = (f"every follower in its slot from {when(metrics['all_in_slot_iteration'])}"
            if metrics["all_in_slot_iteration"] is not None else "the followers not all in their slots at the end")
    lines = [f"planner {metrics['planner']}, {traj.n_boats} boats over {span}: {goal}; {slot}"]
    obs = [(v, names[b]) for b, v in enumerate(metrics["min_clearance_obstacle_m"]) if v is not None]
    closest = [f"hull to obstacle {min(obs)[0]:.2f} m ({min(obs)[1]})"] if obs else []
    if metrics["min_clearance_boats_m"] is not None:
        closest.append(f"hull to hull {metrics['min_clearance_boats_m']:.2f} m")
    lines.append(f"contacts {metrics['contacts']}" + (f"; closest {', '.join(closest)}" if closest else ""))
    if metrics["stalled"]:
        lines.append(f"stalled: {metrics['stall_reason']}")
    return lines


def main(args: argparse.Namespace) -> int:
    """`usvlink report RUN_DIR`: metrics.json and figures from RUN_DIR/run.jsonl; a summary on stdout."""
    import sys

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
    show = progress_printer("usvlink report") if not getattr(args, "quiet", False) else None
    paths = write_figures(traj, run_dir, metrics, progress=show)
    if show is not None and sys.stderr.isatty():
        sys.stderr.write("\r\x1b[K")
    print("\n".join(summary_lines(metrics, traj)))
    print(f"usvlink report: wrote {run_dir / METRICS_NAME}, " + ", ".join(p.name for p in paths), file=sys.stderr)
    return 0
