"""`usvlink campaign`: run planners on seeded random scenarios, in parallel, and compare them.

Each (seed, planner) run generates the seed's scenario (usvlink.scenarios) and
runs it with ``usvlink.simulate.run_scenario``, so the campaign and `usvlink
sim` compute metrics in one place. A scenario whose formation does not fit its
hulls (usvlink.config.formation_fit, the rule `usvlink sim` applies to a file)
is refused at load: counted and reported, not run. Contacts are counted per run
in steps, hull-obstacle and hull-hull separately. Output in ``--out``:

- ``<planner>/campaign.json``: the aggregate and every run;
- ``<planner>/worst/seed-<N>/``: figures and metrics of the worst runs (re-run
  in this process, deterministic);
- ``<planner>/by_layout.png``: completion and median times per layout kind and
  tightness (the second table);
- ``summary.json`` and the tables printed on stdout.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
import time
from collections import Counter
from pathlib import Path
from statistics import median

from usvlink.config import ConfigError, SafetyConfig, formation_fit, load_dataclass, parse_yaml
from usvlink.scenarios import (CLASSIC, LAYOUTS, SMALL, TIGHTNESS, TIGHTNESS_BOUNDS_M, GeneratorOptions, generate,
                               generate_layout)

SIZES = {"full": GeneratorOptions(), "small": SMALL, "classic": CLASSIC}
WORST_RUNS = 3


def safety_config(overrides: dict | None) -> SafetyConfig:
    """SafetyConfig with ``overrides`` (field -> value), validated like a config file (errors name the field)."""
    return load_dataclass(SafetyConfig, dict(overrides or {}), "safety")


def parse_safety(spec: str | None) -> dict:
    """'--safety margin_m=0.2,safety_filter=false' -> {'margin_m': 0.2, 'safety_filter': False}, checked."""
    out: dict = {}
    for item in (spec or "").split(","):
        if not item.strip():
            continue
        if "=" not in item:
            raise ConfigError("--safety", f"expected FIELD=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k.strip()] = parse_yaml(v)
        except ConfigError as e:
            raise ConfigError("--safety", f"{k.strip()}: {e.problem}") from None
    safety_config(out)
    return out


def _options(size: str | GeneratorOptions) -> GeneratorOptions:
    return SIZES[size] if isinstance(size, str) else size


def run_one(task: tuple) -> dict:
    """One seed with one planner -> a summary row (plain data, cheap to send between processes).
    ``size``: a name in SIZES or GeneratorOptions. A scenario whose formation does not fit is not run:
    its row has ``refused`` (the reason, naming the two slots) instead of the run's figures."""
    from usvlink.report import boat_clearances, obstacle_clearances
    from usvlink.simulate import run_scenario

    seed, planner, size = task[:3]
    safety = safety_config(task[3] if len(task) > 3 else None)
    made = generate_layout(seed, _options(size), safety=safety, planner=planner)
    cfg, layout = made.config, made.layout
    tags = {"layout": layout.kind, "tightness": layout.tightness, "slot_gap_m": layout.slot_gap_m}
    error, warning = formation_fit(cfg.formation, cfg.n_boats(), cfg.boat, cfg.safety, cfg.readings.slot_bearing)
    if error:
        return {"seed": seed, "planner": planner, "scenario": cfg.name, "boats": cfg.n_boats(),
                "obstacles": len(cfg.obstacles), **tags, "refused": f"formation: {error}"}
    result = run_scenario(cfg)
    m = result.metrics
    traj = result.trajectory
    obs_c = obstacle_clearances(traj).min(axis=1)
    boat_c = boat_clearances(traj)
    dt = cfg.dt_s
    complete = m["reached_goal"] and m["all_in_slot_iteration"] is not None
    rms = [v for v in m["rms_slot_error_m"] if v is not None]
    return {
        "seed": seed,
        "planner": planner,
        "scenario": cfg.name,
        "boats": traj.n_boats,
        "obstacles": len(cfg.obstacles),
        **tags,
        "iterations": m["iterations"],
        "complete": bool(complete),
        "leader_at_goal_s": None if m["leader_at_goal_iteration"] is None else m["leader_at_goal_iteration"] * dt,
        "all_in_slot_s": None if m["all_in_slot_iteration"] is None else m["all_in_slot_iteration"] * dt,
        "complete_s": m["iterations"] * dt if complete else None,     # the leader at the goal, every follower settled
        "contacts_obstacle": int((obs_c[1:] <= 0).sum()),
        "contacts_boat": int((boat_c[1:] <= 0).sum()),
        "min_clearance_obstacle_m": _finite(float(obs_c.min())),
        "min_clearance_boats_m": _finite(float(boat_c.min())),
        "stalled": bool(m["stalled"]),
        "stall_reason": m["stall_reason"],
        "timed_out": bool(not complete and not m["stalled"]),
        "rms_slot_error_m": (sum(rms) / len(rms)) if rms else None,
        "wall_time_s": m["wall_time_s"],
        "formation_warning": warning,
    }


