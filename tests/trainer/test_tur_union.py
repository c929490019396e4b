"""Union of registered views: concatenation, voxel filter (two implementations), outliers."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.errors import ConfigError
from trainer.tur.union import (
    DEFAULT_VOXEL_SIZE_M,
    UnionConfig,
    filter_cloud,
    remove_statistical_outliers,
    union,
    voxel_filter,
    voxel_filter_open3d,
)


def cloud(n: int = 4000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.02, 0.02, (n, 3)).astype(np.float32)


def test_voxel_filter_agrees_with_open3d_on_the_same_grid() -> None:
    pts = cloud().astype(np.float64)
    v = 0.002
    origin = pts.min(axis=0) - v / 2  # open3d anchors its grid there
    ours = voxel_filter(pts, v, origin)
    theirs = voxel_filter_open3d(pts, v)
    assert len(ours) == len(theirs)
    key = lambda a: a[np.lexsort(a.T[::-1])]  # noqa: E731
    np.testing.assert_allclose(key(ours), key(theirs), atol=1e-6)


def test_voxel_filter_invariants() -> None:
    pts = cloud()
    v = 0.001
    out = voxel_filter(pts, v)
    assert out.dtype == np.float32 and out.shape[1] == 3
    assert len(out) <= len(pts)
    # one centroid per occupied voxel, inside that voxel (grid anchored at the origin)
    occupied = {tuple(c) for c in np.floor(pts / v).astype(np.int64)}
    cells = [tuple(c) for c in np.floor(out.astype(np.float64) / v + 1e-9).astype(np.int64)]
    assert len(set(cells)) == len(cells) == len(occupied)
    # every input point is within a voxel diagonal of some output point
    from scipy.spatial import cKDTree

    d, _ = cKDTree(out).query(pts)
    assert d.max() <= np.sqrt(3) * v
    np.testing.assert_array_equal(voxel_filter(pts, v), out)  # deterministic
    assert len(voxel_filter(np.zeros((0, 3)), v)) == 0
    with pytest.raises(ValueError, match="voxel size"):
        voxel_filter(pts, 0.0)


def test_duplicates_merge_and_a_small_voxel_keeps_distinct_points() -> None:
    pts = cloud(500)
    doubled = np.concatenate([pts, pts])
    out = voxel_filter(doubled, 1e-5)
    assert len(out) == len(pts)


def test_union_is_concatenation_by_default() -> None:
    a, b = cloud(100, 1), cloud(50, 2)
    u = union([a, b])
    np.testing.assert_array_equal(u, np.concatenate([a, b]))
    assert union([]).shape == (0, 3)
    filtered = union([a, a], UnionConfig(voxel_size_m=1e-5))
    assert len(filtered) == len(a)


def test_outlier_removal_off_by_default_and_removes_far_points() -> None:
    cfg = UnionConfig()
    assert cfg.outlier_removal is False
    assert cfg.voxel_size_m == DEFAULT_VOXEL_SIZE_M < 0.001
    rng = np.random.default_rng(3)
    dense = rng.normal(0, 0.005, (3000, 3))
    far = rng.uniform(0.05, 0.1, (10, 3))
    pts = np.concatenate([dense, far])
    kept = remove_statistical_outliers(pts, 20, 2.0)
    assert len(kept) < len(pts)
    assert np.abs(kept).max() < 0.05  # every far point is gone
    with_filter = filter_cloud(pts, UnionConfig(voxel_size_m=None, outlier_removal=True))
    np.testing.assert_array_equal(with_filter, kept)
    np.testing.assert_array_equal(
        filter_cloud(pts, UnionConfig(voxel_size_m=None)), pts.astype(np.float32)
    )


def test_config_validation() -> None:
    with pytest.raises(ConfigError, match="voxel_size_m"):
        UnionConfig(voxel_size_m=0.0)
    with pytest.raises(ConfigError, match="outlier_neighbours"):
        UnionConfig(outlier_neighbours=0)
