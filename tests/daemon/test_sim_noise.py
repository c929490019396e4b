"""The D415 noise model on synthetic depth maps (no scene): each effect in isolation."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from daemon.camera.config import NoiseConfig
from daemon.sim.d415_noise import D415NoiseModel, FrameSynthesizer

FX = 920.0
QUIET = NoiseConfig(stereo_shadow=False, dropout_fraction=0.0, flying_pixel_fraction=0.0)


def _flat(z: float, shape: tuple[int, int] = (200, 300)) -> tuple[np.ndarray, np.ndarray]:
    return np.full(shape, z, dtype=np.float32), np.ones(shape, dtype=np.float32)


def test_sigma_formula_numbers() -> None:
    model = D415NoiseModel(NoiseConfig(), FX)
    # sigma_z = z^2 * 0.08 / (920 * 0.055) = 0.532 mm at 0.58 m
    assert float(model.sigma_z_m(0.58)) == pytest.approx(0.58**2 * 0.08 / (FX * 0.055))
    assert float(model.sigma_z_m(0.58)) == pytest.approx(0.000532, rel=1e-2)
    assert model.min_depth_m == pytest.approx(FX * 0.055 / 126)


@pytest.mark.parametrize("z", [0.45, 0.58, 0.9])
def test_depth_std_grows_with_z_squared(z: float) -> None:
    model = D415NoiseModel(QUIET, FX)
    depth, cos = _flat(z)
    unit = 2e-5  # fine units (up to 1.3 m): the spread is the disparity noise alone
    out = model.apply(depth, cos, np.random.default_rng(1), unit).astype(np.float64) * unit
    assert np.all(out > 0)
    assert out.std() == pytest.approx(float(model.sigma_z_m(z)), rel=0.05)
    assert out.mean() == pytest.approx(z, abs=3 * float(model.sigma_z_m(z)) / 100)


def test_quantisation_to_the_depth_unit() -> None:
    model = D415NoiseModel(QUIET, FX)
    depth, cos = _flat(0.58)
    out = model.apply(depth, cos, np.random.default_rng(2), 0.001)
    assert out.dtype == np.uint16
    assert set(np.unique(out)) <= set(range(576, 585))  # whole millimetres around 580
    spread = out.astype(np.float64).std() * 0.001
    assert spread == pytest.approx(model.expected_std_m(0.58, 0.001), rel=0.1)


def test_noise_off_is_exact_rounding() -> None:
    model = D415NoiseModel(NoiseConfig(enabled=False), FX)
    depth, cos = _flat(0.5804)
    depth[0, 0] = np.inf
    out = model.apply(depth, cos, np.random.default_rng(0), 0.001)
    assert out[0, 0] == 0
    assert np.all(out.reshape(-1)[1:] == 580)


def test_beyond_sixteen_bits_of_units_has_no_depth() -> None:
    model = D415NoiseModel(NoiseConfig(enabled=False), FX)
    depth, cos = _flat(0.7, (4, 4))
    assert not model.apply(depth, cos, np.random.default_rng(0), 1e-5).any()  # 70000 units


def test_too_close_has_no_depth() -> None:
    model = D415NoiseModel(QUIET, FX)
    depth, cos = _flat(0.35)  # below f*B/126 = 0.40 m
    assert not model.apply(depth, cos, np.random.default_rng(0), 0.001).any()


def test_stereo_shadow_left_of_a_near_step() -> None:
    """Far background with a near block on the right: the right imager cannot see a
    band of background just left of the block, d_near - d_far pixels wide."""
    model = D415NoiseModel(NoiseConfig(), FX)
    z_far, z_near = 1.2, 0.55
    depth = np.full((10, 400), z_far, dtype=np.float32)
    depth[:, 250:330] = z_near
    mask = model.shadow_mask(depth)
    band = FX * 0.055 * (1 / z_near - 1 / z_far)  # ~50 px
    row = mask[5]
    shadowed = np.flatnonzero(row[60:250]) + 60
    assert shadowed.size == pytest.approx(band, abs=2)
    assert shadowed.max() == 249 and shadowed.min() == pytest.approx(250 - band, abs=2)
    assert not row[250:330].any()  # the near block itself is visible
    assert not row[330:].any()  # right of the block: both imagers see it
    # the left image edge: the right imager does not see the first d(far) columns
    assert row[: int(FX * 0.055 / z_far) - 1].all()
    assert not row[int(FX * 0.055 / z_far) + 2: 100].any()


def test_shadow_makes_missing_pixels() -> None:
    model = D415NoiseModel(NoiseConfig(dropout_fraction=0, flying_pixel_fraction=0), FX)
    depth = np.full((10, 400), 1.2, dtype=np.float32)
    depth[:, 250:330] = 0.55
    out = model.apply(depth, np.ones_like(depth), np.random.default_rng(0), 0.001)
    assert (out[:, 210:245] == 0).all()
    assert (out[:, 250:330] > 0).all()


def test_grazing_incidence_dropout_ramp() -> None:
    model = D415NoiseModel(QUIET, FX)
    depth, _ = _flat(0.6, (100, 1000))
    rng = np.random.default_rng(3)
    for angle, expect in ((60.0, 0.0), (80.0, 0.5), (88.0, 1.0)):
        cos = np.full(depth.shape, math.cos(math.radians(angle)), dtype=np.float32)
        missing = np.mean(model.apply(depth, cos, rng, 0.001) == 0)
        assert missing == pytest.approx(expect, abs=0.03), angle


def test_random_dropout_fraction() -> None:
    model = D415NoiseModel(dataclasses.replace(QUIET, dropout_fraction=0.01), FX)
    depth, cos = _flat(0.6, (300, 1000))
    missing = np.mean(model.apply(depth, cos, np.random.default_rng(4), 0.001) == 0)
    assert missing == pytest.approx(0.01, rel=0.1)


def test_flying_pixels_land_between_foreground_and_background() -> None:
    cfg = dataclasses.replace(QUIET, subpixel_px=0.0, flying_pixel_fraction=0.5)
    model = D415NoiseModel(cfg, FX)
    depth = np.full((400, 400), 0.7, dtype=np.float32)
    depth[100:300, 100:300] = 0.55
    out = model.apply(depth, np.ones_like(depth), np.random.default_rng(5), 0.0001) * 1e-4
    between = (out > 0.56) & (out < 0.69)
    edge_pixels = 4 * 200 - 4  # the block's border ring
    assert between.sum() == pytest.approx(0.5 * edge_pixels, rel=0.15)
    rows, cols = np.nonzero(between)
    on_ring = (np.isin(rows, (100, 299)) & (cols >= 100) & (cols < 300)) | (
        np.isin(cols, (100, 299)) & (rows >= 100) & (rows < 300))
    assert on_ring.all()  # only the foreground's edge pixels fly
    assert np.isclose(out[150:250, 150:250], 0.55, atol=1e-4).all()


def test_seeded_and_reproducible() -> None:
    model = D415NoiseModel(NoiseConfig(), FX)
    depth = np.full((120, 160), 0.8, dtype=np.float32)
    depth[30:90, 60:120] = 0.55
    cos = np.full_like(depth, 0.3)
    a = model.apply(depth, cos, np.random.default_rng(11), 0.001)
    b = model.apply(depth, cos, np.random.default_rng(11), 0.001)
    c = model.apply(depth, cos, np.random.default_rng(12), 0.001)
    np.testing.assert_array_equal(a, b)
    assert (a != c).any()


def test_window_shadow_equals_full_frame_shadow() -> None:
    """The shadow of a window (with the suffix minimum of what lies right of it) is
    exactly that window of the full-frame shadow."""
    model = D415NoiseModel(NoiseConfig(), FX)
    rng = np.random.default_rng(8)
    depth = np.full((30, 500), 1.2, dtype=np.float32)
    depth[:, 400:430] = 0.5  # a static near post right of the window
    depth[5:25, 200:260] = 0.45  # the moving part, inside the window
    depth[rng.random(depth.shape) < 0.05] = np.inf
    full = model.shadow_mask(depth)
    c0, c1 = 150, 300
    right = model.right_positions(depth)
    right_min = right[:, c1:].min(axis=1)
    win = model.shadow_mask(depth[:, c0:c1], u_offset=c0, right_min=right_min)
    np.testing.assert_array_equal(win, full[:, c0:c1])
    assert win.any() and not win.all()


def test_frame_synthesizer_fresh_noise_only_in_the_dynamic_window() -> None:
    model = D415NoiseModel(NoiseConfig(dropout_fraction=0, flying_pixel_fraction=0), FX)
    static, cos = _flat(1.0, (60, 400))
    static[:, 350:370] = 0.6  # a static post: it shadows the wall left of it
    synth = FrameSynthesizer(model, static, cos, 0.0001, seed=1, bank_size=2)
    scene = static.copy()
    scene[20:30, 200:240] = 0.55  # the moving part
    box = (18, 32, 198, 242)
    v0, v1, c0, c1 = synth.window(scene, box)
    reach = FX * 0.055 / 0.55
    assert (v0, v1, c1) == (18, 32, 242) and c0 == pytest.approx(198 - reach, abs=2)
    frames = [synth.frame(scene, cos, box, np.random.default_rng(k)) for k in range(4)]
    outside = np.ones(scene.shape, dtype=bool)
    outside[v0:v1, c0:c1] = False
    for f in frames:
        assert any(np.array_equal(f[outside], b[outside]) for b in synth.bank)
        assert np.all(np.abs(f[20:30, 200:240] * 1e-4 - 0.55) < 0.005)
        # the moving part's shadow on the wall (d_near - d_far wide), inside the window
        band = int(FX * 0.055 * (1 / 0.55 - 1 / 1.0))
        assert (f[20:30, 200 - band + 1:200] == 0).all()
        assert (f[20:30, c0:200 - band - 1] > 0).all()
    assert not np.array_equal(frames[0][v0:v1, c0:c1], frames[1][v0:v1, c0:c1])
    # no moving part: the frame is a bank frame
    assert any(np.array_equal(synth.frame(static, cos, (0, 0, 0, 0),
                                          np.random.default_rng(0)), b) for b in synth.bank)
