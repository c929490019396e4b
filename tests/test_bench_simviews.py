"""bench/simviews.py: seeded simulated views, their cache and its key (two small renders)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bench.simviews import SimViewsConfig, cache_key, cache_path, load_views, render
from daemon.camera.config import DEFAULT_CONFIG_PATH

CFG = SimViewsConfig("bunny", n_yaw=4, n_pitch=2, actions=(5, 0), seed=3)


def test_views_are_cached_and_reproducible(tmp_path: Path) -> None:
    own = cache_path(CFG, tmp_path).name
    stale = tmp_path / own.replace(own.split("-")[-2], "0badc0de")  # older source code
    other = tmp_path / own.replace(own.split("-")[-1], "0123456789abcdef.npz")  # other config
    other_grid = tmp_path / own.replace("-4x2-", "-5x2-").replace(own.split("-")[-2], "0badc0de")
    for p in (stale, other, other_grid):
        p.write_bytes(b"")
    first = load_views(CFG, cache_dir=tmp_path, progress=False)
    assert not first.cache_hit
    assert first.cache_path is not None and first.cache_path.is_file()
    assert first.cache_path.parent == tmp_path
    assert not stale.exists() and other.exists() and other_grid.exists()
    assert sorted(first.clouds) == [0, 5]  # both buckets see the bunny

    again = load_views(CFG, cache_dir=tmp_path, progress=False)
    assert again.cache_hit and again.cache_path == first.cache_path
    assert again.raw_points == first.raw_points and again.camera == first.camera
    fresh, raw, _ = render(CFG, progress=False)  # same seed: the same noise, bit for bit
    assert raw == first.raw_points
    for a, cloud in first.clouds.items():
        assert cloud.dtype == np.float32 and cloud.shape[1] == 3
        assert np.isfinite(cloud).all()
        np.testing.assert_array_equal(again.clouds[a], cloud)
        np.testing.assert_array_equal(fresh[a], cloud)
        # object frame: the crop cube (+-0.1 m about the object centre) bounds every point
        assert np.linalg.norm(cloud, axis=1).max() <= 0.1 * math.sqrt(3) + 1e-3
        # the 0.5 mm voxel filter leaves at most one point per voxel, none added
        keys = np.floor(cloud.astype(np.float64) / 0.0005).astype(np.int64)
        assert len(np.unique(keys, axis=0)) == len(cloud) <= first.raw_points[a]
    assert "cache hit" in again.describe() and "rendered" in first.describe()


def test_cache_key_names_what_decides_the_views(tmp_path: Path) -> None:
    base = cache_key(CFG)
    assert cache_key(dataclasses.replace(CFG, actions=(0, 5))) == base  # same action set
    assert cache_key(dataclasses.replace(CFG, camera_config=DEFAULT_CONFIG_PATH)) == base
    others = [
        dataclasses.replace(CFG, seed=4),
        dataclasses.replace(CFG, object_name="gear"),
        dataclasses.replace(CFG, placement="kinematic"),
        dataclasses.replace(CFG, actions=(0,)),
        dataclasses.replace(CFG, n_yaw=5),
        dataclasses.replace(CFG, camera_config=DEFAULT_CONFIG_PATH.with_name("d415-848x480.toml")),
    ]
    keys = {cache_key(c) for c in others}
    assert base not in keys and len(keys) == len(others)
    assert cache_path(CFG, tmp_path).name.startswith("simviews-bunny-4x2-2a-")


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="placement"):
        SimViewsConfig(placement="icp")
    with pytest.raises(ValueError, match=r"actions \[8\]"):
        SimViewsConfig(n_yaw=4, n_pitch=2, actions=(0, 8))
