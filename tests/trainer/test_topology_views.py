"""Unions of two prepared views (:mod:`trainer.topology.views`): the same edge set, laid
out as the engine expects, and the same Betti numbers as the concatenated cloud."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from tests.trainer.test_topology_edges import _check_layout, _edge_sets
from trainer.errors import ConfigError, DataError
from trainer.testing.surfaces import (
    box_with_holes_mesh,
    mesh_cloud,
    partial_view,
    torus_cloud,
)
from trainer.topology import compute_betti
from trainer.topology.edges import as_points, build_edges
from trainer.topology.reference import ripser_betti
from trainer.topology.views import (
    ViewEdges,
    prepare_view,
    shared_origin,
    union_betti,
    union_edges,
    view_betti,
)

RADII = (0.002, 0.003, 0.004)
SMALL_RADII = (0.0015, 0.002, 0.0025, 0.003)


def _pairs() -> dict[str, tuple[NDArray[np.float64], NDArray[np.float64]]]:
    rng = np.random.default_rng(23)
    torus = torus_cloud(2500, rng, 0.9e-3, 3e-4)
    box = mesh_cloud(box_with_holes_mesh(2), 2500, rng, 1.0e-3, 3e-4)
    t1 = partial_view(torus, np.array([1.0, 0.0, 0.3]))
    t2 = partial_view(torus, np.array([0.5, 0.8, 0.3])) + rng.normal(0, 2e-4, 3)
    b1 = partial_view(box, np.array([0.0, 1.0, 0.2]))
    b2 = partial_view(box, np.array([1.0, 0.2, 0.0]))
    lone = rng.uniform(0, 0.004, (1, 3))
    far = torus + np.array([0.5, 0.0, 0.0])  # no pair between the views
    return {
        "torus_views": (t1, t2),
        "box_views": (b1, b2),
        "same_view_twice": (t1, t1.copy()),  # every point doubled: edges of length 0
        "view_and_one_point": (b1, lone),
        "empty_and_view": (np.empty((0, 3)), t2),
        "far_apart": (torus, far),
    }


PAIRS = _pairs()


def _prepared(
    a: NDArray[np.float64], b: NDArray[np.float64], radii: tuple[float, ...]
) -> tuple[ViewEdges, ViewEdges]:
    origin = shared_origin([a, b])
    return prepare_view(a, radii, origin), prepare_view(b, radii, origin)


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_union_edges_equal_the_concatenated_clouds_edges(name: str) -> None:
    a, b = PAIRS[name]
    va, vb = _prepared(a, b, RADII)
    cloud = as_points(np.concatenate([a, b]))
    got = union_edges(va, vb)
    _check_layout(got, cloud)  # buckets, levels, shortest edge first
    assert _edge_sets(got) == _edge_sets(build_edges(cloud, RADII)), name


@pytest.mark.parametrize("name", sorted(PAIRS))
def test_union_betti_equals_compute_betti_of_the_union(name: str) -> None:
    a, b = PAIRS[name]
    va, vb = _prepared(a, b, RADII)
    cloud = np.concatenate([a, b])
    assert union_betti(va, vb) == compute_betti(cloud, RADII), name
    assert view_betti(va) == compute_betti(a, RADII), name


def test_union_betti_agrees_with_ripser_on_dense_small_radii() -> None:
    a, b = PAIRS["torus_views"]
    va, vb = _prepared(a, b, SMALL_RADII)
    got = union_betti(va, vb)
    assert got == ripser_betti(np.concatenate([a, b]), SMALL_RADII)
    assert max(got.beta1) > 0 and got.n_points == a.shape[0] + b.shape[0]


def test_a_view_can_be_joined_with_many_others() -> None:
    rng = np.random.default_rng(5)
    torus = torus_cloud(2000, rng, 0.9e-3, 3e-4)
    views = [partial_view(torus, rng.normal(size=3)) + rng.normal(0, 1e-4, 3) for _ in range(4)]
    origin = shared_origin(views)
    prepared = [prepare_view(v, RADII, origin) for v in views]
    for i in range(4):
        for j in range(4):
            got = union_betti(prepared[i], prepared[j])
            assert got == compute_betti(np.concatenate([views[i], views[j]]), RADII), (i, j)


def test_a_point_below_the_origin_is_refused_with_both_named() -> None:
    cloud = np.array([[0.0, 0.0, 0.0], [0.001, 0.0, 0.0]])
    with pytest.raises(DataError, match="below the grid origin"):
        prepare_view(cloud, RADII, (0.0005, 0.0, 0.0))


def test_views_prepared_differently_are_not_joined() -> None:
    a, b = PAIRS["torus_views"]
    origin = shared_origin([a, b])
    with pytest.raises(ConfigError, match="prepared differently"):
        union_edges(prepare_view(a, RADII, origin), prepare_view(b, SMALL_RADII, origin))
    lower = (origin[0] - 0.001, origin[1], origin[2])
    with pytest.raises(ConfigError, match="prepared differently"):
        union_edges(prepare_view(a, RADII, origin), prepare_view(b, RADII, lower))


def test_bad_origin_and_bad_cloud_are_refused() -> None:
    a, _ = PAIRS["torus_views"]
    with pytest.raises(ConfigError, match="origin"):
        prepare_view(a, RADII, (0.0, float("nan"), 0.0))
    with pytest.raises(DataError, match="non-finite"):
        prepare_view(np.array([[0.0, np.inf, 0.0]]), RADII, (0.0, 0.0, 0.0))


def test_shared_origin_is_the_minimum_corner() -> None:
    a = np.array([[0.1, 0.2, 0.3], [0.4, -0.1, 0.0]])
    b = np.array([[-0.2, 0.5, 0.1]])
    assert shared_origin([a, b, np.empty((0, 3))]) == (-0.2, -0.1, 0.0)
    assert shared_origin([]) == (0.0, 0.0, 0.0)


def test_a_prepared_view_restores_its_full_edge_set() -> None:
    a, _ = PAIRS["box_views"]
    view = prepare_view(a, RADII, shared_origin([a]))
    got = view.edge_set()
    _check_layout(got, as_points(a))
    assert _edge_sets(got) == _edge_sets(build_edges(as_points(a), RADII))
    assert view.nbytes > got.lo.nbytes
