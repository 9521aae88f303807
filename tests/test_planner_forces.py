"""APF forces (Eqs 1-5, 7, 16) and the capped attraction (Eqs 8, 17), against hand-computed
values and the numerical gradient of their potentials; the neighbour grid against all pairs."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usvlink.planner.forces import (attraction, attraction_potential, boat_repulsion, capped_attraction,
                                    obstacle_distance, repulsion, repulsion_potential)
from usvlink.planner.neighbours import pairs_within

coord = st.floats(-20, 20, allow_nan=False)


def test_attraction_hand_computed():
    p, g = np.array([[1.0, 2.0]]), np.array([4.0, 6.0])
    assert attraction_potential(p, g, 5.0)[0] == pytest.approx(0.5 * 5.0 * 25.0)     # Eq 1: 1/2 k rho^2
    np.testing.assert_allclose(attraction(p, g, 5.0), [[15.0, 20.0]])                # Eq 2: k (p_G - p)


def test_repulsion_hand_computed_edge_distance():
    # a boat 0.5 m from the edge of a 3 m circle, due east of its centre
    p, c, r = np.array([[3.5, 0.0]]), np.array([[0.0, 0.0]]), np.array([3.0])
    k, rho0 = 5.0, 1.0
    assert obstacle_distance(p, c, r)[0, 0] == pytest.approx(0.5)                   # ERRATA 9
    assert repulsion_potential(p, c, r, k, rho0)[0] == pytest.approx(0.5 * 5 * (2 - 1) ** 2)  # Eq 3 = 2.5
    f, near = repulsion(p, c, r, k, rho0)
    # Eq 4: k (1/rho - 1/rho0) / rho^2 = 5 * 1 / 0.25 = 20, pointing from the centre to the boat
    np.testing.assert_allclose(f, [[20.0, 0.0]])
    assert near[0]


def test_repulsion_is_zero_beyond_influence_and_sums_over_obstacles():
    c = np.array([[0.0, 0.0], [10.0, 0.0]])
    r = np.array([1.0, 1.0])
    f, near = repulsion(np.array([[5.0, 0.0]]), c, r, 5.0, 1.0)   # 4 m from both edges
    assert not near[0] and np.all(f == 0)
    # 0.5 m from both edges, on the line between: the two forces cancel (Eq 5)
    f, near = repulsion(np.array([[5.0, 0.0]]), c, np.array([4.5, 4.5]), 5.0, 1.0)
    assert near[0]
    np.testing.assert_allclose(f, [[0.0, 0.0]], atol=1e-12)


def test_inside_an_obstacle_pushes_out():
    f, near = repulsion(np.array([[0.5, 0.0]]), np.array([[0.0, 0.0]]), np.array([2.0]), 5.0, 1.0)
    assert near[0] and f[0, 0] > 1e6 and f[0, 1] == 0


def test_centre_distance_repels_only_inside_the_circle():
    """ERRATA 9, literal reading: rho from the centre, rho_0 = 1 m < radius, so a boat just
    outside the circle (inside the dashed limit ring) feels nothing."""
    c, r = np.array([[0.0, 0.0]]), np.array([3.0])
    outside = np.array([[3.5, 0.0]])
    f_edge, near_edge = repulsion(outside, c, r, 5.0, 1.0, distance="edge")
    f_centre, near_centre = repulsion(outside, c, r, 5.0, 1.0, distance="centre")
    assert near_edge[0] and f_edge[0, 0] > 0
    assert not near_centre[0] and np.all(f_centre == 0)
    # only within 1 m of the centre, i.e. deep inside the 3 m circle, does it repel
    f_in, near_in = repulsion(np.array([[0.5, 0.0]]), c, r, 5.0, 1.0, distance="centre")
    assert near_in[0] and f_in[0, 0] > 0


def test_boat_repulsion_excludes_self_and_is_point_to_point():
    boats = np.array([[0.0, 0.0], [0.5, 0.0], [10.0, 0.0]])
    f, near = boat_repulsion(boats, boats, 5.0, 1.0, self_index=np.arange(3))
    # Eqs 7, 16 with ERRATA 11: k (1/0.5 - 1) / 0.25 = 20 each, opposite directions
    np.testing.assert_allclose(f, [[-20.0, 0.0], [20.0, 0.0], [0.0, 0.0]])
    assert near.tolist() == [True, True, False]


def test_cap_hand_computed():
    att = np.array([[10.0, 0.0], [3.0, 4.0], [1.0, 0.0]])
    rep = np.array([[0.0, 2.0], [0.0, 0.0], [0.0, 5.0]])
    out = capped_attraction(att, rep, 1.0, "when-repelled")
    np.testing.assert_allclose(out[0], [2.0, 0.0])    # scaled to a |F_rep| = 2 (ERRATA 2)
    np.testing.assert_allclose(out[1], [3.0, 4.0])    # not repelled: uncapped (ERRATA 1)
    np.testing.assert_allclose(out[2], [1.0, 0.0])    # already weaker than F_rep
    np.testing.assert_allclose(capped_attraction(att, rep, 0.5)[0], [1.0, 0.0])   # a = 0.5


def test_literal_cap_zeroes_attraction_without_repulsion():
    """ERRATA 1: taken literally, with F_rep = 0 the attraction is scaled to zero."""
    out = capped_attraction(np.array([[3.0, 4.0]]), np.zeros((1, 2)), 1.0, "literal")
    np.testing.assert_allclose(out, [[0.0, 0.0]])


def _num_grad(u, p: np.ndarray, h: float = 1e-6) -> np.ndarray:
    g = np.zeros(2)
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        g[i] = (u((p + e)[None, :]) - u((p - e)[None, :]))[0] / (2 * h)
    return g


@settings(max_examples=60, deadline=None)
@given(coord, coord, coord, coord, st.floats(0.5, 20))
def test_attraction_is_minus_gradient(px, py, gx, gy, k):
    p, g = np.array([px, py]), np.array([gx, gy])
    grad = _num_grad(lambda q: attraction_potential(q, g, k), p)
    np.testing.assert_allclose(attraction(p[None, :], g, k)[0], -grad, rtol=1e-5, atol=1e-5)


@settings(max_examples=80, deadline=None)
@given(st.floats(0, 2 * math.pi), st.floats(0.05, 0.95), st.one_of(st.just(0.0), st.floats(0.5, 4.0)),
       st.floats(1, 10), st.sampled_from(["edge", "centre"]))
def test_repulsion_is_minus_gradient(angle, frac, radius, k, distance):
    """Eq 4 = -grad Eq 3, for obstacles and (radius 0) for other boats (Eqs 7, 16)."""
    rho0 = 1.0
    c, r = np.array([[2.0, -1.0]]), np.array([radius])
    base = radius if distance == "edge" else 0.0
    d = base + frac * rho0          # strictly inside the influence band, away from its edge
    p = c[0] + d * np.array([math.cos(angle), math.sin(angle)])
    grad = _num_grad(lambda q: repulsion_potential(q, c, r, k, rho0, distance), p, h=1e-7)
    f, _ = repulsion(p[None, :], c, r, k, rho0, distance)
    np.testing.assert_allclose(f[0], -grad, rtol=1e-4, atol=1e-4)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 60), st.integers(1, 80), st.integers(0, 10_000))
def test_grid_matches_all_pairs(n, m, seed):
    rng = np.random.default_rng(seed)
    p = rng.uniform(0, 30, (n, 2))
    c = rng.uniform(0, 30, (m, 2))
    r = rng.uniform(0.2, 3.0, m)
    dense = repulsion(p, c, r, 5.0, 1.0, grid_min_pairs=10**9)
    grid = repulsion(p, c, r, 5.0, 1.0, grid_min_pairs=0)
    np.testing.assert_allclose(grid[0], dense[0], rtol=1e-12, atol=1e-12)
    assert (grid[1] == dense[1]).all()
    boats = rng.uniform(0, 8, (n, 2))
    dense_b = boat_repulsion(boats, boats, 5.0, 1.0, self_index=np.arange(n), grid_min_pairs=10**9)
    grid_b = boat_repulsion(boats, boats, 5.0, 1.0, self_index=np.arange(n), grid_min_pairs=0)
    np.testing.assert_allclose(grid_b[0], dense_b[0], rtol=1e-12, atol=1e-12)
    assert (grid_b[1] == dense_b[1]).all()


def test_pairs_within_finds_every_close_pair():
    rng = np.random.default_rng(7)
    p = rng.uniform(-50, 50, (300, 2))
    c = rng.uniform(-50, 50, (400, 2))
    qi, cj = pairs_within(p, c, 2.5)
    found = set(zip(qi.tolist(), cj.tolist()))
    d = np.linalg.norm(p[:, None] - c[None], axis=-1)
    close = set(zip(*[a.tolist() for a in np.nonzero(d <= 2.5)]))
    assert close <= found
    assert len(found) < 300 * 400 / 20   # a neighbour query, not all pairs
