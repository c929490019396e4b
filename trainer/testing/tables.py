"""Synthetic Betti tables and view clouds with a known structure (tests, benchmarks).

:func:`synthetic_tables` builds tables whose rewards follow the paper's intuition: a
second view about 60 degrees from the first, at a "good" pitch, adds holes (beta1)
and joins components (beta0); views far apart add components. :func:`planted_tables`
builds a bandit with one clearly best action per state. :func:`synthetic_views` gives
each bucket a cloud: the part of a bumpy sphere facing the camera.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.policy.geometry import angle_matrix_deg, view_directions
from trainer.tables import ObjectTable

DEFAULT_RADII_M = (0.002, 0.003, 0.004)


def synthetic_tables(
    grid: ActionGrid,
    n_objects: int = 3,
    *,
    radii_m: tuple[float, ...] = DEFAULT_RADII_M,
    seed: int = 0,
    invalid_fraction: float = 0.03,
    unknown_pair_fraction: float = 0.01,
) -> dict[str, ObjectTable]:
    """``n_objects`` tables named ``obj0``, ``obj1``, ... (seeded)."""
    rng = np.random.default_rng(seed)
    A, R = grid.n_actions, len(radii_m)
    theta = angle_matrix_deg(grid)
    near = np.exp(-0.5 * ((theta - 60.0) / 20.0) ** 2)  # the sweet spot, symmetric
    far = (theta / 180.0) ** 2
    pitch_j = np.arange(A) % grid.n_pitch
    good_pitch = np.exp(-0.5 * ((pitch_j - 0.3 * grid.n_pitch) / 1.5) ** 2)  # (A,)
    pair_pitch = good_pitch[:, None] + good_pitch[None, :]
    tables: dict[str, ObjectTable] = {}
    for o in range(n_objects):
        scale_r = np.linspace(1.0, 0.5, R)  # fewer components at larger radii
        base0 = rng.uniform(30, 90) * scale_r
        base1 = rng.uniform(5, 25) * scale_r[::-1]
        b0 = np.maximum(1, np.round(base0[None, :] * rng.uniform(0.7, 1.3, (A, 1))))
        b1 = np.maximum(0, np.round(base1[None, :] * rng.uniform(0.6, 1.4, (A, 1))))
        lo0 = np.minimum(b0[:, None, :], b0[None, :, :])
        u0 = np.maximum(b0[:, None, :], b0[None, :, :]) + np.round(
            lo0 * (0.8 * far[..., None] - 0.6 * near[..., None])
        )
        u1 = np.maximum(b1[:, None, :], b1[None, :, :]) + np.round(
            (near * pair_pitch)[..., None] * base1[None, None, :] * rng.uniform(0.8, 1.2)
        )
        betti = np.stack([np.maximum(u0, 1), np.maximum(u1, 0)], axis=-1).astype(np.int32)
        diag = np.arange(A)
        betti[diag, diag, :, 0] = b0
        betti[diag, diag, :, 1] = b1
        unknown = np.triu(rng.random((A, A)) < unknown_pair_fraction, k=1)
        unknown = unknown | unknown.T
        betti[unknown] = -1
        valid = rng.random(A) >= invalid_fraction
        tables[f"obj{o}"] = ObjectTable(f"obj{o}", tuple(radii_m), betti, valid)
    return tables


def planted_tables(
    grid: ActionGrid, n_objects: int = 1, seed: int = 0, gain: float = 4.0
) -> tuple[dict[str, ObjectTable], dict[str, NDArray[np.int64]]]:
    """A bandit with one clearly best action per state: a random pairing of buckets
    (the union is commutative, so the best action of a's partner is a). Returns the
    tables and each object's (A,) best-action array. One radius; alpha = 0.5 gives
    V = (beta1 - beta0) / 2: single views beta0 = 10, a union with the partner
    beta0 = 10 - 2 * gain, any other union beta0 = 14 + noise."""
    rng = np.random.default_rng(seed)
    A = grid.n_actions
    if A % 2:
        raise ValueError(f"planted_tables needs an even number of actions, got {A}")
    tables: dict[str, ObjectTable] = {}
    best: dict[str, NDArray[np.int64]] = {}
    for o in range(n_objects):
        perm = rng.permutation(A)
        partner = np.empty(A, dtype=np.int64)
        partner[perm[0::2]] = perm[1::2]
        partner[perm[1::2]] = perm[0::2]
        b0 = 14 + rng.integers(0, 4, (A, A))
        b0 = np.triu(b0) + np.triu(b0, k=1).T
        b0[np.arange(A), partner] = int(10 - 2 * gain)
        np.fill_diagonal(b0, 10)
        betti = np.zeros((A, A, 1, 2), dtype=np.int32)
        betti[..., 0, 0] = b0
        tables[f"planted{o}"] = ObjectTable(f"planted{o}", (0.003,), betti, np.ones(A, bool))
        best[f"planted{o}"] = partner
    return tables, best


def synthetic_views(
    grid: ActionGrid,
    n_points: int = 3000,
    radius_m: float = 0.05,
    seed: int = 0,
    noise_m: float = 0.0005,
) -> dict[int, NDArray[np.float32]]:
    """Per bucket, the points of a bumpy sphere (object frame) that face the camera."""
    rng = np.random.default_rng(seed)
    n_surface = 8 * n_points
    u = rng.normal(size=(n_surface, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    bumps = rng.normal(size=(6, 3))
    bumps /= np.linalg.norm(bumps, axis=1, keepdims=True)
    r = radius_m * (1.0 + 0.15 * np.exp(-((1.0 - u @ bumps.T) / 0.05)).sum(axis=1))
    surface = u * r[:, None]
    dirs = view_directions(grid)
    views: dict[int, NDArray[np.float32]] = {}
    for a in range(grid.n_actions):
        facing = np.flatnonzero(u @ dirs[a] < -0.3)  # camera looks along +d
        pick = rng.choice(facing, size=min(n_points, facing.size), replace=False)
        pts = surface[pick] + rng.normal(scale=noise_m, size=(pick.size, 3))
        views[a] = pts.astype(np.float32)
    return views
