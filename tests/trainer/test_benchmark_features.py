"""Sign conventions and known answers of the policy's view features."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.benchmark.features import (
    AREA_NAMES,
    DIRECTIONAL_NAMES,
    INCIDENCE_FLOOR,
    action_directions,
    area_features,
    camera_direction,
    directional_features,
    projected_area_m2,
    view_normals,
)


def _patch(n: int = 40, size_m: float = 0.04) -> np.ndarray:
    """A flat square patch in the plane z = 0.01 (object frame), facing +z."""
    u = np.linspace(-size_m / 2, size_m / 2, n)
    x, y = np.meshgrid(u, u)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.01)], axis=1)


def test_camera_direction_points_from_the_object_to_the_camera() -> None:
    grid = ActionGrid(4, 2)
    for a in range(grid.n_actions):
        d = camera_direction(grid, *grid.centre_ticks(a))
        cam = grid.rig.object_from_camera(*grid.centre_ticks(a))[:3, 3]  # camera centre
        assert d @ (cam / np.linalg.norm(cam)) > 0.99
    np.testing.assert_allclose(np.linalg.norm(action_directions(grid), axis=1), 1.0)


def test_normals_face_their_camera_and_a_head_on_patch_is_all_facing() -> None:
    pts = _patch()
    up = np.array([0.0, 0.0, 1.0])
    n = view_normals(pts, up)
    assert np.all(n @ up > 0.99)
    dirs = np.stack([up, -up, np.array([1.0, 0.0, 0.0])])
    f = directional_features(pts, n, dirs, up)
    assert f.shape == (3, len(DIRECTIONAL_NAMES))
    col = {name: i for i, name in enumerate(DIRECTIONAL_NAMES)}
    assert f[0, col["facing_share"]] == pytest.approx(1.0)
    assert f[1, col["facing_share"]] == pytest.approx(0.0)
    assert f[2, col["facing_share"]] == pytest.approx(0.0)  # seen edge-on
    assert f[0, col["side_share"]] == pytest.approx(1.0)  # the patch is on the +z side
    assert f[1, col["side_share"]] == pytest.approx(0.0)
    # seen along z the patch covers its own area; edge-on almost nothing
    assert f[0, col["projected_cm2"]] == pytest.approx(16.0, rel=0.25)
    assert f[2, col["projected_cm2"]] < 0.25 * f[0, col["projected_cm2"]]


def test_projected_area_of_a_square() -> None:
    pts = _patch(200, 0.04)
    assert projected_area_m2(pts, np.array([0.0, 0.0, 1.0]), 0.002) == pytest.approx(
        0.04 * 0.04, rel=0.15)
    assert projected_area_m2(pts[:0], np.array([0.0, 0.0, 1.0])) == 0.0


def test_feature_cache_reuses_only_the_same_key(tmp_path: Path) -> None:
    from trainer.benchmark.data import ObjectViewFeatures, _cached_features

    calls: list[int] = []

    def make() -> ObjectViewFeatures:
        calls.append(1)
        return ObjectViewFeatures({0: np.zeros((1, 3), np.float32)}, {}, {})

    first = _cached_features(tmp_path, "obj", "k1", make)
    again = _cached_features(tmp_path, "obj", "k1", make)
    assert len(calls) == 1 and np.array_equal(first.normals[0], again.normals[0])
    _cached_features(tmp_path, "obj", "k2", make)
    assert len(calls) == 2
    assert [p.name for p in tmp_path.glob("obj.*.pkl")] == ["obj.k2.pkl"]
    (tmp_path / "obj.k2.pkl").write_bytes(b"truncated")
    _cached_features(tmp_path, "obj", "k2", make)  # unreadable: recomputed, not an error
    assert len(calls) == 3
    assert _cached_features(None, "obj", "k2", make) is not None and len(calls) == 4


def test_area_features_weigh_points_by_incidence_and_mirror_the_opposite_side() -> None:
    up = np.array([0.0, 0.0, 1.0])
    n = np.tile(up, (100, 1))
    side = np.array([1.0, 0.0, 0.0])
    dirs = np.stack([up, -up, side])
    col = {name: i for i, name in enumerate(AREA_NAMES)}
    head_on = area_features(n, up, dirs)
    # seen head-on each point stands for one pixel: 100 pixels seen again from +z, the
    # same area is what faces -z (the opposite side's estimate), nothing edge-on
    assert np.expm1(head_on[0, col["log_seen_area"]]) == pytest.approx(100.0)
    assert np.expm1(head_on[0, col["log_opposite_area"]]) == pytest.approx(0.0)
    assert np.expm1(head_on[1, col["log_opposite_area"]]) == pytest.approx(100.0)
    assert head_on[1, col["opposite_area_share"]] == pytest.approx(1.0)
    assert head_on[2, col["log_silhouette_area"]] == pytest.approx(0.0)
    # the same patch seen obliquely (cos 0.5) by its camera: each point stands for twice
    # the area, so the area seen head-on doubles; below the floor the weight saturates
    oblique = np.array([0.0, np.sqrt(0.75), 0.5])
    twice = area_features(n, oblique, dirs)
    assert np.expm1(twice[0, col["log_seen_area"]]) == pytest.approx(200.0)
    grazing = area_features(n, np.array([0.0, 0.995, 0.0999]), dirs)
    assert np.expm1(grazing[0, col["log_seen_area"]]) == pytest.approx(100.0 / INCIDENCE_FLOOR)
    # shares are shares of the known area whatever the weights
    assert twice[0, col["seen_area_share"]] == pytest.approx(1.0)
    # per-point camera directions: half the points seen head-on, half obliquely
    cams = np.concatenate([np.tile(up, (50, 1)), np.tile(oblique, (50, 1))])
    mixed = area_features(n, cams, dirs)
    assert np.expm1(mixed[0, col["log_seen_area"]]) == pytest.approx(50.0 + 100.0)
    assert area_features(n[:0], up, dirs).shape == (3, len(AREA_NAMES))
