"""The literal readings of ERRATA items 1, 5, 7 and 9 fail the way ERRATA.md says;
the corrected readings (the defaults) do not."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from usvlink.config import load_scenario
from usvlink.simulate import run_scenario

from conftest import CONFIGS


def variant(config: str, max_iterations: int = 1200, **readings):
    cfg = load_scenario(CONFIGS / config)
    return dataclasses.replace(cfg, max_iterations=max_iterations,
                               readings=dataclasses.replace(cfg.readings, **readings))


@pytest.fixture(scope="module")
def default_obstacle_run():
    return run_scenario(variant("paper-obstacles.yaml"))


def test_literal_cap_leader_never_reaches_goal_without_repulsion():
    """ERRATA 1: capping always scales the attraction to zero when F_rep = 0; the leader has no
    direction, keeps its start heading (+x) and never arrives."""
    r = run_scenario(variant("paper-no-obstacles.yaml", cap="literal"))
    m = r.metrics
    assert not m["reached_goal"] and m["leader_at_goal_iteration"] is None
    assert m["stalled"] and "local minimum" in m["stall_reason"]
    t = r.trajectory
    assert np.allclose(t.headings[:, 0], 0.0)                  # never turned towards the goal
    assert np.allclose(t.forces["attraction"][1:, 0], 0.0)       # the capped attraction is zero
    ok = run_scenario(variant("paper-no-obstacles.yaml", cap="when-repelled")).metrics
    assert ok["reached_goal"]


def test_literal_turn_limit_followers_orbit():
    """ERRATA 5: always turning +omega_m, followers circle their slots and never settle."""
    m = run_scenario(variant("paper-no-obstacles.yaml", turn_limit="literal", max_iterations=1500)).metrics
    assert m["all_in_slot_iteration"] is None
    assert m["stalled"] and "followers not in their slots" in m["stall_reason"]
    assert max(m["rms_slot_error_m"]) > 0.5


def test_literal_slot_bearing_followers_beside_the_leader():
    """ERRATA 7: with theta + alpha the followers ride abeam of the leader, not astern."""
    t = run_scenario(variant("paper-no-obstacles.yaml", slot_bearing="literal")).trajectory
    theta = t.headings[:, 0]
    ahead = np.stack([np.cos(theta), np.sin(theta)], axis=-1)[:, None, :]
    rel = t.positions[:, 1:] - t.positions[:, :1]
    along = np.sum(rel * ahead, axis=-1)
    across = np.abs(rel[..., 0] * -ahead[..., 1] + rel[..., 1] * ahead[..., 0])
    settled = t.in_slot[:, 1:].all(axis=1)
    assert settled.sum() > 100
    assert np.all(across[settled] > np.abs(along[settled]))
    t0 = run_scenario(variant("paper-no-obstacles.yaml")).trajectory
    rel0 = t0.positions[-1, 1:] - t0.positions[-1, 0]
    assert np.all(rel0 @ np.array([np.cos(t0.headings[-1, 0]), np.sin(t0.headings[-1, 0])]) < -2.5)


def test_centre_distance_obstacles_repel_only_inside_the_circle(default_obstacle_run):
    """ERRATA 9: measured from the centre with rho_0 = 1 m, no boat is ever repelled on the
    paper run although hulls touch the obstacles; from the edge they are repelled in time."""
    m = run_scenario(variant("paper-obstacles.yaml", obstacle_distance="centre")).metrics
    assert sum(m["repelled_iterations"]) == 0
    assert min(m["min_clearance_obstacle_m"]) <= 0.0 and m["contacts"] > 0
    edge = default_obstacle_run.metrics
    assert sum(edge["repelled_iterations"]) > 0
    assert min(edge["min_clearance_obstacle_m"]) > 0.0


def test_every_reading_is_selectable():
    alternatives = dict(cap="literal", heading="arctan", turn_limit="literal", slot_bearing="literal",
                        obstacle_distance="centre", repelled_by="obstacles-and-boats",
                        follower_update="sequential", speed="literal", slot_reached_m=0.05)
    for name, value in alternatives.items():
        r = run_scenario(variant("paper-no-obstacles.yaml", max_iterations=150, **{name: value}))
        assert r.metrics["iterations"] >= 1
        assert getattr(r.config.readings, name) == value
