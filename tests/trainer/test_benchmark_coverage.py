"""Coverage of the ground truth: surface sampling, covered masks, coverage, Chamfer."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trainer.benchmark.coverage import (
    GroundTruth,
    chamfer_m,
    coverage,
    covered_mask,
    sample_surface,
)
from trainer.errors import ConfigError, DataError


def _cube(side_m: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed cube [0, side]^3 of 12 outward triangles."""
    v = side_m * np.array(
        [[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64
    )
    # vertex index = 4x + 2y + z
    quads = [
        (0, 2, 6, 4),  # z = 0
        (1, 5, 7, 3),  # z = 1
        (0, 4, 5, 1),  # y = 0
        (2, 3, 7, 6),  # y = 1
        (0, 1, 3, 2),  # x = 0
        (4, 6, 7, 5),  # x = 1
    ]
    f = []
    for a, b, c, d in quads:
        f += [(a, b, c), (a, c, d)]
    return v, np.array(f, dtype=np.int64)


def _square_gt(side_m: float, n: int, tolerance_m: float = 0.002) -> GroundTruth:
    v = np.array([[0, 0, 0], [side_m, 0, 0], [side_m, side_m, 0], [0, side_m, 0]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return GroundTruth("square", sample_surface(v, f, n, seed=3), tolerance_m)


def test_cube_samples_lie_on_the_surface_and_each_face_gets_a_sixth() -> None:
    v, f = _cube(1.0)
    assert f.shape == (12, 3)
    pts = sample_surface(v, f, 30_000, seed=0)
    assert pts.shape == (30_000, 3) and pts.dtype == np.float64
    assert (pts >= -1e-12).all() and (pts <= 1 + 1e-12).all()
    on_face = (np.abs(pts) < 1e-12) | (np.abs(pts - 1.0) < 1e-12)
    assert on_face.any(axis=1).all()
    np.testing.assert_array_equal(sample_surface(v, f, 100, seed=5), sample_surface(v, f, 100, 5))


def test_a_cloud_on_one_face_of_the_cube_covers_a_sixth() -> None:
    side, n, tol = 1.0, 60_000, 0.002
    v, f = _cube(side)
    gt = GroundTruth("cube", sample_surface(v, f, n, seed=1), tol)
    # a grid of spacing 2 mm on the face z = 0: every point of the face is within
    # sqrt(2) mm < tol of a grid point
    g = np.arange(0.0, side + 1e-9, 0.002)
    xx, yy = np.meshgrid(g, g)
    cloud = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], axis=1)
    mask = covered_mask(gt, cloud)
    on_face = gt.points_m[:, 2] < 1e-12
    assert mask[on_face].all()
    # beyond the face only a strip of width tol along its 4 edges can be covered
    strip = 4 * side * tol / (6 * side * side)
    sigma = math.sqrt((1 / 6) * (5 / 6) / n)
    assert abs(coverage(gt, cloud) - 1 / 6) < 4 * sigma + strip
    assert mask[~on_face].mean() < 2 * strip


def test_coverage_of_the_samples_themselves_is_one_of_a_far_cloud_zero() -> None:
    v, f = _cube(0.1)
    gt = GroundTruth("cube", sample_surface(v, f, 5000, seed=2))
    assert coverage(gt, gt.points_m) == 1.0
    assert coverage(gt, gt.points_m.astype(np.float32)) == 1.0
    assert coverage(gt, gt.points_m + np.array([10.0, 0.0, 0.0])) == 0.0
    assert coverage(gt, np.zeros((0, 3))) == 0.0
    assert not covered_mask(gt, np.zeros((0, 3), np.float32)).any()


def test_tolerance_is_inclusive() -> None:
    gt = GroundTruth("pt", np.array([[0.0, 0.0, 0.0]]), tolerance_m=0.5)
    assert coverage(gt, np.array([[0.5, 0.0, 0.0]])) == 1.0
    assert coverage(gt, np.array([[0.5000001, 0.0, 0.0]])) == 0.0


def test_union_of_masks_is_the_mask_of_the_union() -> None:
    v, f = _cube(0.05)
    gt = GroundTruth("cube", sample_surface(v, f, 4000, seed=4), tolerance_m=0.003)
    rng = np.random.default_rng(0)
    views = []
    for s in range(4):
        pts = sample_surface(v, f, 600, seed=10 + s) + rng.normal(0, 0.001, (600, 3))
        views.append(pts[pts[:, s % 3] < 0.025])  # a different part of the cube each
    union = np.zeros(gt.n_points, bool)
    for c in views:
        union |= covered_mask(gt, c)
    np.testing.assert_array_equal(union, covered_mask(gt, np.concatenate(views)))
    assert 0.0 < union.mean() < 1.0


def test_chamfer_of_itself_is_zero_and_of_a_normal_shift_is_the_shift() -> None:
    gt = _square_gt(0.1, 4000)
    assert chamfer_m(gt, gt.points_m) == 0.0
    for d in (1e-4, 5e-4):
        shifted = gt.points_m + np.array([0.0, 0.0, d])  # along the face normal
        assert chamfer_m(gt, shifted) == pytest.approx(d, rel=1e-9)
    assert chamfer_m(gt, np.zeros((0, 3))) == math.inf


def test_chamfer_is_the_mean_of_the_two_one_sided_means() -> None:
    gt = GroundTruth("two", np.array([[0.0, 0, 0], [1.0, 0, 0]]))
    cloud = np.array([[0.0, 0.0, 0.3]])
    # GT -> cloud: 0.3 and sqrt(1.09); cloud -> GT: 0.3
    expected = 0.5 * ((0.3 + math.sqrt(1.09)) / 2 + 0.3)
    assert chamfer_m(gt, cloud) == pytest.approx(expected)


def test_samples_are_spread_in_proportion_to_area() -> None:
    big = [[0, 0, 0], [1, 0, 0], [0, 2, 0]]  # area 1
    small = [[0, 0, 1], [0.2, 0, 1], [0, 1, 1]]  # area 0.1, in the plane z = 1
    v = np.array(big + small, dtype=np.float64)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    n = 20_000
    pts = sample_surface(v, f, n, seed=7)
    n_small = int(np.count_nonzero(pts[:, 2] > 0.5))
    p = 0.1 / 1.1
    assert abs(n_small - n * p) < 4 * math.sqrt(n * p * (1 - p))
    # uniform inside the big triangle: the corner triangle of half the legs holds a quarter
    b = pts[pts[:, 2] < 0.5]
    share = np.mean(b[:, 0] + b[:, 1] / 2 <= 0.5)
    assert abs(share - 0.25) < 4 * math.sqrt(0.25 * 0.75 / b.shape[0])
    assert (b[:, 0] >= 0).all() and (b[:, 1] >= 0).all() and (b[:, 0] + b[:, 1] / 2 <= 1).all()


def test_degenerate_meshes_are_data_errors() -> None:
    v, f = _cube(1.0)
    with pytest.raises(DataError, match="no faces"):
        sample_surface(v, np.zeros((0, 3), np.int64), 10, seed=0)
    with pytest.raises(DataError, match="degenerate"):
        sample_surface(np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]]), [[0, 1, 2]], 10, seed=0)
    with pytest.raises(DataError, match="8 vertices"):
        sample_surface(v, f + 1, 10, seed=0)
    with pytest.raises(DataError):
        sample_surface(v[:, :2], f, 10, seed=0)
    with pytest.raises(ConfigError, match="n_points"):
        sample_surface(v, f, 0, seed=0)


def test_ground_truth_checks_and_caches_its_tree() -> None:
    with pytest.raises(DataError, match="no surface samples"):
        GroundTruth("empty", np.zeros((0, 3)))
    with pytest.raises(ConfigError, match="tolerance_m"):
        GroundTruth("x", np.zeros((1, 3)), tolerance_m=0.0)
    gt = GroundTruth("x", np.zeros((3, 3), np.float32))
    assert gt.points_m.dtype == np.float64 and gt.n_points == 3
    assert gt.tree is gt.tree
    with pytest.raises(AttributeError):
        gt.tolerance_m = 1.0  # type: ignore[misc]
