"""The benchmark's inputs per object: family, Betti table, bucket views, ground truth.

Read from what the pipeline wrote: the recordings (family and ground-truth mesh from
the session metadata and attachments, see ``recordings/FORMAT.md``), the TUR view store
(one registered view per bucket) and the Betti hash table.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import pickle
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.benchmark.features import (
    CloudFeatures,
    action_directions,
    camera_direction,
    cloud_features,
    directional_features,
    view_normals,
)
from trainer.errors import DataError
from trainer.tables import ObjectTable

log = logging.getLogger(__name__)

FAMILY_KEY = "object_family"
UNKNOWN_FAMILY = "unknown"


@dataclass(frozen=True)
class ObjectInfo:
    """What the recordings say about an object."""

    name: str
    family: str
    mesh: tuple[NDArray[np.float64], NDArray[np.int64]] | None  # ground truth, object frame


def read_object_infos(roots: Sequence[Path], objects: Sequence[str] | None = None
                      ) -> dict[str, ObjectInfo]:
    """Family and ground truth of every object recorded under ``roots`` (the first
    readable session of each object)."""
    from recordings.meshio import read_ground_truth
    from recordings.reader import find_sessions, open_session

    out: dict[str, ObjectInfo] = {}
    for root in roots:
        for ref in find_sessions(Path(root)):
            name = ref.object_name
            if name in out or (objects is not None and name not in objects):
                continue
            reader = open_session(ref.session_dir)
            family = reader.meta.extra.get(FAMILY_KEY, UNKNOWN_FAMILY)
            mesh = read_ground_truth(reader.attachments())
            out[name] = ObjectInfo(name, family, mesh)
    return out


@dataclass(frozen=True)
class ObjectViewFeatures:
    """Per bucket view of one object: normals and the (state) features of the view."""

    normals: Mapping[int, NDArray[np.float32]]
    cloud: Mapping[int, CloudFeatures]
    directional: Mapping[int, NDArray[np.float64]]  # action -> (A, len(DIRECTIONAL_NAMES))


@dataclass(frozen=True)
class BenchObject:
    """One object of the benchmark."""

    name: str
    family: str
    table: ObjectTable
    views: Mapping[int, NDArray[np.float32]]  # bucket -> registered view, object frame
    camera_dirs: Mapping[int, NDArray[np.float64]]  # bucket -> camera direction of its view
    mesh: tuple[NDArray[np.float64], NDArray[np.int64]] | None = None
    features: ObjectViewFeatures | None = field(default=None, compare=False)


def view_features(views: Mapping[int, NDArray[np.float32]],
                  camera_dirs: Mapping[int, NDArray[np.float64]],
                  table: ObjectTable, grid: ActionGrid) -> ObjectViewFeatures:
    dirs = action_directions(grid)
    normals: dict[int, NDArray[np.float32]] = {}
    cloud: dict[int, CloudFeatures] = {}
    directional: dict[int, NDArray[np.float64]] = {}
    for a, pts in views.items():
        n = view_normals(pts, camera_dirs[a])
        normals[a] = n
        b = table.observation_betti(a)
        cloud[a] = cloud_features(pts, [int(v) for v in b[:, 0]], [int(v) for v in b[:, 1]])
        directional[a] = directional_features(pts, n, dirs, camera_dirs[a])
    return ObjectViewFeatures(normals, cloud, directional)


#: Part of the feature cache's key: bump when :mod:`trainer.benchmark.features` changes.
FEATURES_VERSION = 2


def _features_key(content_key: str, table: ObjectTable, grid: ActionGrid) -> str:
    h = hashlib.sha256(f"v{FEATURES_VERSION}|{content_key}|{grid.n_yaw}x{grid.n_pitch}|"
                       f"{grid.rig.to_json()}|{table.radii_m}".encode())
    h.update(np.ascontiguousarray(table.betti, dtype=np.int32).tobytes())
    return h.hexdigest()[:16]


def _cached_features(cache_dir: Path | None, name: str, key: str,
                     make: Callable[[], ObjectViewFeatures]) -> ObjectViewFeatures:
    """``make()``, or its result saved earlier under ``cache_dir`` for the same key."""
    if cache_dir is None:
        return make()
    path = cache_dir / f"{name}.{key}.pkl"
    if path.is_file():
        try:
            with path.open("rb") as fh:
                feats = pickle.load(fh)  # written below by this function
            if isinstance(feats, ObjectViewFeatures):
                return feats
        except (OSError, pickle.UnpicklingError, EOFError, AttributeError) as exc:
            log.warning("ignoring unreadable feature cache %s: %s", path, exc)
    feats = make()
    cache_dir.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with tmp.open("wb") as fh:
        pickle.dump(feats, fh)
    tmp.replace(path)
    for old in cache_dir.glob(f"{name}.*.pkl"):  # keep only the current key
        if old != path:
            old.unlink(missing_ok=True)
    return feats


def load_objects(
    recordings: Sequence[Path], store_dir: Path, tables: Mapping[str, ObjectTable],
    objects: Sequence[str] | None = None, *, cache_dir: Path | None = None,
) -> dict[str, BenchObject]:
    """Every object that has a table, views and a recording, with its view features
    (cached under ``cache_dir`` when given, keyed by the views' content key, the table's
    Betti numbers, the grid and :data:`FEATURES_VERSION`)."""
    from trainer.views.store import ViewStore

    infos = read_object_infos(recordings, objects)
    store = ViewStore.open(store_dir)
    names = sorted(set(tables) & set(store.objects) & set(infos))
    if objects is not None:
        missing = sorted(set(objects) - set(names))
        if missing:
            raise DataError(f"objects without table, views or recording: {missing}")
        names = [n for n in names if n in objects]
    out: dict[str, BenchObject] = {}
    for name in names:
        v = store.views(name)
        table = tables[name]
        if table.grid is not None and table.grid != v.grid:
            raise DataError(f"{name}: the hash table's grid ({table.grid.n_yaw} x "
                            f"{table.grid.n_pitch}) is not the view store's ({v.grid.n_yaw} x "
                            f"{v.grid.n_pitch}): rebuild one of them on the same grid")
        grid = table.grid or v.grid
        cams = {a: camera_direction(grid, info[0].yaw_ticks, info[0].pitch_ticks)
                for a, info in v.info.items() if a in v.clouds}
        clouds = {a: c for a, c in v.clouds.items() if a in cams}
        info = infos[name]
        key = _features_key(store.content_key(name), table, grid)
        feats = _cached_features(cache_dir, name, key,
                                 functools.partial(view_features, clouds, cams, table, grid))
        out[name] = BenchObject(name, info.family, table, clouds, cams, info.mesh, feats)
    return out
