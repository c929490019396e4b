"""Exactness: the engine equals ripser.py (sparse, float64) on many clouds."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.testing.surfaces import (
    box_with_holes_mesh,
    mesh_cloud,
    sphere_cloud,
    torus_cloud,
    union_of_views,
)
from trainer.topology import compute_betti
from trainer.topology.engine import compute_betti_per_radius
from trainer.topology.reference import ripser_betti, ripser_betti_raw


def _clouds() -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(2024)
    out: list[tuple[str, np.ndarray]] = []
    for k, (spacing, noise) in enumerate([(1e-3, 5e-4), (1.4e-3, 3e-4), (0.8e-3, 6e-4)]):
        out.append((f"torus{k}", torus_cloud(1500, rng, spacing, noise)))
    out.append(("sphere", sphere_cloud(1200, rng, 1.2e-3, 4e-4)))
    box = box_with_holes_mesh(2)
    out.append(("box_holes", mesh_cloud(box, 2000, rng, 1.2e-3, 3e-4)))
    out.append(("box_union", union_of_views(mesh_cloud(box, 2500, rng, 1.3e-3, 3e-4), rng)))
    out.append(("torus_union", union_of_views(torus_cloud(2500, rng, 1.2e-3, 4e-4), rng, 90)))
    out.append(("uniform3d", rng.uniform(0, 0.02, (1500, 3))))
    lattice = np.array([[i, j, k] for i in range(9) for j in range(9) for k in range(3)], float)
    out.append(("lattice_ties", lattice * 0.002))  # lengths equal to the radii: ties
    out.append(("lattice_jitter", lattice * 0.002 + rng.normal(0, 2e-4, lattice.shape)))
    clustered = np.repeat(rng.uniform(0, 0.03, (120, 3)), 5, axis=0)
    out.append(("clusters_dup", clustered + rng.normal(0, 5e-4, clustered.shape)))
    return out


CLOUDS = _clouds()


@pytest.mark.parametrize(("name", "cloud"), CLOUDS, ids=[name for name, _ in CLOUDS])
def test_engine_equals_ripser(name: str, cloud: np.ndarray) -> None:
    got = compute_betti(cloud)
    ref = ripser_betti(cloud)
    assert got == ref, name
    assert compute_betti_per_radius(cloud) == got, name  # no state carried across radii


def test_raw_ripser_agrees_without_ties() -> None:
    rng = np.random.default_rng(7)
    cloud = torus_cloud(1500, rng, 1.1e-3, 4e-4)
    assert ripser_betti_raw(cloud) == compute_betti(cloud)


def test_float32_views_are_evaluated_in_float64() -> None:
    rng = np.random.default_rng(8)
    cloud = torus_cloud(1200, rng).astype(np.float32)
    assert compute_betti(cloud) == ripser_betti(cloud.astype(np.float64))
