"""Exactness on the catalogue objects' simulated views (the daemon's meshes, TUR's
renderer): the engine equals ripser.py on single views and unions."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.testing.rig import PinholeCamera, SyntheticRig
from trainer.topology import compute_betti
from trainer.topology.reference import ripser_betti
from trainer.tur.transform import apply
from trainer.tur.union import UnionConfig, filter_cloud

GRID = ActionGrid()


def _views(name: str, actions: list[int]) -> list[np.ndarray]:
    from daemon.sim.objects import load_mesh

    scene = SyntheticRig(load_mesh(name), camera=PinholeCamera(stride=4))
    rng = np.random.default_rng(5)
    out = []
    for a in actions:
        yaw, pitch = GRID.centre_ticks(a)
        cam = scene.render(yaw, pitch, rng).astype(np.float64)
        out.append(filter_cloud(apply(scene.rig.object_from_camera(yaw, pitch), cam),
                                UnionConfig()))
    return out


@pytest.mark.parametrize("name", ["mug", "perforated_cube", "torus_knot", "lattice"])
def test_views_and_unions_equal_ripser(name: str) -> None:
    v1, v2 = _views(name, [GRID.index(0, 5), GRID.index(2, 4)])
    union = np.concatenate([v1, v2])
    assert len(v1) > 500 and len(union) > len(v1)
    assert compute_betti(v1) == ripser_betti(v1)
    assert compute_betti(union) == ripser_betti(union)
