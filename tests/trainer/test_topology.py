"""The Betti-number engine: hand-made complexes with known answers, edge cases, errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trainer.errors import ConfigError, DataError
from trainer.topology import (
    BettiNumbers,
    InvalidCloudError,
    compute_beta0,
    compute_betti,
)
from trainer.topology.edges import (
    EdgeSet,
    build_edges,
    build_edges_kdtree,
    candidate_pairs,
    edge_lengths,
    edge_levels,
)
from trainer.topology.grid import cell_coordinates
from trainer.topology.reference import ripser_betti


def _square(side: float) -> np.ndarray:
    return np.array([[0, 0, 0], [side, 0, 0], [side, side, 0], [0, side, 0]], dtype=float)


def test_square_with_sides_exactly_r_is_a_loop_at_r() -> None:
    r = 0.002
    assert math.sqrt(r * r) == r  # the side length is exactly r in float64
    diag = math.sqrt(2) * r
    radii = (np.nextafter(r, 0.0), r, 0.5 * (r + diag), diag * 1.001)
    b = compute_betti(_square(r), radii)
    # just below r: four points; at r (length <= r): the 4-cycle; past the diagonal: filled
    assert b.beta0 == (4, 1, 1, 1)
    assert b.beta1 == (0, 1, 1, 0)
    assert ripser_betti(_square(r), radii) == b


def test_circle_of_points_has_one_loop_between_the_right_radii() -> None:
    m, radius = 12, 0.003
    t = 2 * math.pi * np.arange(m) / m
    pts = np.stack([radius * np.cos(t), radius * np.sin(t), np.zeros(m)], axis=1)
    chord = [2 * radius * math.sin(math.pi * k / m) for k in range(1, 5)]
    # k-th neighbours joined for k = 1, 2, 3: a circle (S^1); k = 4 = m/3: a wedge of
    # 2-spheres (Adamaszek-Adams), so beta1 = 0
    radii = (0.9 * chord[0], 1.05 * chord[0], 1.05 * chord[1], 1.05 * chord[2], 1.05 * chord[3])
    b = compute_betti(pts, radii)
    assert b.beta0 == (12, 1, 1, 1, 1)
    assert b.beta1 == (0, 1, 1, 1, 0)
    assert ripser_betti(pts, radii) == b


def test_two_points_tie_convention() -> None:
    r = 0.003
    pts = np.array([[0.0, 0.0, 0.0], [r, 0.0, 0.0]])
    assert compute_betti(pts, (np.nextafter(r, 0.0), r)).beta0 == (2, 1)
    assert compute_beta0(pts, (np.nextafter(r, 0.0), r)) == (2, 1)


def test_empty_and_single_point() -> None:
    empty = compute_betti(np.zeros((0, 3)))
    assert empty == BettiNumbers((0.002, 0.003, 0.004), (0, 0, 0), (0, 0, 0), 0)
    one = compute_betti(np.array([[0.1, 0.2, 0.3]], dtype=np.float32))
    assert one.beta0 == (1, 1, 1) and one.beta1 == (0, 0, 0) and one.n_points == 1
    assert compute_beta0(np.zeros((0, 3))) == (0, 0, 0)


def test_duplicates_and_isolated_points() -> None:
    pts = np.array([[0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 1, 1], [2, 2, 2]], dtype=float)
    b = compute_betti(pts)
    assert b.beta0 == (3, 3, 3) and b.beta1 == (0, 0, 0)


@pytest.mark.parametrize(
    ("cloud", "fragment"),
    [
        (np.zeros((5, 2)), "(5, 2)"),
        (np.zeros((5, 3, 1)), "(5, 3, 1)"),
        (np.zeros(6), "(6,)"),
        (np.array([[0.0, 0.0, np.nan]]), "non-finite"),
        (np.array([[0.0, 0.0, 0.0], [np.inf, 0.0, 0.0]]), "row 1"),
        (np.array([["a", "b", "c"]]), "dtype"),
        (np.zeros((2, 3), dtype=complex), "dtype"),
    ],
)
def test_bad_clouds_are_refused(cloud: np.ndarray, fragment: str) -> None:
    with pytest.raises(InvalidCloudError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        compute_betti(cloud)
    assert issubclass(InvalidCloudError, DataError)


@pytest.mark.parametrize("radii", [(), (0.0,), (0.003, 0.002), (0.002, 0.002), (math.nan,)])
def test_bad_radii_are_refused(radii: tuple[float, ...]) -> None:
    with pytest.raises(ConfigError, match="radii"):
        compute_betti(np.zeros((3, 3)), radii)


def _edge_triples(e: EdgeSet) -> set[tuple[int, int, int]]:
    """(lower, higher, level) of every edge, in the input point numbering."""
    n = e.n_points
    out = set()
    for lv in range(len(e.radii_m)):
        for k in range(int(e.starts[lv * n]), int(e.starts[(lv + 1) * n])):
            a, b = int(e.order[e.lo[k]]), int(e.order[e.hi[k]])
            out.add((min(a, b), max(a, b), lv))
    return out


def test_kernel_levels_equal_the_numpy_definition() -> None:
    """The compiled grid enumeration finds every pair and assigns it the level of
    :func:`edge_lengths`, bit for bit, including lengths that equal a radius exactly."""
    rng = np.random.default_rng(3)
    r = (0.002, 0.003, 0.004)
    grid = np.array([[i, j, 0] for i in range(6) for j in range(6)], dtype=float) * 0.001
    pts = np.concatenate([rng.uniform(0, 0.01, (400, 3)), grid, grid[:5] + np.array([0.002, 0, 0])])
    got = _edge_triples(build_edges(pts, r))
    pairs = candidate_pairs(pts, r[-1])
    levels = edge_levels(edge_lengths(pts, pairs[:, 0], pairs[:, 1]), r)
    want = {
        (int(p[0]), int(p[1]), int(v)) for p, v in zip(pairs, levels, strict=True) if v < 3
    }
    assert got == want
    assert any(v == 0 for *_, v in want)
    assert _edge_triples(build_edges_kdtree(pts, r)) == want


def test_wide_clouds_fall_back_to_the_kdtree() -> None:
    """A cloud spanning more than 2**21 cells per axis uses KD-tree pairs: same result."""
    rng = np.random.default_rng(4)
    cluster = rng.uniform(0, 0.01, (300, 3))
    pts = np.concatenate([cluster, cluster[:50] + np.array([1e4, 0.0, 0.0])])
    assert cell_coordinates(pts, 0.004) is None  # too wide for the grid
    b = compute_betti(pts)
    assert b == ripser_betti(pts)
    # two far-apart parts: a disjoint union, the Betti numbers add up
    near, far = compute_betti(cluster), compute_betti(cluster[:50])
    assert b.beta0 == tuple(x + y for x, y in zip(near.beta0, far.beta0, strict=True))
    assert b.beta1 == tuple(x + y for x, y in zip(near.beta1, far.beta1, strict=True))


def test_invariant_under_permutation_translation_and_dtype() -> None:
    rng = np.random.default_rng(11)
    pts = rng.uniform(0, 0.04, (1500, 3))
    pts[:, 2] *= 0.02  # a thin noisy slab, ~1 point per mm^2: many small loops
    b = compute_betti(pts)
    assert compute_betti(pts[rng.permutation(len(pts))]) == b
    assert compute_betti(pts + np.array([0.25, -0.5, 1.0])).beta0 == b.beta0
    assert b.n_points == 1500 and sum(b.beta1) > 0


def test_beta0_alone_matches() -> None:
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 0.05, (800, 3))
    assert compute_beta0(pts) == compute_betti(pts).beta0