def _finite(x: float) -> float | None:
    return round(x, 4) if math.isfinite(x) else None


def reason_kind(reason: str | None) -> str:
    """A stall reason without its numbers and boat index, to group them."""
    if not reason:
        return ""
    r = re.sub(r"follower \d+", "follower", reason)
    return re.sub(r"\d+(\.\d+)?", "N", r)


def aggregate(rows: list[dict]) -> dict:
    """The figures over the runs; refused scenarios (formation does not fit) only counted."""
    refused = [r for r in rows if r.get("refused")]
    rows = [r for r in rows if not r.get("refused")]
    n = len(rows)
    done = [r for r in rows if r["complete"]]
    times = [r["all_in_slot_s"] for r in done]
    goal_times = [r["leader_at_goal_s"] for r in done]
    rms = [r["rms_slot_error_m"] for r in rows if r["rms_slot_error_m"] is not None]
    return {
        "runs": n,
        "complete": len(done),
        "completion_rate": len(done) / n if n else None,
        "runs_with_obstacle_contact": sum(1 for r in rows if r["contacts_obstacle"]),
        "runs_with_boat_contact": sum(1 for r in rows if r["contacts_boat"]),
        "contact_steps_obstacle": sum(r["contacts_obstacle"] for r in rows),
        "contact_steps_boat": sum(r["contacts_boat"] for r in rows),
        "stalled": sum(1 for r in rows if r["stalled"]),
        "stall_reasons": dict(Counter(reason_kind(r["stall_reason"]) for r in rows if r["stalled"]).most_common()),
        "timed_out": sum(1 for r in rows if r["timed_out"]),
        "median_time_to_goal_s": median(goal_times) if goal_times else None,
        "median_time_all_in_slot_s": median(times) if times else None,
        "median_rms_slot_error_m": median(rms) if rms else None,
        "min_clearance_obstacle_m": min((r["min_clearance_obstacle_m"] for r in rows
                                         if r["min_clearance_obstacle_m"] is not None), default=None),
        "min_clearance_boats_m": min((r["min_clearance_boats_m"] for r in rows
                                      if r["min_clearance_boats_m"] is not None), default=None),
        "refused": len(refused),
        "refused_seeds": [r["seed"] for r in refused],
        "by_layout": by_layout(rows + refused),
    }


def by_layout(rows: list[dict]) -> list[dict]:
    """Completion and times per (layout kind, tightness), in LAYOUTS and TIGHTNESS order: runs, complete,
    their rate, stalled, timed out, median times to goal and to completion (every follower settled) of the
    complete ones, refused."""
    out = []
    for kind in LAYOUTS:
        for tight in TIGHTNESS:
            group = [r for r in rows if r.get("layout") == kind and r.get("tightness") == tight]
            if not group:
                continue
            ran = [r for r in group if not r.get("refused")]
            done = [r for r in ran if r["complete"]]
            out.append({
                "layout": kind, "tightness": tight, "runs": len(ran), "complete": len(done),
                "completion_rate": len(done) / len(ran) if ran else None,
                "stalled": sum(1 for r in ran if r["stalled"]), "timed_out": sum(1 for r in ran if r["timed_out"]),
                "median_time_to_goal_s": median([r["leader_at_goal_s"] for r in done]) if done else None,
                "median_time_complete_s": median([r["complete_s"] for r in done]) if done else None,
                "slot_gap_m": [min(r["slot_gap_m"] for r in group), max(r["slot_gap_m"] for r in group)],
                "refused": len(group) - len(ran),
                "failed_seeds": [r["seed"] for r in ran if not r["complete"]],
            })
    return out


