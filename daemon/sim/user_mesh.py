"""A user's own mesh file for the simulated rig (``nbv-capture run --sim --mesh``).

Loaded with trimesh (STL, PLY, OBJ, ... : whatever it reads; a scene is merged into one
mesh), converted from the given units to metres and centred on its bounding-box centre
(the canonical object frame of :mod:`daemon.sim.catalogue`). A mesh that is not
watertight is accepted with a warning: it renders fine, but volume-based checks against
it (the coverage ground truth) are less meaningful.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.errors import ConfigError

log = logging.getLogger(__name__)

UNITS_M: dict[str, float] = {"mm": 0.001, "cm": 0.01, "m": 1.0, "in": 0.0254}
MAX_TRIANGLES = 2_000_000  # the ray caster copes; beyond this a mesh is almost surely wrong


def load_user_mesh(path: Path, units: str) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Vertices (V, 3) in metres, centred on the bounding-box centre, and faces (F, 3)."""
    import trimesh

    if units not in UNITS_M:
        raise ConfigError(f"unknown mesh units {units!r}; choose one of {', '.join(UNITS_M)}")
    path = Path(path)
    try:
        mesh: Any = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, ...)
        raise ConfigError(f"cannot read the mesh {path}: {exc}") from exc
    verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64)
    if len(faces) == 0 or len(verts) < 3:
        raise ConfigError(f"the mesh {path} has no triangles (is it a point cloud?)")
    if len(faces) > MAX_TRIANGLES:
        raise ConfigError(f"the mesh {path} has {len(faces):,} triangles, more than "
                          f"{MAX_TRIANGLES:,}; simplify it first")
    if not np.all(np.isfinite(verts)):
        raise ConfigError(f"the mesh {path} has non-finite vertex coordinates")
    verts = verts * UNITS_M[units]
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    if not np.any(hi - lo > 0):
        raise ConfigError(f"the mesh {path} is a single point")
    if not mesh.is_watertight:
        log.warning("event=mesh_not_watertight path=%s (it renders, but it does not enclose "
                    "a volume: coverage against it is still computed, on its surface)", path)
    return verts - (lo + hi) / 2.0, faces
