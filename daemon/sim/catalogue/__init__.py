"""The object catalogue of the simulated rig.

Meshes with holes, concavities and thin parts, 6 to 12 cm across, in the spirit of the
paper's 3D-printed CAD parts and household objects, grouped in shape families (one module
per family in this package): CAD-like parts built by boolean operations (manifold3d),
tubes swept along curves, smooth level sets, and the Stanford bunny that ships inside
the ``pymeshfix`` wheel (and a deformed copy of it). Every family has at least three
members, so that an evaluation can hold out whole families (the split is the trainer's
business; a recording names its object's family in its metadata).

Object frame conventions (the object frame of :mod:`recordings.rig`): metres, origin at
the centre of the mesh's bounding box, ``-y`` up, ``+z`` towards the camera at the
neutral pose (yaw 2048, pitch 2048). These are the *canonical* meshes; a capture session
mounts the object at a random orientation derived from its name
(:mod:`daemon.sim.mounting`).

Meshes are built deterministically and cached twice: in memory, and on disk under
``$TOPO_NBV_CACHE_DIR`` (default ``$XDG_CACHE_HOME/topo-nbv`` or ``~/.cache/topo-nbv``),
keyed by :data:`CATALOGUE_VERSION` and a hash of every module of this package (an edited
builder never reads a stale mesh), so repeated loads take milliseconds.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from daemon.errors import ConfigError
from daemon.sim.catalogue import (
    bracket,
    frame,
    furniture,
    gear,
    knot,
    lattice,
    organic,
    perforated,
    pipe,
    vessel,
)
from daemon.sim.catalogue._shapes import Builder, ObjectSpec, to_arrays

__all__ = [
    "CATALOGUE_VERSION",
    "ObjectSpec",
    "UnknownObjectError",
    "build_mesh_arrays",
    "cache_dir",
    "cache_key",
    "catalogue",
    "families",
    "load_mesh",
    "mesh_arrays",
    "object_names",
    "object_spec",
]

log = logging.getLogger(__name__)

CATALOGUE_VERSION = 2  # 2: 40 objects in 10 families, ObjectSpec.family


class UnknownObjectError(ConfigError):
    """An object name that is not in the catalogue (the message lists the names)."""


_FAMILY_MODULES = (perforated, bracket, gear, vessel, lattice, knot, organic, furniture,
                   pipe, frame)
_CATALOGUE: tuple[tuple[ObjectSpec, Builder], ...] = tuple(
    entry for module in _FAMILY_MODULES for entry in module.OBJECTS)
_BUILDERS: dict[str, Builder] = {spec.name: b for spec, b in _CATALOGUE}
_SPECS: dict[str, ObjectSpec] = {spec.name: spec for spec, _ in _CATALOGUE}


def catalogue() -> list[ObjectSpec]:
    """All catalogue objects, in a fixed order (family by family)."""
    return [spec for spec, _ in _CATALOGUE]


def families() -> dict[str, list[str]]:
    """Family -> its object names, both in catalogue order."""
    out: dict[str, list[str]] = {}
    for spec in catalogue():
        out.setdefault(spec.family, []).append(spec.name)
    return out


def object_names(held_out: bool | None = None, *, family: str | None = None) -> list[str]:
    """Names, optionally of one ``family``; ``held_out``: the legacy flag (True: only the
    flagged ones, False: only the others)."""
    return [s.name for s in catalogue()
            if (held_out is None or s.held_out == held_out)
            and (family is None or s.family == family)]


def object_spec(name: str) -> ObjectSpec:
    spec = _SPECS.get(name)
    if spec is None:
        raise UnknownObjectError(
            f"unknown object {name!r}; catalogue: {', '.join(object_names())}")
    return spec


def cache_dir() -> Path:
    """Where built meshes are cached on disk."""
    env = os.environ.get("TOPO_NBV_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "topo-nbv"


def build_mesh_arrays(name: str) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Build (no cache) the mesh of ``name``: vertices (V, 3) in metres centred on the
    bounding-box centre, faces (F, 3)."""
    object_spec(name)
    built = _BUILDERS[name]()
    verts, faces = built if isinstance(built, tuple) else to_arrays(built)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    return verts - (lo + hi) / 2.0, faces


@functools.lru_cache(maxsize=1)
def cache_key() -> str:
    """Catalogue version + a hash of every module of this package (the builders)."""
    h = hashlib.sha1(usedforsecurity=False)
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode())
        h.update(path.read_bytes())
    return f"meshes-v{CATALOGUE_VERSION}-{h.hexdigest()[:12]}"


@functools.lru_cache(maxsize=64)
def _cached_arrays(name: str, directory: str) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    path = Path(directory) / cache_key() / f"{name}.npz"
    if path.is_file():
        try:
            with np.load(path) as data:
                return _read_only(data["vertices"], data["faces"])
        except (OSError, KeyError, ValueError):
            log.warning("ignoring unreadable mesh cache %s", path)
    verts64, faces64 = build_mesh_arrays(name)
    verts, faces = verts64.astype(np.float32), faces64.astype(np.int32)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, vertices=verts, faces=faces)
        Path(tmp).replace(path)
    except OSError as exc:  # a read-only cache only costs speed
        log.warning("cannot cache mesh %s in %s: %s", name, path.parent, exc)
    return _read_only(verts, faces)


def _read_only(verts: NDArray[np.float32],
               faces: NDArray[np.int32]) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    verts = np.ascontiguousarray(verts, dtype=np.float32)
    faces = np.ascontiguousarray(faces, dtype=np.int32)
    verts.setflags(write=False)
    faces.setflags(write=False)
    return verts, faces


def mesh_arrays(name: str) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
    """Cached (read-only) vertices float32 (V, 3) in metres and faces int32 (F, 3): the
    canonical mesh."""
    object_spec(name)
    return _cached_arrays(name, str(cache_dir()))


def load_mesh(name: str) -> Any:
    """The catalogue mesh ``name`` as a ``trimesh.Trimesh`` in metres, centred on the
    object centre (a fresh copy: callers may modify it)."""
    import trimesh

    verts, faces = mesh_arrays(name)
    return trimesh.Trimesh(vertices=np.array(verts, dtype=np.float64),
                           faces=np.array(faces, dtype=np.int64), process=False)
