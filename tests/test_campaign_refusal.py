"""`usvlink campaign` refuses scenarios whose formation does not fit at load: counted, reported, not run
(issue 13 item 1). The classic generator makes none (its tightest slot gap is over 1.2 m); random slot
layouts, tight spacings or a larger hard margin do."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from conftest import REPO
from usvlink.campaign import aggregate, run_campaign, run_one, table, worst
from usvlink.config import SafetyConfig
from usvlink.planner.formation import formation_offsets, tightest_slot_pair
from usvlink.scenarios import CLASSIC, SMALL, GeneratorOptions, generate

TIGHT = GeneratorOptions(boats=(3, 5), obstacles=(3, 4), radius_m=(0.5, 2.0), distance_m=(12.0, 15.0),
                         spacing_m=(0.7, 2.0), shapes=("line-abreast", "column"), layouts=("shape",))


def gap(seed: int, options: GeneratorOptions, safety: SafetyConfig) -> float:
    cfg = generate(seed, options, safety=safety)
    return tightest_slot_pair(formation_offsets(cfg.formation, cfg.n_boats()), cfg.boat.length_m,
                              cfg.boat.width_m).clearance_m


def test_the_classic_generator_makes_formations_that_fit():
    safety = SafetyConfig()
    for options in (CLASSIC, SMALL):
        assert min(gap(s, options, safety) for s in range(60)) > 1.0


def test_non_fitting_scenarios_are_refused_not_run():
    safety = SafetyConfig()
    seeds = list(range(12))
    gaps = {s: gap(s, TIGHT, safety) for s in seeds}
    expect = {s for s, g in gaps.items() if g < safety.hard_margin_m}
    assert expect and len(expect) < len(seeds)         # the options make both kinds
    rows = run_campaign(seeds, ["safe"], size=TIGHT, jobs=2)["safe"]
    refused = [r for r in rows if r.get("refused")]
    assert {r["seed"] for r in refused} == expect
    for r in refused:
        assert "iterations" not in r and "complete" not in r          # not run
        assert r["refused"].startswith("formation: ") and " m apart centre to centre" in r["refused"]
        assert ("the leader and slot 1" in r["refused"]) or ("slot " in r["refused"].split(" and ")[1])
    agg = aggregate(rows)
    assert agg["refused"] == len(expect) and agg["runs"] == len(seeds) - len(expect)
    assert agg["refused_seeds"] == sorted(expect)
    assert agg["contact_steps_boat"] == 0 and agg["contact_steps_obstacle"] == 0    # what runs, fits
    assert all(not r.get("refused") for r in worst(rows))
    text = table({"safe": agg}, None)
    assert f"| {len(expect)} |" in text and f"{len(expect)} scenarios refused" in text


def test_cli_counts_refusals_and_warns_once_of_tight_ones(tmp_path):
    # margin_m shapes the generator (its clear areas), the hard margin does not: fix the first, then place
    # the hard margin between the seeds' slot gaps so that some are refused and some only warned of
    soft = 2.0
    seeds = list(range(6))
    gaps = sorted((gap(s, SMALL, SafetyConfig(margin_m=soft)), s) for s in seeds)
    hard = round((gaps[1][0] + gaps[2][0]) / 2, 3)
    refused = sorted(s for g, s in gaps if g < hard)
    tight = sorted(s for g, s in gaps if hard <= g < soft)
    assert refused and tight, gaps
    out = tmp_path / "camp"
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "campaign", "--seeds", str(len(seeds)), "--size", "small",
                        "--planners", "paper,safe", "--jobs", "2", "--no-figures", "--quiet", "--out", str(out),
                        "--safety", f"margin_m={soft},hard_margin_m={hard}"],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    for p in ("paper", "safe"):
        data = json.loads((out / p / "campaign.json").read_text())
        assert data["refused"] == len(refused) and data["refused_seeds"] == refused
        assert data["runs"] == len(seeds) - len(refused)
        assert f"{len(refused)} scenarios refused" in r.stdout
    warnings = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warnings) == 1 and f"the formations of {len(tight)} scenarios fit only without the soft margin" \
        in warnings[0], r.stderr


def test_cli_exits_2_when_every_scenario_is_refused(tmp_path):
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "campaign", "--seeds", "3", "--size", "small",
                        "--planners", "safe", "--jobs", "1", "--no-figures", "--quiet", "--out", str(tmp_path / "c"),
                        "--safety", "hard_margin_m=20"], capture_output=True, text=True, timeout=120, cwd=REPO)
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
    line, = r.stderr.strip().splitlines()
    assert "--safety: every scenario is refused" in line and "less than safety.hard_margin_m (20 m)" in line


@pytest.mark.parametrize("seed", [0, 1])
def test_run_one_row_of_a_fitting_scenario_has_no_warning(seed):
    row = run_one((seed, "safe", "small", {}))
    assert not row.get("refused") and row["formation_warning"] is None and "complete" in row
