"""The hash stage on synthetic views: contents, masks, partial runs and resume, the
local pool and Dask give the same table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trainer.errors import ConfigError, DataError
from trainer.hashtable import HashConfig, HashDB, SerialExecutor, load_tables, run, tasks
from trainer.testing.view_sources import SyntheticSource
from trainer.topology import compute_betti
from trainer.topology.reference import ripser_betti
from trainer.topology.views import prepare_view

SOURCE = SyntheticSource(
    objects=("torus", "box"), n_yaw=3, n_pitch=2, points_per_view=450, empty_actions=(4,)
)
N_ENTRIES = 2 * (5 * 6 // 2)  # 5 valid buckets per object: 15 pairs a <= b each


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("hash") / "serial.sqlite"
    summary = run(HashConfig(SOURCE, path, workers=1, progress=False))
    assert summary.complete and summary.n_computed == N_ENTRIES and summary.n_before == 0
    return path


def _same_tables(p: Path, q: Path) -> None:
    a, b = load_tables(p), load_tables(q)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k].betti, b[k].betti)
        np.testing.assert_array_equal(a[k].valid, b[k].valid)


def test_entries_are_the_betti_numbers_of_the_unions(serial_table: Path) -> None:
    tables = load_tables(serial_table)
    views = SOURCE.open().views("box")
    t = tables["box"]
    assert not t.valid[4] and t.valid.sum() == 5
    assert (t.betti[4] == -1).all() and (t.betti[:, 4] == -1).all()
    known = np.delete(np.delete(t.betti, 4, axis=0), 4, axis=1)
    assert (known >= 0).all()
    for a, b in [(0, 0), (0, 5), (2, 3)]:
        cloud = np.concatenate([views.clouds[a], views.clouds[b]]) if a != b else views.clouds[a]
        want = compute_betti(cloud)
        np.testing.assert_array_equal(t.betti[a, b, :, 0], want.beta0)
        np.testing.assert_array_equal(t.betti[b, a, :, 1], want.beta1)
    ref = ripser_betti(np.concatenate([views.clouds[1], views.clouds[3]]))
    np.testing.assert_array_equal(t.betti[1, 3, :, 1], ref.beta1)
    with HashDB.open(serial_table, readonly=True) as db:
        e = next(db.entries("box"))
        assert e.n_points == len(views.clouds[e.a]) and e.compute_s > 0


def test_partial_runs_resume_and_finish(serial_table: Path, tmp_path: Path) -> None:
    path = tmp_path / "partial.sqlite"
    cfg = HashConfig(SOURCE, path, workers=1, progress=False, max_entries=7, commit_every=3)
    first = run(cfg)
    assert first.n_computed == 7 and not first.complete and first.notes
    second = run(HashConfig(SOURCE, path, objects=("box",), workers=1, progress=False))
    assert second.n_before + second.n_computed == N_ENTRIES // 2
    third = run(HashConfig(SOURCE, path, workers=1, progress=False))
    assert third.complete and third.n_before + third.n_computed == N_ENTRIES
    assert third.n_computed == N_ENTRIES - 7 - second.n_computed
    again = run(HashConfig(SOURCE, path, workers=1, progress=False))
    assert again.n_computed == 0 and again.complete
    _same_tables(serial_table, path)


def test_local_pool_gives_the_same_table(serial_table: Path, tmp_path: Path) -> None:
    path = tmp_path / "pool.sqlite"
    summary = run(HashConfig(SOURCE, path, workers=2, progress=False, pairs_per_task=4))
    assert summary.complete and "pool" in summary.executor and summary.n_workers == 2
    _same_tables(serial_table, path)


def test_dask_cluster_gives_the_same_table(serial_table: Path, tmp_path: Path) -> None:
    from distributed import LocalCluster

    path = tmp_path / "dask.sqlite"
    with LocalCluster(
        n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
    ) as cluster:
        summary = run(
            HashConfig(
                SOURCE, path, scheduler=cluster.scheduler_address, progress=False, pairs_per_task=3
            )
        )
    assert summary.complete and "Dask" in summary.executor
    _same_tables(serial_table, path)


def test_other_radii_or_views_are_refused(serial_table: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="radii"):
        run(HashConfig(SOURCE, serial_table, radii_m=(0.002, 0.004), progress=False))
    other = SyntheticSource(
        objects=("torus", "box"), n_yaw=3, n_pitch=2, points_per_view=450, seed=9
    )
    with pytest.raises(DataError, match="content key"):
        run(HashConfig(other, serial_table, progress=False), executor=SerialExecutor())
    with pytest.raises(DataError, match="no object"):
        run(HashConfig(SOURCE, tmp_path / "x.sqlite", objects=("cup",), progress=False))


def test_without_the_view_cache_the_table_is_the_same(serial_table: Path, tmp_path: Path) -> None:
    # view_cache_mb=0: no object's views fit, every union from the concatenated clouds
    tasks.clear_caches()
    other = tmp_path / "nocache.sqlite"
    run(HashConfig(SOURCE, other, workers=1, progress=False, view_cache_mb=0))
    assert not tasks._prepared.views  # nothing was cached
    _same_tables(serial_table, other)
    with pytest.raises(ConfigError, match="view_cache_mb"):
        HashConfig(SOURCE, other, view_cache_mb=-1)


def test_the_prepared_view_cache_drops_the_least_recently_used() -> None:
    rng = np.random.default_rng(0)
    views = [prepare_view(rng.uniform(0, 0.01, (200, 3)), (0.002, 0.004), (0.0, 0.0, 0.0))
             for _ in range(4)]
    cache = tasks._PreparedViews(max_bytes=3 * views[0].nbytes)
    keys = [("s", "o", "c", (0.002, 0.004), k) for k in range(4)]
    for k in range(3):
        cache.put(keys[k], views[k])
    assert cache.get(keys[0]) is views[0]  # now the most recent
    cache.put(keys[3], views[3])
    assert cache.get(keys[1]) is None and cache.get(keys[0]) is views[0]
    assert cache.nbytes == sum(v.nbytes for v in cache.views.values()) <= cache.max_bytes