def layout_table(aggs: dict[str, dict]) -> str:
    """The second table: per planner, layout kind and tightness (the hull gap at the slots)."""
    head = ("planner", "layout", "tightness", "slot gap (m)", "runs", "complete", "stalled", "timed out",
            "median t goal (s)", "median t complete (s)", "refused", "failed seeds")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, a in aggs.items():
        for g in a.get("by_layout", []):
            seeds = g["failed_seeds"]
            lines.append("| " + " | ".join([
                name, g["layout"], g["tightness"], f"{g['slot_gap_m'][0]:.2f}-{g['slot_gap_m'][1]:.2f}",
                str(g["runs"]),
                f"{g['complete']} ({100 * g['completion_rate']:.1f} %)" if g["runs"] else "-",
                str(g["stalled"]), str(g["timed_out"]), _fmt(g["median_time_to_goal_s"]),
                _fmt(g["median_time_complete_s"]), str(g["refused"]),
                ", ".join(map(str, seeds[:8])) + (", ..." if len(seeds) > 8 else "") or "-"]) + " |")
    return "\n".join(lines)


def layout_figure(agg: dict, planner: str, path: Path) -> Path:
    """Completion (bars, with complete/runs) and median time to completion (dots) per layout kind and
    tightness."""
    from usvlink.report import _plt

    plt = _plt()
    groups = [g for g in agg.get("by_layout", []) if g["runs"]]
    fig, ax = plt.subplots(figsize=(max(6.0, 1.0 * len(groups) + 2.0), 4.5))
    x = list(range(len(groups)))
    colours = {t: c for t, c in zip(TIGHTNESS, ("#999999", "#d62728", "#ff7f0e", "#2ca02c"))}
    rates = [100.0 * g["completion_rate"] for g in groups]
    ax.bar(x, rates, color=[colours[g["tightness"]] for g in groups])
    for xi, g, r in zip(x, groups, rates):
        ax.text(xi, r + 1.0, f"{g['complete']}/{g['runs']}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(x)
    ax.set_xticklabels([f"{g['layout']}\n{g['tightness']}" for g in groups], fontsize=7)
    ax.set_ylim(0, 112)
    ax.set_ylabel("complete (%)")
    t_ax = ax.twinx()
    t_ax.plot(x, [g["median_time_complete_s"] if g["median_time_complete_s"] is not None else float("nan")
                  for g in groups], "ko", ms=4)
    t_ax.set_ylabel("median time to completion (s), dots")
    t_ax.set_ylim(bottom=0)
    ax.set_title(f"campaign, planner {planner}: completion by layout kind and tightness "
                 f"(hull gap at the slots: tight < {TIGHTNESS_BOUNDS_M[0]:g} m, close < {TIGHTNESS_BOUNDS_M[1]:g} m)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def paired(rows_a: list[dict], rows_b: list[dict]) -> dict:
    """Median time to goal of two planners on the runs both complete, and their ratio (b / a)."""
    a = {r["seed"]: r for r in rows_a if r.get("complete")}
    b = {r["seed"]: r for r in rows_b if r.get("complete")}
    both = sorted(set(a) & set(b))
    if not both:
        return {"runs_both_complete": 0}
    ta = median(a[s]["leader_at_goal_s"] for s in both)
    tb = median(b[s]["leader_at_goal_s"] for s in both)
    sa = median(a[s]["all_in_slot_s"] for s in both)
    sb = median(b[s]["all_in_slot_s"] for s in both)
    return {"runs_both_complete": len(both), "median_time_to_goal_s": [ta, tb], "ratio_time_to_goal": tb / ta,
            "median_time_all_in_slot_s": [sa, sb], "ratio_time_all_in_slot": sb / sa}


def worst(rows: list[dict], k: int = WORST_RUNS) -> list[dict]:
    """The worst runs: most contact steps, then not complete, then slowest (refused scenarios did not run)."""
    def badness(r):
        return (r["contacts_obstacle"] + r["contacts_boat"], not r["complete"], r["iterations"])
    return sorted((r for r in rows if not r.get("refused")), key=badness, reverse=True)[:k]


def _fmt(x, spec: str = ".1f") -> str:
    return "-" if x is None else format(x, spec)


def table(aggs: dict[str, dict], pair: dict | None) -> str:
    head = ("planner", "runs", "complete", "contact runs obst/boat", "contact steps obst/boat", "stalled",
            "timed out", "median t goal (s)", "median t all in slot (s)", "median RMS slot err (m)",
            "refused (formation does not fit)")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, a in aggs.items():
        lines.append("| " + " | ".join([
            name, str(a["runs"]), f"{a['complete']} ({100 * (a['completion_rate'] or 0):.1f} %)",
            f"{a['runs_with_obstacle_contact']} / {a['runs_with_boat_contact']}",
            f"{a['contact_steps_obstacle']} / {a['contact_steps_boat']}",
            str(a["stalled"]), str(a["timed_out"]), _fmt(a["median_time_to_goal_s"]),
            _fmt(a["median_time_all_in_slot_s"]), _fmt(a["median_rms_slot_error_m"], ".3f"),
            str(a.get("refused", 0))]) + " |")
    out = "\n".join(lines)
    for name, a in aggs.items():
        for reason, count in a["stall_reasons"].items():
            out += f"\n- {name} stalled {count}x: {reason}"
        if a.get("refused"):
            seeds = a["refused_seeds"]
            out += (f"\n- {name}: {a['refused']} scenarios refused, their formation does not fit (seeds "
                    f"{', '.join(map(str, seeds[:20]))}{', ...' if len(seeds) > 20 else ''}; reasons in campaign.json)")
    if pair and pair.get("runs_both_complete"):
        out += (f"\n- on the {pair['runs_both_complete']} seeds both complete: median time to goal "
                f"{pair['median_time_to_goal_s'][0]:.0f} s vs {pair['median_time_to_goal_s'][1]:.0f} s "
                f"(ratio {pair['ratio_time_to_goal']:.3f}); all in slot {pair['median_time_all_in_slot_s'][0]:.0f} s "
                f"vs {pair['median_time_all_in_slot_s'][1]:.0f} s (ratio {pair['ratio_time_all_in_slot']:.3f})")
    return out


class _Bar:
    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled, self.done, self.t0, self.last = total, enabled, 0, time.monotonic(), 0.0

    def tick(self, row: dict) -> None:
        self.done += 1
        now = time.monotonic()
        if not self.enabled or (now - self.last < 0.2 and self.done < self.total):
            return
        self.last = now
        width = 30
        fill = int(width * self.done / self.total)
        el = now - self.t0
        eta = el / self.done * (self.total - self.done)
        sys.stderr.write(f"\rcampaign [{'#' * fill}{'.' * (width - fill)}] {self.done}/{self.total} "
                         f"{el:.0f} s, eta {eta:.0f} s (last: seed {row['seed']} {row['planner']})\x1b[K")
        if self.done == self.total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def run_campaign(seeds: list[int], planners: list[str], size: str | GeneratorOptions = "full", jobs: int = 0,
                 progress: bool = False, safety: dict | None = None) -> dict[str, list[dict]]:
    """Every (seed, planner) run, in parallel on ``jobs`` processes (0: all cores)."""
    import multiprocessing as mp

    tasks = [(s, p, size, safety or {}) for s in seeds for p in planners]
    jobs = jobs or os.cpu_count() or 1
    bar = _Bar(len(tasks), progress)
    rows: list[dict] = []
    if jobs == 1:
        for t in tasks:
            rows.append(run_one(t))
            bar.tick(rows[-1])
    else:
        ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
        with ctx.Pool(jobs, initializer=_worker_ignores_ctrl_c) as pool:
            for row in pool.imap_unordered(run_one, tasks, chunksize=1):
                rows.append(row)
                bar.tick(row)
    out = {p: sorted((r for r in rows if r["planner"] == p), key=lambda r: r["seed"]) for p in planners}
    return out


def _worker_ignores_ctrl_c() -> None:
    """A terminal's Ctrl-C reaches the workers too: they leave it to the campaign, which ends the pool
    (each worker would otherwise print its own KeyboardInterrupt traceback)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def write_worst_figures(rows: list[dict], size: str, out: Path, safety: dict | None = None,
                        progress: bool = False) -> list[Path]:
    """The worst runs again, with their run logs, metrics and figures; ``progress`` says each on stderr."""
    from usvlink.report import progress_printer, write_figures, write_metrics
    from usvlink.simulate import run_scenario

    paths = []
    runs = worst(rows)
    for n, r in enumerate(runs, start=1):
        d = out / f"seed-{r['seed']}"
        show = progress_printer(f"campaign: worst {r['planner']} runs, seed {r['seed']} ({n}/{len(runs)})") \
            if progress else None
        if show is not None:
            show("running again")
        cfg = generate(r["seed"], _options(size), safety=safety_config(safety), planner=r["planner"])
        res = run_scenario(cfg, log_path=d / "run.jsonl")
        write_metrics(res.metrics, d)
        write_figures(res.trajectory, d, res.metrics, progress=show)
        paths.append(d)
    if progress and sys.stderr.isatty():
        sys.stderr.write("\n")
    return paths


def main(args: argparse.Namespace) -> int:
    from usvlink.planner import PLANNERS

    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    for p in planners:
        if p not in PLANNERS:
            raise ConfigError("--planners", f"unknown planner {p!r} (known: {', '.join(PLANNERS)})")
    if not planners:
        raise ConfigError("--planners", "give at least one planner")
    if args.seeds < 1:
        raise ConfigError("--seeds", "must be >= 1")
    if args.jobs < 0:
        raise ConfigError("--jobs", "must be >= 0")
    size = getattr(args, "size", "full")
    safety = parse_safety(getattr(args, "safety", None))
    out = Path(args.out)
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    t0 = time.monotonic()
    results = run_campaign(seeds, planners, size, args.jobs, progress=not args.quiet, safety=safety)
    aggs = {}
    for p, rows in results.items():
        aggs[p] = aggregate(rows)
    first = next(iter(results.values()))
    if all(r.get("refused") for r in first):     # the same scenarios for every planner
        raise ConfigError("--safety" if safety else "--size",
                          f"every scenario is refused, none runs: {first[0]['refused']} (seed {first[0]['seed']})")
    tight = sorted({r["seed"] for rows in results.values() for r in rows if r.get("formation_warning")})
    if tight:
        print(f"usvlink campaign: warning: the formations of {len(tight)} scenarios fit only without the soft "
              f"margin (seeds {', '.join(map(str, tight[:20]))}{', ...' if len(tight) > 20 else ''})", file=sys.stderr)
    for p, rows in results.items():
        d = out / p
        d.mkdir(parents=True, exist_ok=True)
        (d / "campaign.json").write_text(json.dumps({"planner": p, "size": size, "seeds": [seeds[0], seeds[-1]],
                                                     "safety": safety,
                                                     **aggs[p], "runs_detail": rows}, indent=1) + "\n")
    pair = paired(results["paper"], results["safe"]) if {"paper", "safe"} <= set(results) else None
    wall = time.monotonic() - t0
    (out / "summary.json").write_text(json.dumps({"size": size, "seeds": [seeds[0], seeds[-1]], "safety": safety,
                                                  "planners": aggs,
                                                  "paper_vs_safe": pair, "wall_time_s": round(wall, 1)},
                                                 indent=1) + "\n")
    print(table(aggs, pair))
    print()
    print(layout_table(aggs))
    if not getattr(args, "no_figures", False):
        for p, rows in results.items():
            layout_figure(aggs[p], p, out / p / "by_layout.png")
            write_worst_figures(rows, size, out / p / "worst", safety, progress=not args.quiet)
    print(f"wrote {out}/summary.json and <planner>/campaign.json ({wall:.0f} s)")
    return 0
