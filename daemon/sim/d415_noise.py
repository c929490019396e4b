"""A D415 depth noise model: noise-free render -> z16 frame.

The D415 is an active stereo camera: depth comes from the disparity ``d = f B / z``
between its left imager (the depth origin) and its right imager ``B`` = 55 mm to the
right (+x). Its errors, modelled here in this order (numbers from the camera config,
``[sim.noise]``, defaults in brackets):

1. **Range**: no depth where ``d`` exceeds the disparity search range (126 px: nothing
   closer than ``f B / 126``, 0.40 m at f = 920 px).
2. **Stereo shadow**: a pixel the right imager cannot see gets no depth. Pixel ``u`` at
   disparity ``d(u)`` lands at ``u - d(u)`` in the right image; it is hidden there if a
   pixel to its right lands further left: ``min_{u' > u}(u' - d(u')) < u - d(u) - tol``
   (tol 0.5 px). This gives the D415's invalid band left of every near edge, and the
   band at the image's left edge (``u - d(u) < 0``).
3. **Grazing incidence**: a pixel whose surface is seen at incidence angle ``theta``
   is dropped with probability ramping linearly from 0 at 75 deg to 1 at 85 deg.
4. **Random dropout** of 0.2 % of the valid pixels.
5. **Flying pixels**: 5 % of the foreground pixels next to a depth step of more than
   2 cm get a depth between foreground and background (uniform in 15..85 %).
6. **Depth noise**: Gaussian disparity noise of ``subpixel`` (0.08 px RMS), so
   ``sigma_z = z^2 * subpixel / (f * B)`` to first order (0.53 mm at 0.58 m, f = 920 px).
7. **Quantisation** to the depth unit (1 mm by default): ``z16 = round(z / unit)``;
   with a unit ``q`` the measured spread is ``sqrt(sigma_z^2 + q^2 / 12)``. Depths
   beyond what 16 bits of units hold (65535 units) get no depth.

All randomness comes from the generator passed in (seeded by the caller).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from daemon.camera.config import NoiseConfig


class D415NoiseModel:
    """Applies :class:`NoiseConfig` to renders of a camera with focal length ``fx_px``."""

    def __init__(self, cfg: NoiseConfig, fx_px: float) -> None:
        self.cfg = cfg
        self.fx_px = float(fx_px)
        self.fb = self.fx_px * cfg.baseline_m  # pixel-metres

    def sigma_z_m(self, z_m: float | NDArray[np.floating]) -> NDArray[np.float64]:
        """First-order depth standard deviation at depth ``z_m`` (before quantisation)."""
        z = np.asarray(z_m, dtype=np.float64)
        return np.asarray(z * z * self.cfg.subpixel_px / self.fb)

    def expected_std_m(self, z_m: float, depth_unit_m: float) -> float:
        """Predicted spread of the quantised depth at ``z_m``."""
        s = float(self.sigma_z_m(z_m))
        return math.sqrt(s * s + depth_unit_m * depth_unit_m / 12.0)

    @property
    def min_depth_m(self) -> float:
        return self.fb / self.cfg.max_disparity_px

    def right_positions(self, depth_m: NDArray[np.float32],
                        u_offset: int = 0) -> NDArray[np.float32]:
        """``u - d(u)``: where each pixel lands in the right image (inf: no surface)."""
        hit = np.isfinite(depth_m)
        disp = np.zeros(depth_m.shape, dtype=np.float32)
        np.divide(np.float32(self.fb), depth_m, out=disp, where=hit)
        u = np.arange(u_offset, u_offset + depth_m.shape[1], dtype=np.float32)[None, :]
        return np.where(hit, u - disp, np.float32(np.inf))

    def shadow_mask(self, depth_m: NDArray[np.float32], *, u_offset: int = 0,
                    right_min: NDArray[np.float32] | None = None) -> NDArray[np.bool_]:
        """Pixels the right imager cannot see (stereo occlusion and the left band).

        For a window of a wider image starting at column ``u_offset``, ``right_min``
        gives, per row, the minimum of ``u - d(u)`` over the columns right of it."""
        hit = np.isfinite(depth_m)
        right = self.right_positions(depth_m, u_offset)
        suffix = np.minimum.accumulate(right[:, ::-1], axis=1)[:, ::-1]
        nxt = np.empty_like(right)
        nxt[:, :-1] = suffix[:, 1:]
        nxt[:, -1] = np.inf
        if right_min is not None:
            np.minimum(nxt, right_min[:, None], out=nxt)
        return hit & ((nxt < right - self.cfg.shadow_tolerance_px) | (right < 0))

    def apply(self, depth_m: NDArray[np.float32], cos_incidence: NDArray[np.float32],
              rng: np.random.Generator, depth_unit_m: float, *, u_offset: int = 0,
              right_min: NDArray[np.float32] | None = None) -> NDArray[np.uint16]:
        """A z16 frame (0 = no depth) from a noise-free render (or a window of one:
        see :meth:`shadow_mask` for ``u_offset`` and ``right_min``)."""
        cfg = self.cfg
        z = np.asarray(depth_m, dtype=np.float32)
        if not cfg.enabled:
            return _quantise(z, np.isfinite(z) & (z > 0), depth_unit_m)
        valid = np.isfinite(z) & (z > 0) & (z >= self.min_depth_m)
        if cfg.stereo_shadow:
            valid &= ~self.shadow_mask(z, u_offset=u_offset, right_min=right_min)
        flat_valid = valid.reshape(-1)
        # grazing incidence
        cos_start = math.cos(math.radians(cfg.grazing_start_deg))
        steep = np.flatnonzero(flat_valid & (cos_incidence.reshape(-1) < cos_start))
        if steep.size:
            theta = np.degrees(np.arccos(np.clip(cos_incidence.reshape(-1)[steep], 0.0, 1.0)))
            span = max(cfg.grazing_end_deg - cfg.grazing_start_deg, 1e-6)
            p_drop = np.clip((theta - cfg.grazing_start_deg) / span, 0.0, 1.0)
            flat_valid[steep[rng.random(steep.size) < p_drop]] = False
        # random dropout
        idx = np.flatnonzero(flat_valid)
        n_drop = int(rng.binomial(idx.size, cfg.dropout_fraction)) if idx.size else 0
        if n_drop:
            flat_valid[idx[rng.integers(0, idx.size, n_drop)]] = False
        zf = z.reshape(-1).copy()
        if cfg.flying_pixel_fraction > 0:
            self._flying_pixels(z, valid, zf, rng)
        # disparity noise
        idx = np.flatnonzero(flat_valid)
        disp = np.float32(self.fb) / zf[idx]
        disp += rng.standard_normal(idx.size, dtype=np.float32) * np.float32(cfg.subpixel_px)
        ok = disp > 0
        zf[idx[ok]] = np.float32(self.fb) / disp[ok]
        flat_valid[idx[~ok]] = False
        return _quantise(zf.reshape(z.shape), flat_valid.reshape(z.shape), depth_unit_m)

    def _flying_pixels(self, z: NDArray[np.float32], valid: NDArray[np.bool_],
                       zf: NDArray[np.float32], rng: np.random.Generator) -> None:
        """Move a fraction of foreground edge pixels (in ``zf``, flat) towards their
        background neighbour."""
        thr = np.float32(self.cfg.flying_edge_threshold_m)
        H, W = z.shape
        zz = np.where(np.isfinite(z), z, np.float32(np.inf))
        bg = np.zeros_like(z)
        # a neighbour at least thr farther away (finite) makes the pixel a foreground edge
        for dy, dx in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            nb = np.full_like(zz, np.inf)
            ys = slice(max(dy, 0), H + min(dy, 0))
            xs = slice(max(dx, 0), W + min(dx, 0))
            yd = slice(max(-dy, 0), H + min(-dy, 0))
            xd = slice(max(-dx, 0), W + min(-dx, 0))
            nb[yd, xd] = zz[ys, xs]
            edge = valid & np.isfinite(nb) & (nb - zz > thr) & (bg == 0)
            bg[edge] = nb[edge]
        cand = np.flatnonzero(bg.reshape(-1) > 0)
        if not cand.size:
            return
        pick = cand[rng.random(cand.size) < self.cfg.flying_pixel_fraction]
        frac = rng.uniform(0.15, 0.85, pick.size).astype(np.float32)
        zf[pick] = zf[pick] + frac * (bg.reshape(-1)[pick] - zf[pick])


def _quantise(z: NDArray[np.float32], valid: NDArray[np.bool_],
              depth_unit_m: float) -> NDArray[np.uint16]:
    out = np.zeros(z.shape, dtype=np.uint16)
    q = np.rint(z[valid] / np.float32(depth_unit_m))
    out[valid] = np.where(q <= 65535, q, 0).astype(np.uint16)
    return out


class FrameSynthesizer:
    """Noisy z16 frames of a scene whose static part (stand, background) never moves.

    The static part's noisy frame is drawn from a bank of ``bank_size`` realisations
    made once; only the rectangle where the moving parts are (``Render.dynamic_box``),
    widened to the left by their largest disparity (the farthest their stereo shadow
    reaches), gets fresh noise each frame. The shadow cast into it by static parts to
    its right comes from a precomputed suffix minimum, so shadows are exact. Pixels
    outside the rectangle are static and far outside the crop box: this saves most of
    the per-frame work without changing any cloud.
    """

    def __init__(self, model: D415NoiseModel, static_depth_m: NDArray[np.float32],
                 static_cos: NDArray[np.float32], depth_unit_m: float, *, seed: int,
                 bank_size: int = 4) -> None:
        self.model = model
        self.depth_unit_m = depth_unit_m
        self.bank = [model.apply(static_depth_m, static_cos,
                                 np.random.default_rng([seed, 0x5747, k]), depth_unit_m)
                     for k in range(bank_size)]
        right = model.right_positions(static_depth_m)
        suffix = np.minimum.accumulate(right[:, ::-1], axis=1)[:, ::-1]
        # _right_min[:, c]: min of u - d(u) over static columns >= c (inf past the edge)
        self._right_min = np.concatenate(
            [suffix, np.full((suffix.shape[0], 1), np.inf, dtype=np.float32)], axis=1)

    def window(self, depth_m: NDArray[np.float32],
               box: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
        """The rectangle that gets fresh noise for a render whose moving parts are in
        ``box`` (v0, v1, u0, u1)."""
        v0, v1, u0, u1 = box
        if v1 <= v0 or u1 <= u0:
            return 0, 0, 0, 0
        z = depth_m[v0:v1, u0:u1]
        near = float(np.min(z)) if np.isfinite(z).any() else np.inf
        reach = math.ceil(self.model.fb / near) + 1 if np.isfinite(near) else 0
        return v0, v1, max(0, u0 - reach), u1

    def frame(self, depth_m: NDArray[np.float32], cos_incidence: NDArray[np.float32],
              dynamic_box: tuple[int, int, int, int],
              rng: np.random.Generator) -> NDArray[np.uint16]:
        out = self.bank[int(rng.integers(len(self.bank)))].copy()
        v0, v1, c0, c1 = self.window(depth_m, dynamic_box)
        if v1 > v0 and c1 > c0:
            out[v0:v1, c0:c1] = self.model.apply(
                depth_m[v0:v1, c0:c1], cos_incidence[v0:v1, c0:c1], rng, self.depth_unit_m,
                u_offset=c0, right_min=self._right_min[v0:v1, c1])
        return out
