"""Multi-view registration: global (pose graph / reference) and pairwise modes."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, simulate_views
from trainer.tur.multiview import (
    MultiviewConfig,
    MultiviewReport,
    MultiviewResult,
    ViewInput,
    neighbour_edges,
    register_views,
)
from trainer.tur.registration import RegistrationConfig
from trainer.tur.transform import invert, rotation_angle_deg, translation_m

GRID = ActionGrid()
# a patch of the default grid: yaw buckets 0-4 x pitch buckets 3-6, 18-20 degrees apart
PATCH = [GRID.index(y, p) for y in range(5) for p in range(3, 7)]
REG = RegistrationConfig()


@pytest.fixture(scope="module")
def scene() -> tuple[list[ViewInput], list[np.ndarray]]:
    rig = SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=4))
    poses = [GRID.centre_ticks(a) for a in PATCH]
    return simulate_views(
        rig, poses, np.random.default_rng(11), max_error_deg=3.0, max_error_m=0.003
    )


MODES = {
    "posegraph": MultiviewConfig(),
    "reference": MultiviewConfig(global_method="reference"),
    "pairwise": MultiviewConfig(mode="pairwise"),
}


@pytest.fixture(scope="module")
def results(scene: tuple[list[ViewInput], list[np.ndarray]]) -> dict[str, MultiviewResult]:
    views, _ = scene
    return {name: register_views(views, REG, cfg) for name, cfg in MODES.items()}


def relative_errors(corrections: list[np.ndarray], errors: list[np.ndarray]) -> tuple[float, float]:
    """Worst relative misalignment (deg, m) between any two views after correction."""
    placed = [X @ E for X, E in zip(corrections, errors, strict=True)]
    rot, trans = 0.0, 0.0
    for a in placed:
        for b in placed:
            D = a @ invert(b)
            rot, trans = max(rot, rotation_angle_deg(D)), max(trans, translation_m(D))
    return rot, trans


def test_kinematic_alone_is_misaligned(scene: tuple[list[ViewInput], list[np.ndarray]]) -> None:
    _, errors = scene
    rot, trans = relative_errors([np.eye(4)] * len(errors), errors)
    assert rot > 3.0 and trans > 0.003


@pytest.mark.parametrize("mode", list(MODES))
def test_modes_align_all_views(
    scene: tuple[list[ViewInput], list[np.ndarray]], results: dict[str, MultiviewResult], mode: str
) -> None:
    views, errors = scene
    cfg = MODES[mode]
    result = results[mode]
    assert [v.key for v in result.views] == [v.key for v in views]
    assert result.report.n_fallback == 0, result.report.rejected
    rot, trans = relative_errors([v.correction for v in result.views], errors)
    assert rot < 1.5 and trans < 0.0015, (rot, trans)
    for v in result.views:
        np.testing.assert_allclose(v.transform, v.correction @ v.kinematic)
        assert not v.fallback
        # every view was registered (pairwise: all but the first, which is the anchor)
        assert math.isfinite(v.fitness) or (cfg.mode == "pairwise" and v.key == views[0].key)


def test_posegraph_and_reference_agree(
    scene: tuple[list[ViewInput], list[np.ndarray]], results: dict[str, MultiviewResult]
) -> None:
    views, _ = scene
    a, b = results["posegraph"], results["reference"]
    # the two frames may differ by one common rigid transform (the gauge): compare
    # relative placements of every pair of views
    worst_rot, worst_trans = 0.0, 0.0
    for i in range(len(views)):
        for j in range(len(views)):
            Da = a.views[i].correction @ invert(a.views[j].correction)
            Db = b.views[i].correction @ invert(b.views[j].correction)
            D = Da @ invert(Db)
            worst_rot = max(worst_rot, rotation_angle_deg(D))
            worst_trans = max(worst_trans, translation_m(D))
    assert worst_rot < 1.5 and worst_trans < 0.0015


def test_a_noise_view_falls_back_and_is_reported(
    scene: tuple[list[ViewInput], list[np.ndarray]],
) -> None:
    views, errors = scene
    rng = np.random.default_rng(2)
    bad = views[5]
    h = bad.rig.crop_half_extent_m
    noise = (rng.uniform(-h, h, (3000, 3)) + bad.rig.object_centre_camera_m()).astype(np.float32)
    mixed = [
        *views[:5],
        ViewInput(bad.key, noise, bad.yaw_ticks, bad.pitch_ticks, bad.rig),
        *views[6:],
    ]
    # the reference method is covered by the agreement test; keep this one short
    for cfg in (MODES["posegraph"], MODES["pairwise"]):
        result = register_views(mixed, REG, cfg)
        assert result.report.fallback_keys == (bad.key,), cfg
        assert result.report.n_rejected >= 1
        reg = result.by_key()[bad.key]
        assert reg.fallback and reg.reason
        np.testing.assert_array_equal(reg.correction, np.eye(4))
        others = [v.correction for v in result.views if v.key != bad.key]
        errs = [e for v, e in zip(result.views, errors, strict=True) if v.key != bad.key]
        assert relative_errors(others, errs)[0] < 2.0
        assert MultiviewReport.from_dict(result.report.to_dict()) == result.report


def test_neighbour_edges(scene: tuple[list[ViewInput], list[np.ndarray]]) -> None:
    views, _ = scene
    edges = neighbour_edges(views, 3, 40.0)
    assert all(i < j for i, j in edges) and len(set(edges)) == len(edges)
    degree = np.zeros(len(views), dtype=int)
    for i, j in edges:
        degree[i] += 1
        degree[j] += 1
    assert degree.min() >= 1
    assert len(edges) <= 3 * len(views)
    assert neighbour_edges(views, 3, 1.0) == []
    assert neighbour_edges(views[:1], 3, 40.0) == []


def test_config_and_keys_validated(scene: tuple[list[ViewInput], list[np.ndarray]]) -> None:
    views, _ = scene
    with pytest.raises(ConfigError, match="mode"):
        MultiviewConfig(mode="sideways")
    with pytest.raises(ConfigError, match="global method"):
        MultiviewConfig(global_method="magic")
    with pytest.raises(ConfigError, match="unique"):
        register_views([views[0], views[0]])
    assert register_views([]).views == ()
    single = register_views(views[:1])
    assert single.report.n_fallback == 1  # nothing to register against: kinematic
