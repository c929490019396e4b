"""Seeded synthetic clouds for tests and benchmarks: noisy samples of surfaces.

``spacing_m`` sets the density: one point per ``spacing_m**2`` of surface on average (the
object is scaled to the area that ``n_points`` cover). Noise is isotropic Gaussian.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray


def torus_cloud(
    n_points: int,
    rng: np.random.Generator,
    spacing_m: float = 1e-3,
    noise_m: float = 5e-4,
    ratio: float = 3.0,
) -> NDArray[np.float64]:
    """Uniform-area samples of a torus (major / minor radius = ``ratio``)."""
    area = n_points * spacing_m**2
    r = math.sqrt(area / (4 * math.pi**2 * ratio))
    big = ratio * r
    chunks: list[NDArray[np.float64]] = []
    have = 0
    while have < n_points:
        u = rng.uniform(0, 2 * math.pi, n_points)
        v = rng.uniform(0, 2 * math.pi, n_points)
        keep = rng.uniform(0, 1, n_points) < (big + r * np.cos(v)) / (big + r)
        u, v = u[keep], v[keep]
        ring = big + r * np.cos(v)
        chunks.append(np.stack([ring * np.cos(u), ring * np.sin(u), r * np.sin(v)], axis=1))
        have += len(u)
    pts = np.concatenate(chunks)[:n_points]
    return pts + rng.normal(0.0, noise_m, pts.shape)


def sphere_cloud(
    n_points: int, rng: np.random.Generator, spacing_m: float = 1e-3, noise_m: float = 5e-4
) -> NDArray[np.float64]:
    """Uniform samples of a sphere."""
    radius = math.sqrt(n_points * spacing_m**2 / (4 * math.pi))
    d = rng.normal(size=(n_points, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return radius * d + rng.normal(0.0, noise_m, d.shape)


def box_with_holes_mesh(n_holes: int = 2) -> Any:
    """A unit-ish box with ``n_holes`` through holes (trimesh, via manifold3d)."""
    import trimesh.creation as tc

    box = tc.box((1.0, 0.6, 0.3))
    for k in range(n_holes):
        hole = tc.cylinder(radius=0.1, height=1.0, sections=32)
        hole.apply_translation((-0.25 + 0.5 * k / max(n_holes - 1, 1), 0.0, 0.0))
        box = box.difference(hole)
    return box


def mesh_cloud(
    mesh: Any,
    n_points: int,
    rng: np.random.Generator,
    spacing_m: float = 1e-3,
    noise_m: float = 5e-4,
) -> NDArray[np.float64]:
    """Uniform-area samples of a trimesh mesh, scaled so that the density is as asked."""
    import trimesh.sample

    scale = math.sqrt(n_points * spacing_m**2 / float(mesh.area))
    seed = int(rng.integers(0, 2**31 - 1))
    pts, _ = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    pts = np.asarray(pts, dtype=np.float64) * scale
    return pts + rng.normal(0.0, noise_m, pts.shape)


def partial_view(
    points: NDArray[np.float64], direction: NDArray[np.float64], keep_fraction: float = 0.6
) -> NDArray[np.float64]:
    """The points on the side of the centroid facing ``direction`` (a crude partial view):
    the ``keep_fraction`` of points with the largest projection on it."""
    d = np.asarray(direction, dtype=np.float64)
    proj = (points - points.mean(axis=0)) @ (d / np.linalg.norm(d))
    cut = np.quantile(proj, 1.0 - keep_fraction)
    return points[proj >= cut]


def union_of_views(
    surface: NDArray[np.float64],
    rng: np.random.Generator,
    angle_deg: float = 60.0,
    keep_fraction: float = 0.6,
    misalignment_m: float = 3e-4,
) -> NDArray[np.float64]:
    """Two partial views of a sampled surface seen ``angle_deg`` apart, the second
    re-sampled (noise) and shifted by ``misalignment_m`` (registration error), concatenated."""
    a = math.radians(angle_deg)
    v1 = partial_view(surface, np.array([1.0, 0.0, 0.3]), keep_fraction)
    v2 = partial_view(surface, np.array([math.cos(a), math.sin(a), 0.3]), keep_fraction)
    shift = rng.normal(size=3)
    shift *= misalignment_m / np.linalg.norm(shift)
    v2 = v2 + shift + rng.normal(0.0, 2e-4, v2.shape)
    return np.concatenate([v1, v2])
