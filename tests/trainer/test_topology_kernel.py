"""The elimination kernel's own pieces: its edge numbering, the known-zero look-up, and
agreement of its incremental and per-radius modes with ripser.py on small dense unions
(where the cone kills, the fallback scans and the kept-aside rows all occur)."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.testing.surfaces import (
    box_with_holes_mesh,
    mesh_cloud,
    torus_cloud,
    union_of_views,
)
from trainer.topology.edges import as_points, build_edges
from trainer.topology.engine import (
    _betti_kernel,
    _betti_with_room,
    _group_by_lower_vertex,
    compute_betti,
    compute_betti_per_radius,
)
from trainer.topology.reference import ripser_betti
from trainer.topology.union_find import find_or_zero

RADII = (0.0015, 0.002, 0.0025, 0.003)


def _dense_unions() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(31)
    box = box_with_holes_mesh(2)
    return [
        ("torus_union", union_of_views(torus_cloud(1800, rng, 0.9e-3, 4e-4), rng, 75)),
        ("box_union", union_of_views(mesh_cloud(box, 2200, rng, 1.0e-3, 3e-4), rng)),
        ("noisy_torus", torus_cloud(1500, rng, 0.8e-3, 7e-4)),
    ]


UNIONS = _dense_unions()


@pytest.mark.parametrize(("name", "cloud"), UNIONS, ids=[name for name, _ in UNIONS])
def test_incremental_and_per_radius_equal_ripser(name: str, cloud: np.ndarray) -> None:
    ref = ripser_betti(cloud, RADII)
    assert compute_betti(cloud, RADII) == ref, name
    assert compute_betti_per_radius(cloud, RADII) == ref, name


def test_the_kernel_is_exercised_on_every_path() -> None:
    # a dense cloud: far more edges than points, loops at the small radii that close
    # later (beta1 varies), so the rows of two and three classes occur too
    _, cloud = UNIONS[0]
    b = compute_betti(cloud, RADII)
    edges = build_edges(as_points(cloud), RADII)
    assert edges.n_edges > 20 * edges.n_points
    assert len(set(b.beta1)) > 1 and max(b.beta1) > 0


def test_own_edge_ids_group_edges_by_lower_vertex_and_level() -> None:
    _, cloud = UNIONS[1]
    edges = build_edges(as_points(cloud), RADII)
    n, nl = edges.n_points, len(RADII)
    gstart, newid, upper = _group_by_lower_vertex(n, edges.lo, edges.hi, edges.starts, nl)
    assert np.array_equal(np.sort(newid), np.arange(edges.n_edges))  # a permutation
    assert np.array_equal(upper[newid], edges.hi)
    level = np.repeat(np.arange(nl), np.diff(edges.starts[:: n])[:nl])
    for e in np.random.default_rng(0).choice(edges.n_edges, 300, replace=False):
        key = int(edges.lo[e]) * nl + int(level[e])
        assert gstart[key] <= newid[e] < gstart[key + 1]
    assert gstart[-1] == edges.n_edges


def test_find_or_zero_trusts_the_known_zero_byte_and_halves_paths() -> None:
    zero = 5
    parent = np.array([0, 0, 1, 2, 3, zero], np.int32)  # a chain 4 -> 3 -> 2 -> 1 -> 0
    known = np.zeros(6, np.uint8)
    known[zero] = 1
    assert find_or_zero(parent, known, 4, zero) == 0
    assert parent[4] == 2  # halved on the way
    known[3] = 1
    assert find_or_zero(parent, known, 3, zero) == zero
    parent[0] = zero  # the class of 0 killed: every member reaches zero
    assert find_or_zero(parent, known, 2, zero) == zero


def test_kernel_modes_agree_on_a_fine_radius_ladder() -> None:
    _, cloud = UNIONS[2]
    radii = tuple(float(r) for r in np.linspace(0.001, 0.003, 7))
    edges = build_edges(as_points(cloud), radii)
    args = (edges.n_points, edges.lo, edges.hi, edges.starts, len(radii))
    inc0, inc1, _ = _betti_with_room(*args, False)
    fr0, fr1, _ = _betti_with_room(*args, True)
    assert np.array_equal(inc0, fr0) and np.array_equal(inc1, fr1)
    ref = ripser_betti(cloud, radii)
    assert tuple(int(v) for v in inc1) == ref.beta1
    assert tuple(int(v) for v in inc0) == ref.beta0


@pytest.mark.parametrize(("name", "cloud"), UNIONS, ids=[name for name, _ in UNIONS])
def test_the_witness_rule_skips_rows_and_changes_no_number(name: str, cloud: np.ndarray) -> None:
    # the rule is sound (see the module docstring): the kernel with it, without it and
    # from scratch at every radius agree; and on these dense unions it does fire
    edges = build_edges(as_points(cloud), RADII)
    args = (edges.n_points, edges.lo, edges.hi, edges.starts, len(RADII))
    results = {}
    for fresh in (False, True):
        for witness in (False, True):
            b0, b1, skipped = _betti_with_room(*args, fresh, witness)
            results[fresh, witness] = (tuple(b0), tuple(b1))
            assert (skipped > 0) == witness, (name, fresh, witness, skipped)
    assert len(set(results.values())) == 1, (name, results)
    ref = ripser_betti(cloud, RADII)
    assert results[False, True] == (ref.beta0, ref.beta1), name


@pytest.mark.parametrize(("name", "cloud"), UNIONS, ids=[name for name, _ in UNIONS])
def test_the_row_buffer_too_small_is_reported_and_retried(name: str, cloud: np.ndarray) -> None:
    # the kernel keeps its rows of three classes in a buffer of fixed size; when they do
    # not fit it says so (-1) instead of a count, and the wrapper runs it with more room
    edges = build_edges(as_points(cloud), RADII)
    args = (edges.n_points, edges.lo, edges.hi, edges.starts, len(RADII), False, True)
    roomy = _betti_with_room(*args)
    assert roomy[2] > 0
    assert _betti_kernel(*args, 1)[2] == -1, name  # these unions keep more than one row
    tight = _betti_with_room(*args, row_capacity=1)  # 1, 4, 16, ... until they fit
    assert (tuple(tight[0]), tuple(tight[1])) == (tuple(roomy[0]), tuple(roomy[1])), name
    for cap in (0, -3):  # no room asked for: it still starts from one row, and ends
        b0, b1, _ = _betti_with_room(*args, row_capacity=cap)
        assert (tuple(b0), tuple(b1)) == (tuple(roomy[0]), tuple(roomy[1])), (name, cap)
