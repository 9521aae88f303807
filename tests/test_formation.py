"""Formation slots (Eqs 6, 15): the paper's triangle, the named shapes, the slot-bearing readings."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usvlink.config import ConfigError, FormationConfig, SlotConfig
from usvlink.planner.formation import (SHAPES, formation_offsets, shape_pairs, slot_offsets_from_pairs,
                                       world_slots)


def triangle_offsets(reading: str = "astern") -> np.ndarray:
    return formation_offsets(FormationConfig(shape="paper-triangle"), 6, reading)


def test_eq6_hand_computed():
    # literal Eq 6: (l cos a, l sin a); astern reading: a - 90 deg (ERRATA 7)
    np.testing.assert_allclose(slot_offsets_from_pairs([90.0], [2.0], "literal"), [[0.0, 2.0]], atol=1e-12)
    np.testing.assert_allclose(slot_offsets_from_pairs([270.0], [3.0], "astern"), [[-3.0, 0.0]], atol=1e-12)
    # 240 deg is port-astern, 300 starboard-astern
    np.testing.assert_allclose(slot_offsets_from_pairs([240.0, 300.0], [2.0, 2.0]),
                               [[-math.sqrt(3), 1.0], [-math.sqrt(3), -1.0]], atol=1e-12)


def test_eq15_hand_computed():
    offsets = np.array([[-3.0, 0.0]])
    # heading north: dead astern is south of the leader
    np.testing.assert_allclose(world_slots(np.array([1.0, 2.0]), math.pi / 2, offsets), [[1.0, -1.0]], atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(st.floats(-4 * math.pi, 4 * math.pi), st.floats(-100, 100), st.floats(-100, 100))
def test_triangle_is_equilateral_side_6_trailing_the_leader(heading, x, y):
    """Table 1 with ERRATA 7-8: an equilateral triangle of side 6 m, the leader at its apex,
    the base behind the leader, three boats on each edge, for every heading."""
    leader = np.array([x, y])
    slots = world_slots(leader, heading, triangle_offsets())
    pts = np.vstack([leader, slots])   # 0 leader, 1..5 = F1..F5
    apex, left, right = pts[0], pts[3], pts[5]
    for a, b in itertools.combinations([apex, left, right], 2):
        assert np.linalg.norm(a - b) == pytest.approx(6.0, abs=1e-9)
    # F1, F2 mid-edges from the apex, F4 the base midpoint
    np.testing.assert_allclose(pts[1], (apex + left) / 2, atol=1e-9)
    np.testing.assert_allclose(pts[2], (apex + right) / 2, atol=1e-9)
    np.testing.assert_allclose(pts[4], (left + right) / 2, atol=1e-9)
    # every follower behind the leader (trailing): negative along-track coordinate
    ahead = np.array([math.cos(heading), math.sin(heading)])
    along = (slots - leader) @ ahead
    assert np.all(along < -2.5)
    # F4 dead astern at 3 sqrt(3) m
    np.testing.assert_allclose(pts[4], leader - 3 * math.sqrt(3) * ahead, atol=1e-9)


def test_literal_slot_bearing_puts_followers_beside_the_leader():
    """ERRATA 7: theta + alpha with alpha = 240..300 deg puts the followers abeam, not astern."""
    lit = triangle_offsets("literal")
    ast = triangle_offsets("astern")
    assert np.all(np.abs(lit[:, 1]) > np.abs(lit[:, 0]))       # more across than along the leader
    assert np.all(lit[:, 1] < 0)                               # all to starboard
    assert np.all(ast[:, 0] < 0) and np.all(np.abs(ast[:, 0]) > np.abs(ast[:, 1]) * 0.5)


@pytest.mark.parametrize("shape", [s for s in SHAPES if s != "paper-triangle"])
@pytest.mark.parametrize("n", [1, 2, 3, 4, 6, 9, 17, 50])
def test_named_shapes_for_any_n(shape, n):
    offsets = formation_offsets(FormationConfig(shape=shape, spacing_m=3.0), n)
    assert offsets.shape == (n - 1, 2)
    pts = np.vstack([[0.0, 0.0], offsets])
    if n > 1:
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 1e9
        # distinct slots, neighbours at the spacing (diamond/wedge/column) or more, none closer
        assert d.min() == pytest.approx(3.0, abs=1e-9) or d.min() > 3.0
        assert np.all(offsets[:, 0] <= 1e-9)    # nobody ahead of the leader


def test_shapes_look_as_named():
    col = formation_offsets(FormationConfig(shape="column"), 4)
    np.testing.assert_allclose(col, [[-3, 0], [-6, 0], [-9, 0]], atol=1e-12)
    line = formation_offsets(FormationConfig(shape="line-abreast"), 5)
    np.testing.assert_allclose(line, [[0, 3], [0, -3], [0, 6], [0, -6]], atol=1e-12)
    wedge = formation_offsets(FormationConfig(shape="wedge"), 3)
    s = 3 / math.sqrt(2)
    np.testing.assert_allclose(wedge, [[-s, s], [-s, -s]], atol=1e-12)
    dia = formation_offsets(FormationConfig(shape="diamond"), 4)
    np.testing.assert_allclose(dia, [[-s, s], [-s, -s], [-2 * s, 0]], atol=1e-12)


def test_explicit_slots_and_errors():
    cfg = FormationConfig(slots=(SlotConfig(bearing_deg=270, distance_m=4),))
    np.testing.assert_allclose(formation_offsets(cfg, 2), [[-4, 0]], atol=1e-12)
    with pytest.raises(ConfigError) as e:
        formation_offsets(FormationConfig(shape="paper-triangle"), 4)
    assert e.value.path == "formation" and "6 boats" in e.value.problem
    with pytest.raises(ValueError):
        shape_pairs("star", 5)
