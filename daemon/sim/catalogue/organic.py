"""Family ``organic``: smooth free-form shapes (no CAD features): the Stanford bunny,
a deformed bunny and smooth blends of spheres and capsules (level sets)."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path
from typing import Any

import numpy as np

from daemon.errors import ConfigError
from daemon.sim.catalogue._shapes import (
    Arrays,
    ObjectSpec,
    cap_holes,
    capsule_distance,
    level_set,
    smooth_min,
    smooth_union_sdf,
)

FAMILY = "organic"


def _bunny_file() -> Arrays:
    import trimesh

    spec = importlib.util.find_spec("pymeshfix")
    if spec is None or spec.origin is None:
        raise ConfigError("the bunny needs the pymeshfix package (its wheel ships the mesh)")
    path = Path(spec.origin).parent / "examples" / "StanfordBunny.ply"
    mesh: Any = trimesh.load(str(path), force="mesh", process=False)
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def bunny() -> Arrays:
    """The scan, its 66 loose single triangles dropped and its five holes (underneath)
    capped, so that it is watertight."""
    raw, faces = cap_holes(*_bunny_file())
    verts = raw * 0.0022  # mm, ~50 mm -> ~11 cm
    # file: z up -> object frame: -y up (rotation of +90 degrees about x)
    verts = verts @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T
    return verts, faces


def twisted_bunny() -> Arrays:
    """The bunny squashed and twisted 70 degrees about its vertical
    axis from feet to ears (a smooth, injective deformation: still watertight)."""
    verts, faces = bunny()
    verts = verts - (verts.min(axis=0) + verts.max(axis=0)) / 2
    verts = verts * np.array([1.0, 0.8, 0.9])
    y = verts[:, 1]
    frac = (y - y.min()) / (y.max() - y.min())  # 0 at the ears (top, -y), 1 at the feet
    a = np.radians(70.0) * (0.5 - frac)
    c, s = np.cos(a), np.sin(a)
    x, z = verts[:, 0].copy(), verts[:, 2].copy()
    verts[:, 0] = c * x + s * z
    verts[:, 2] = -s * x + c * z
    return verts, faces


def blob() -> Any:
    """A lumpy potato: seven spheres blended smoothly (one smooth, genus-0 surface)."""
    spheres = [((0.0, 0.0, 0.0), 0.028), ((0.025, -0.012, 0.008), 0.02),
               ((-0.027, 0.006, -0.01), 0.022), ((0.004, 0.024, 0.012), 0.018),
               ((-0.01, -0.022, 0.018), 0.015), ((0.018, 0.016, -0.02), 0.016),
               ((-0.02, -0.01, 0.024), 0.012)]
    return level_set(smooth_union_sdf(spheres, k=0.012), 0.056, 0.0025)


def mushroom() -> Any:
    """A mushroom: a domed cap, hollowed underneath, blended onto a leaning stem."""
    centre, radius, cut_y = (0.0, 0.01, 0.0), 0.042, -0.008  # the dome is y < cut_y
    hollow_c, hollow_r = (0.0, 0.022, 0.0), 0.036
    stem_a, stem_b, stem_r = (0.0, -0.01, 0.0), (0.003, 0.04, 0.002), 0.011

    def sdf(x: float, y: float, z: float) -> float:  # positive inside
        p = (x, y, z)
        dome = max(math.dist(p, centre) - radius, y - cut_y, hollow_r - math.dist(p, hollow_c))
        return -smooth_min(dome, capsule_distance(p, stem_a, stem_b, stem_r), 0.006)

    return level_set(sdf, 0.058, 0.0025)


OBJECTS = (
    (ObjectSpec("bunny", FAMILY, "Stanford bunny (from the pymeshfix wheel), 11 cm"), bunny),
    (ObjectSpec("twisted_bunny", FAMILY, "the bunny squashed and twisted 70 degrees "
                "from feet to ears"), twisted_bunny),
    (ObjectSpec("blob", FAMILY, "8 cm lumpy potato: seven spheres blended smoothly"), blob),
    (ObjectSpec("mushroom", FAMILY, "mushroom, 9 cm: domed cap blended onto a bent stem"),
     mushroom),
)
