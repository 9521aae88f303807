"""Hull rectangle clearances: hand-computed cases and a brute-force sampling property test."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from usvlink.hull import (
    hull_circumradius,
    hull_corners,
    hull_hull_clearance,
    hull_obstacle_clearance,
    point_hull_signed_distance,
    rect_rect_clearance,
)

L, W = 1.0, 0.8


def test_corners_of_a_hull_heading_north():
    c = hull_corners([2.0, 3.0], math.pi / 2, L, W)
    # bow-port, bow-starboard, stern-starboard, stern-port; heading +y so port is -x
    expected = [[1.6, 3.5], [2.4, 3.5], [2.4, 2.5], [1.6, 2.5]]
    np.testing.assert_allclose(c, expected, atol=1e-12)


def test_circumradius():
    assert hull_circumradius(1.0, 0.8) == pytest.approx(math.hypot(0.5, 0.4))


def test_obstacle_ahead_abeam_and_diagonal():
    pos = np.array([[0.0, 0.0]])
    head = np.array([0.0])
    centres = np.array([[3.0, 0.0], [0.0, 2.0], [2.5, 2.4], [0.2, 0.1]])
    radii = np.array([1.0, 0.5, 1.0, 0.1])
    c = hull_obstacle_clearance(pos, head, L, W, centres, radii)
    assert c.shape == (1, 4)
    assert c[0, 0] == pytest.approx(3.0 - 0.5 - 1.0)   # bow at x = 0.5
    assert c[0, 1] == pytest.approx(2.0 - 0.4 - 0.5)   # port side at y = 0.4
    assert c[0, 2] == pytest.approx(math.hypot(2.0, 2.0) - 1.0)  # nearest is the bow-port corner (0.5, 0.4)
    # centre inside the hull: 0.2 m from the side (y = 0.4 - 0.1 = 0.3 m; bow 0.3 m) -> -(0.3 + 0.1)
    assert c[0, 3] == pytest.approx(-0.3 - 0.1)


def test_obstacle_clearance_turns_with_heading():
    # heading 90 deg: the long axis is along y, so an obstacle 2 m north sees the bow (0.5), not the side (0.4)
    c = hull_obstacle_clearance([[0, 0]], [math.pi / 2], L, W, [[0, 2.0]], [0.5])
    assert c[0, 0] == pytest.approx(2.0 - 0.5 - 0.5)


def test_hull_pairs_hand_computed():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0], [5.0, 5.0]])
    head = np.array([0.0, 0.0, 0.0, math.pi / 4])
    c = hull_hull_clearance(pos, head, L, W)
    assert c.shape == (4, 4)
    assert np.all(np.isinf(np.diag(c)))
    np.testing.assert_allclose(c, c.T)
    assert c[0, 1] == pytest.approx(1.0)           # bow to stern along x
    assert c[0, 2] == pytest.approx(0.2)           # side by side, 1.0 - 0.8
    # boat 3 at 45 deg: its nearest corner towards boat 1 ... check against a direct corner distance
    corner = hull_corners(pos[3], head[3], L, W)
    d = point_hull_signed_distance(corner, pos[1], head[1], L, W).min()
    assert c[1, 3] <= d + 1e-12


def test_overlap_is_negative_penetration_depth():
    # identical hulls shifted 0.3 m sideways overlap by 0.8 - 0.3 = 0.5 m across
    c = rect_rect_clearance([0, 0], 0.0, [0, 0.3], 0.0, L, W)
    assert c == pytest.approx(-0.5)
    # touching exactly
    assert rect_rect_clearance([0, 0], 0.0, [1.0, 0], 0.0, L, W) == pytest.approx(0.0, abs=1e-12)


def test_cross_shaped_overlap_with_no_corner_inside():
    # long thin hulls crossing like a plus sign: no corner of either lies in the other
    c = rect_rect_clearance([0, 0], 0.0, [0, 0], math.pi / 2, 4.0, 0.5)
    assert c < 0


def test_broadcasting_shapes():
    p = np.zeros((3, 5, 2))
    h = np.zeros((3, 5))
    out = rect_rect_clearance(p, h, p + np.array([3.0, 0]), h, L, W)
    assert out.shape == (3, 5)
    np.testing.assert_allclose(out, 2.0)


# ---------------------------------------------------------------- property tests against sampling

def _hull_samples(pos, head, length, width, n=41):
    """Dense grid of points covering the hull rectangle (boundary included)."""
    s = np.linspace(-0.5, 0.5, n)
    gx, gy = np.meshgrid(s * length, s * width)
    u = np.array([math.cos(head), math.sin(head)])
    v = np.array([-math.sin(head), math.cos(head)])
    return pos + gx.reshape(-1, 1) * u + gy.reshape(-1, 1) * v


def _boundary_samples(pos, head, length, width, n=400):
    corners = hull_corners(pos, head, length, width)
    t = np.linspace(0, 1, n, endpoint=False)[:, None]
    return np.concatenate([corners[k] + t * (corners[(k + 1) % 4] - corners[k]) for k in range(4)])


coord = st.floats(-4, 4, allow_nan=False)
angle = st.floats(-math.pi, math.pi, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, h=angle, cx=coord, cy=coord, r=st.floats(0.05, 3.0))
def test_circle_clearance_matches_sampling(x, y, h, cx, cy, r):
    pos = np.array([x, y])
    c = hull_obstacle_clearance(pos[None], np.array([h]), L, W, np.array([[cx, cy]]), np.array([r]))[0, 0]
    boundary = _boundary_samples(pos, h, L, W)
    dist = np.hypot(*(boundary - [cx, cy]).T)
    inside_hull = point_hull_signed_distance([cx, cy], pos, h, L, W) < 0
    step = (L + W) * 2 / 1600  # sampling spacing along the boundary
    if c > 1e-6:
        assert not inside_hull
        assert dist.min() - r == pytest.approx(c, abs=step)
    else:
        grid = _hull_samples(pos, h, L, W)
        overlap = inside_hull or np.any(np.hypot(*(grid - [cx, cy]).T) <= r + 2 * step)
        assert overlap


@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, h1=angle, h2=angle, length=st.floats(0.3, 3.0), width=st.floats(0.2, 2.0))
@example(x=1.0, y=1.0, h1=0.0, h2=1e-7, length=1.0, width=1.0)  # a gap of +5e-8 (the overlap branch)
def test_hull_hull_clearance_matches_sampling(x, y, h1, h2, length, width):
    pa, pb = np.zeros(2), np.array([x, y])
    c = float(rect_rect_clearance(pa, h1, pb, h2, length, width))
    ba = _boundary_samples(pa, h1, length, width, 200)
    bb = _boundary_samples(pb, h2, length, width, 200)
    step = (length + width) * 2 / 800
    if c > 1e-6:
        # disjoint: the gap is the smallest boundary-to-boundary distance, and no point of one is in the other
        d = np.hypot(*(ba[:, None, :] - bb[None, :, :]).transpose(2, 0, 1))
        assert d.min() == pytest.approx(c, abs=2 * step)
        assert np.all(point_hull_signed_distance(ba, pb, h2, length, width) > -1e-9)
    else:
        # overlapping: some point of one hull lies in (or on) the other, and c is bounded by the depth
        ga = _hull_samples(pa, h1, length, width, 31)
        sd = point_hull_signed_distance(ga, pb, h2, length, width)
        assert sd.min() <= 2 * step
        # c is minus the penetration depth: no translation of b shorter than |c| separates the hulls
        depth = -c
        for t in np.linspace(0, 2 * math.pi, 72, endpoint=False):
            shift = 0.98 * depth * np.array([math.cos(t), math.sin(t)])
            # (1e-8: one random case in CI-like runs came out at +1.04e-9, a hair's breadth from contact;
            # a gap of 0 < c <= 1e-6 takes this branch too, and a clearance is 1-Lipschitz in the shift, so
            # there the shifted clearance is at most c + 0.98 c: x=1, y=1, h2=1e-7, L=W=1 has c = +5e-8)
            assert float(rect_rect_clearance(pa, h1, pb + shift, h2, length, width)) <= max(1e-8, 2 * c + 1e-9)
        # ... and one a little longer does, along one of the four edge normals
        normals = [np.array([math.cos(h + k * math.pi / 2), math.sin(h + k * math.pi / 2)])
                   for h in (h1, h2) for k in range(4)]
        assert any(float(rect_rect_clearance(pa, h1, pb + (depth + 1e-6) * nrm, h2, length, width)) > 0
                   for nrm in normals)
    # symmetric
    assert float(rect_rect_clearance(pb, h2, pa, h1, length, width)) == pytest.approx(c, abs=1e-9)


def test_crossing_hulls_hand_computed():
    # second hull turned 90 deg: it is 0.4 m wide along x, so the gap is 2 - 0.5 - 0.4
    assert float(rect_rect_clearance([0, 0], 0.0, [2.0, 0], math.pi / 2, L, W)) == pytest.approx(1.1)
    # corner to corner at 45 deg: second hull's corner nearest the first's bow-port corner
    c = float(rect_rect_clearance([0, 0], 0.0, [2.0, 2.0], 0.0, L, W))
    assert c == pytest.approx(math.hypot(1.0, 1.2))
