"""The object catalogue of the simulated rig: this module re-exports
:mod:`daemon.sim.catalogue` (one module per shape family) for existing importers."""

from __future__ import annotations

from daemon.sim.catalogue import (
    CATALOGUE_VERSION,
    ObjectSpec,
    UnknownObjectError,
    _cached_arrays,
    build_mesh_arrays,
    cache_dir,
    cache_key,
    catalogue,
    families,
    load_mesh,
    mesh_arrays,
    object_names,
    object_spec,
)

__all__ = [
    "CATALOGUE_VERSION",
    "ObjectSpec",
    "UnknownObjectError",
    "_cached_arrays",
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
