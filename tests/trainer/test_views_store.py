"""The registered view store: build, load, coverage, K views per bucket, stale cache."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.errors import DataError
from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, write_session
from trainer.tur.config import TurConfig
from trainer.tur.transform import apply, invert, rotation_angle_deg, translation_m
from trainer.views.build import ViewStoreConfig, build_views, check_current
from trainer.views.store import StaleViewStoreError, StoreSettings, ViewStore, default_store_dir

GRID = ActionGrid()
PATCH = [GRID.index(y, p) for y in range(5) for p in range(3, 7)]  # 20 of the 200 buckets
DOUBLED = PATCH[::4]  # these buckets get a second capture
CAM = PinholeCamera(stride=4)


def patch_poses() -> list[tuple[int, int]]:
    poses = [GRID.centre_ticks(a) for a in PATCH]
    poses += [(y + 15, p - 12) for y, p in (GRID.centre_ticks(a) for a in DOUBLED)]
    return poses


@pytest.fixture(scope="module")
def scene() -> SyntheticRig:
    return SyntheticRig(block_with_hole(), camera=CAM)


@pytest.fixture(scope="module")
def recording(
    tmp_path_factory: pytest.TempPathFactory, scene: SyntheticRig
) -> tuple[Path, list[np.ndarray]]:
    root = tmp_path_factory.mktemp("rec")
    errors = write_session(
        root / "block" / "s1",
        scene,
        patch_poses(),
        np.random.default_rng(4),
        max_error_deg=3.0,
        max_error_m=0.003,
        captures_per_segment=10,
    )
    return root, errors


def copy_recording(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def test_build_and_load(recording: tuple[Path, list[np.ndarray]], tmp_path: Path) -> None:
    root, errors = recording
    cfg = ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "store")
    report = build_views(cfg)
    (b,) = report.objects
    assert b.status == "built" and b.n_views == len(PATCH)
    store = ViewStore.open(tmp_path / "store")
    assert store.objects == ["block"]
    views = store.views("block")
    assert views.actions == tuple(sorted(PATCH))
    assert views.valid.sum() == len(PATCH) and views.valid[PATCH].all()
    # empty buckets: reported, masked, never filled
    assert len(views.coverage.empty_actions) == 200 - len(PATCH)
    assert set(views.coverage.empty_actions).isdisjoint(PATCH)
    with pytest.raises(DataError, match="empty bucket"):
        views.views_of(0)
    assert views.extra_clouds == {}
    assert views.config.voxel_size_m == TurConfig().union.voxel_size_m
    assert views.config.registration_mode == "global"
    assert views.registration.n_views == len(PATCH) and views.n_fallback == 0
    # representatives are the captures at the bucket centres (the first 20 captures)
    for a in PATCH:
        assert views.capture_indices[a] == [PATCH.index(a)]
        (info,) = views.info[a]
        assert (info.yaw_ticks, info.pitch_ticks) == GRID.centre_ticks(a)
        assert views.clouds[a].dtype == np.float32 and views.clouds[a].shape[1] == 3
        assert info.n_points == len(views.clouds[a])
    # registered: any two views line up far better than the kinematic transforms do
    worst_kin, worst_reg = 0.0, 0.0
    for a in PATCH:
        for c in PATCH:
            ea, ec = errors[PATCH.index(a)], errors[PATCH.index(c)]
            worst_kin = max(worst_kin, rotation_angle_deg(ea @ invert(ec)))
            Xa, Xc = views.info[a][0].correction, views.info[c][0].correction
            D = (Xa @ ea) @ invert(Xc @ ec)
            worst_reg = max(worst_reg, rotation_angle_deg(D))
            assert translation_m(D) < 0.002
    assert worst_kin > 3.0 and worst_reg < 1.5
    # the union of two views is a concatenation, in the object frame
    a, c = PATCH[0], PATCH[5]
    np.testing.assert_array_equal(
        views.union([a, c]), np.concatenate([views.clouds[a], views.clouds[c]])
    )
    obj = views.clouds[a].astype(np.float64)
    assert np.abs(obj).max() < 0.1  # within the crop cube around the object centre
    assert np.abs(obj.mean(axis=0)).max() < 0.05


def test_second_build_is_current_and_cheap(
    recording: tuple[Path, list[np.ndarray]], tmp_path: Path
) -> None:
    root, _ = recording
    cfg = ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "s")
    first = build_views(cfg).objects[0]
    again = build_views(cfg).objects[0]
    assert again.status == "current" and again.content_key == first.content_key
    verified = build_views(
        ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "s", verify_content=True)
    ).objects[0]
    assert verified.status == "current"
    assert check_current(cfg) == {"block": True}
    forced = build_views(
        ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "s", rebuild=True)
    ).objects[0]
    assert forced.status == "rebuilt" and forced.content_key == first.content_key


def test_stale_cache_is_detected_and_rebuilt(
    recording: tuple[Path, list[np.ndarray]], scene: SyntheticRig, tmp_path: Path
) -> None:
    root = copy_recording(recording[0], tmp_path / "rec")
    cfg = ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "s")
    old = build_views(cfg).objects[0]
    old_file = ViewStore.open(tmp_path / "s").entry("block").file
    # the recording grows: a new session with one more view
    write_session(
        root / "block" / "s2",
        scene,
        [GRID.centre_ticks(GRID.index(6, 4))],
        np.random.default_rng(8),
    )
    assert check_current(cfg) == {"block": False}
    store = ViewStore.open(tmp_path / "s")
    with pytest.raises(StaleViewStoreError, match="rebuild"):
        store.views("block", expect_content_key="0" * 64)
    new = build_views(cfg).objects[0]
    assert new.status == "rebuilt" and new.content_key != old.content_key
    assert new.n_views == len(PATCH) + 1
    store = ViewStore.open(tmp_path / "s")
    assert not (tmp_path / "s" / old_file).exists()
    with pytest.raises(StaleViewStoreError):
        store.views("block", expect_content_key=old.content_key)
    assert store.views("block", expect_content_key=new.content_key).valid.sum() == 21
    # other settings are another key, too
    coarse = ViewStoreConfig(
        recordings=(root,),
        store_dir=tmp_path / "s",
        settings=StoreSettings(tur=TurConfig().with_voxel(0.001)),
    )
    assert build_views(coarse).objects[0].status == "rebuilt"
    assert check_current(cfg) == {"block": False}


def test_k_views_per_bucket(recording: tuple[Path, list[np.ndarray]], tmp_path: Path) -> None:
    root, errors = recording
    cfg = ViewStoreConfig(
        recordings=(root,), store_dir=tmp_path / "s", settings=StoreSettings(views_per_bucket=2)
    )
    views = build_views(cfg).store.views("block")
    assert sorted(views.extra_clouds) == sorted(DOUBLED)
    assert views.registration.n_views == len(PATCH) + len(DOUBLED)
    assert views.n_fallback == views.registration.n_fallback == 0
    for a in DOUBLED:
        assert len(views.views_of(a)) == 2
        assert views.capture_indices[a] == [PATCH.index(a), len(PATCH) + DOUBLED.index(a)]
        assert [i.rank for i in views.info[a]] == [0, 1]
        assert not views.info[a][1].fallback
        # the extra view is registered onto the representative: their true placements agree
        rep, extra = views.info[a]
        D = (rep.correction @ errors[rep.capture_index]) @ invert(
            extra.correction @ errors[extra.capture_index]
        )
        assert rotation_angle_deg(D) < 1.0 and translation_m(D) < 0.0015
    for a in set(PATCH) - set(DOUBLED):
        assert len(views.views_of(a)) == 1


def test_errors(recording: tuple[Path, list[np.ndarray]], tmp_path: Path) -> None:
    root, _ = recording
    with pytest.raises(DataError, match="not a view store"):
        ViewStore.open(tmp_path)
    with pytest.raises(DataError, match="'ghost'"):
        build_views(
            ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "s", objects=("ghost",))
        )
    store = build_views(ViewStoreConfig(recordings=(root,), store_dir=tmp_path / "s")).store
    with pytest.raises(DataError, match="no object 'ghost'"):
        store.views("ghost")
    assert default_store_dir([root]) == root / ".viewstore"
    # the stored clouds are the registered transforms applied to the recorded points
    views = store.views("block")
    a = PATCH[3]
    info = views.info[a][0]
    from recordings.reader import open_session

    (cap,) = [
        c for c in open_session(root / "block" / "s1").captures() if c.index == info.capture_index
    ]
    from trainer.tur.union import voxel_filter

    expected = voxel_filter(apply(info.transform, cap.points_m), views.config.voxel_size_m or 1)
    np.testing.assert_allclose(views.clouds[a], expected, atol=1e-6)
