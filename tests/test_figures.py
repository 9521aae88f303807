"""Figures people read: what the drawn figures say (their text, read back from SVG), per kind of run.

A fleet run ("usvlink fleet" logs: t_s in vessel seconds, vessel ids) is plotted against time and
names its boats; a `usvlink sim` run against iterations, as in the paper. No title cites the paper."""
from __future__ import annotations

import html
import re

import matplotlib
import numpy as np
import pytest

from usvlink import report
from usvlink.record import LOG_NAME, RunLogWriter, make_header, make_step, read_run_log

IDS = ["usv0", "usv1", "usv2"]


def write_run(path, source, vessels=None, safety=None, n_steps=50):
    extra = {"vessels": vessels} if vessels else {}
    if safety:
        extra["safety"] = safety
    header = make_header(planner="safe", dt_s=0.1, n_boats=3, boat_length_m=1.0, boat_width_m=0.8,
                         goal=np.array([30.0, 0.0]), obstacles=[[10.0, 3.0, 1.0, 0.0, 0.0]], source=source,
                         **extra)
    with RunLogWriter(path, header) as w:
        for i in range(n_steps):
            x = 0.25 * i
            # the leader passes the obstacle (circle y in [2, 4]) with its hull side 0.6 m from the edge at x = 10
            pos = np.array([[x, 1.0], [x - 3, 0.0], [x - 3, -1.9]])
            w.write(make_step(i=i + 1, t_s=5.0 + 0.5 * i, positions=pos, headings=np.zeros(3),
                              speeds=np.full(3, 0.6), slots=pos, forces=None, reference=["goal", "slot", "slot"],
                              repelled=[False] * 3, in_slot=[False, True, True], leader_at_goal=False))
    return read_run_log(path)


def svg_text(figure, traj, path) -> str:
    """The figure's words: drawn to SVG with text kept as text."""
    with matplotlib.rc_context({"svg.fonttype": "none"}):
        figure(traj, path)
    return html.unescape(" ".join(re.findall(r">([^<>]+)</text>", path.read_text())))


FIGURES = [f for _, f in report.FIGURES]


@pytest.fixture
def fleet_run(tmp_path):
    return write_run(tmp_path / LOG_NAME, "usvlink fleet", vessels=IDS,
                     safety={"margin_m": 0.25, "hard_margin_m": 0.04})


@pytest.mark.parametrize("figure", FIGURES, ids=[n for n, _ in report.FIGURES])
def test_fleet_figures_use_seconds_and_vessel_ids_and_cite_no_paper(fleet_run, tmp_path, figure):
    text = svg_text(figure, fleet_run, tmp_path / "f.svg")
    assert "usv1" in text and "usv2" in text
    assert not re.search(r"follower \d", text)
    assert not re.search(r"Figure \d|ERRATA|Eq \d", text)
    if figure not in (report.snapshots_figure, report.trajectories_figure):
        assert "time (s)" in text and "iteration" not in text


@pytest.mark.parametrize("figure", FIGURES, ids=[n for n, _ in report.FIGURES])
def test_sim_figures_use_iterations(tmp_path, figure):
    traj = write_run(tmp_path / LOG_NAME, "usvlink sim")
    text = svg_text(figure, traj, tmp_path / "s.svg")
    assert "follower 1" in text and not re.search(r"Figure \d|ERRATA", text)
    if figure not in (report.snapshots_figure, report.trajectories_figure):
        assert "iteration" in text and "time (s)" not in text


def test_snapshot_panels_have_a_legend_and_times(fleet_run, tmp_path):
    text = svg_text(report.snapshots_figure, fleet_run, tmp_path / "s.svg")
    for entry in ("usv0 (leader)", "usv1", "usv2", "goal", "obstacle", "leader's start", "slot"):
        assert entry in text, entry
    assert "t = 5.0 s" in text and f"t = {fleet_run.t_s[-1]:.1f} s (final)" in text


def test_fleet_snapshots_spread_over_the_run_and_sim_snapshots_at_the_papers_iterations(fleet_run, tmp_path):
    ks = report.snapshot_indices(fleet_run)
    assert ks[0] == 0 and ks[-1] == len(fleet_run.t_s) - 1 and len(ks) == 6
    assert np.allclose(np.diff(fleet_run.t_s[ks][:-1]), 0.2 * (fleet_run.t_s[-1] - fleet_run.t_s[0]), atol=0.5)
    sim = write_run(tmp_path / "sim.jsonl", "usvlink sim", n_steps=200)
    assert [int(sim.iterations[k]) for k in report.snapshot_indices(sim)] == [150, 200]


def test_clearance_figure_marks_the_closest_approach_and_the_margins(fleet_run, tmp_path):
    text = svg_text(report.clearances_figure, fleet_run, tmp_path / "c.svg")
    # closest hull-obstacle approach: the leader's hull side (y = 1.4) 0.6 m below the edge (y = 2)
    assert "hull to the nearest obstacle edge: closest 0.60 m, usv0" in text
    # closest hull-hull: usv1 and usv2, 1.9 m apart centre to centre, 0.8 m wide: 1.10 m
    assert re.search(r"hull to the nearest other hull: closest 1\.10 m, usv[12]", text)
    assert "contact (0 m)" in text and "margin 0.25 m" in text and "hard margin 0.04 m" in text


def test_margins_from_the_log_or_said_to_be_defaults(tmp_path):
    without = write_run(tmp_path / LOG_NAME, "usvlink fleet", vessels=IDS)
    labels = [label for label, _ in report.margins(without)]
    assert all("default, not in the log" in label for label in labels)
    assert [m for _, m in report.margins(without)] == [0.3, 0.05]


def test_boat_clearances_by_boat_agree_with_the_pairwise_minimum(fleet_run):
    by_boat = report.boat_clearances_by_boat(fleet_run)
    assert by_boat.shape == (len(fleet_run.t_s), 3)
    assert np.allclose(by_boat[:, 1], 1.1) and np.allclose(by_boat[:, 2], 1.1)
    assert np.allclose(report.boat_clearances(fleet_run), by_boat.min(axis=1))


def test_write_figures_reports_progress(fleet_run, tmp_path):
    said = []
    paths = report.write_figures(fleet_run, tmp_path / "figs", progress=said.append)
    assert [p.name for p in paths] == [n for n, _ in report.FIGURES]
    assert said == [f"plotting {n} ({i}/5)" for i, (n, _) in enumerate(report.FIGURES, start=1)]


def test_clearance_figure_without_obstacles_shows_only_the_hulls(tmp_path):
    traj = write_run(tmp_path / LOG_NAME, "usvlink sim")
    traj.obstacles = [np.zeros((0, 5)) for _ in traj.obstacles]
    text = svg_text(report.clearances_figure, traj, tmp_path / "c.svg")
    assert "nearest other hull: closest 1.10 m" in text and "obstacle edge" not in text
