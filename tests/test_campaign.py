"""`usvlink campaign`: 50 seeds with zero contacts for planner safe; the CLI end to end."""
from __future__ import annotations

import json
import subprocess
import sys

from usvlink.campaign import aggregate, paired, reason_kind, run_campaign, table


def test_fifty_seeds_safe_has_no_contacts():
    rows = run_campaign(list(range(50)), ["safe"], size="small", jobs=2)["safe"]
    agg = aggregate(rows)
    assert agg["runs"] == 50
    assert agg["contact_steps_obstacle"] == 0 and agg["contact_steps_boat"] == 0
    assert agg["min_clearance_obstacle_m"] > 0 and agg["min_clearance_boats_m"] > 0
    # every run that did not complete says why (no silent loops)
    for r in rows:
        assert r["complete"] or (r["stalled"] and r["stall_reason"]), r
    assert agg["completion_rate"] >= 0.9


def test_cli_writes_campaign_json_and_table(tmp_path):
    out = tmp_path / "camp"
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "campaign", "--seeds", "4", "--size", "small",
                        "--planners", "paper,safe", "--jobs", "2", "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "| paper |" in r.stdout and "| safe |" in r.stdout
    assert "campaign [" in r.stderr                    # the progress bar
    assert "campaign: worst safe runs, seed" in r.stderr and "plotting clearances.png (5/5)" in r.stderr
    for p in ("paper", "safe"):
        data = json.loads((out / p / "campaign.json").read_text())
        assert data["runs"] == 4 and len(data["runs_detail"]) == 4
        for key in ("completion_rate", "contact_steps_obstacle", "contact_steps_boat", "stall_reasons",
                    "median_time_to_goal_s", "median_rms_slot_error_m"):
            assert key in data
        worst = list((out / p / "worst").iterdir())
        assert worst and (worst[0] / "trajectories.png").is_file()
        assert (out / p / "by_layout.png").is_file()
        assert sum(g["runs"] for g in data["by_layout"]) == 4
        assert {r["layout"] for r in data["runs_detail"]} == {"shape"}          # --size small: named shapes
    assert "| safe | shape | " in r.stdout                                       # the table by layout kind
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["planners"]) == {"paper", "safe"}


def test_cli_rejects_an_unknown_planner(tmp_path):
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "campaign", "--seeds", "1", "--planners", "magic",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--planners" in r.stderr and "Traceback" not in r.stderr


def test_aggregate_and_pairing_by_hand():
    def row(seed, planner, complete, goal_s, slot_s, co=0, cb=0, stalled=False, reason=None):
        return {"seed": seed, "planner": planner, "complete": complete, "leader_at_goal_s": goal_s,
                "all_in_slot_s": slot_s, "contacts_obstacle": co, "contacts_boat": cb, "stalled": stalled,
                "stall_reason": reason, "timed_out": not complete and not stalled, "rms_slot_error_m": 0.1,
                "min_clearance_obstacle_m": 0.5, "min_clearance_boats_m": 0.4, "iterations": 10}
    a = [row(0, "paper", True, 100, 120, co=3), row(1, "paper", True, 200, 210), row(2, "paper", False, None, None)]
    b = [row(0, "safe", True, 110, 115), row(1, "safe", False, None, None, stalled=True,
                                              reason="follower 3: no progress for 60 s"),
         row(2, "safe", True, 300, 310)]
    ag = aggregate(a)
    assert ag["complete"] == 2 and ag["runs_with_obstacle_contact"] == 1 and ag["contact_steps_obstacle"] == 3
    assert ag["timed_out"] == 1 and ag["median_time_to_goal_s"] == 150
    pb = paired(a, b)
    assert pb["runs_both_complete"] == 1 and pb["ratio_time_to_goal"] == 1.1
    assert reason_kind("follower 3: no progress for 60 s") == "follower: no progress for N s"
    text = table({"paper": ag, "safe": aggregate(b)}, pb)
    assert "| paper | 3 | 2 (66.7 %)" in text and "ratio 1.100" in text


def test_safety_overrides_are_checked_and_used(tmp_path):
    from usvlink.campaign import parse_safety, run_one

    assert parse_safety("margin_m=0.2,safety_filter=false") == {"margin_m": 0.2, "safety_filter": False}
    r = subprocess.run([sys.executable, "-m", "usvlink.cli", "campaign", "--seeds", "1", "--planners", "safe",
                        "--safety", "margin_m=-1", "--out", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "safety.margin_m" in r.stderr and "Traceback" not in r.stderr
    # the override reaches the planner: without the margin the boats pass closer
    a = run_one((0, "safe", "small", {}))
    b = run_one((0, "safe", "small", {"margin_m": 0.0}))
    assert b["min_clearance_boats_m"] != a["min_clearance_boats_m"] or \
        b["min_clearance_obstacle_m"] != a["min_clearance_obstacle_m"]


def test_by_layout_counts_each_kind_and_tightness_by_hand():
    from usvlink.campaign import by_layout, layout_table

    def row(seed, layout, tight, gap, complete, t=None, refused=False):
        if refused:
            return {"seed": seed, "layout": layout, "tightness": tight, "slot_gap_m": gap, "refused": "formation: x"}
        return {"seed": seed, "layout": layout, "tightness": tight, "slot_gap_m": gap, "complete": complete,
                "leader_at_goal_s": t, "complete_s": None if t is None else t + 50, "stalled": not complete,
                "timed_out": False}
    rows = [row(0, "tight", "tight", 0.2, True, 100), row(1, "tight", "tight", 0.3, False),
            row(2, "tight", "close", 0.7, True, 300), row(3, "random", "no fit", -0.1, False, refused=True),
            row(4, "shape", "open", 2.0, True, 200), row(5, "tight", "tight", 0.4, True, 140)]
    groups = {(g["layout"], g["tightness"]): g for g in by_layout(rows)}
    assert list(groups) == [("shape", "open"), ("tight", "tight"), ("tight", "close"), ("random", "no fit")]
    tt = groups[("tight", "tight")]
    assert (tt["runs"], tt["complete"], tt["stalled"], tt["failed_seeds"]) == (3, 2, 1, [1])
    assert tt["median_time_to_goal_s"] == 120 and tt["median_time_complete_s"] == 170
    assert tt["slot_gap_m"] == [0.2, 0.4]
    nf = groups[("random", "no fit")]
    assert nf["runs"] == 0 and nf["refused"] == 1 and nf["completion_rate"] is None
    text = layout_table({"safe": {"by_layout": by_layout(rows)}})
    assert "| safe | tight | tight | 0.20-0.40 | 3 | 2 (66.7 %) | 1 | 0 | 120.0 | 170.0 | 0 | 1 |" in text
