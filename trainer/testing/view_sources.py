"""Synthetic view sources for tests and benchmarks (no recordings needed).

Each object is a noisy surface (torus or box with holes); the view of action ``a`` is the
part of an independent sample of that surface facing the bucket's viewing direction
(from :class:`~trainer.actions.ActionGrid`), like a registered depth view. Everything is
seeded by (seed, object, action), so any worker regenerates the same views.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.errors import DataError
from trainer.hashtable.sources import ViewSource
from trainer.testing.surfaces import box_with_holes_mesh, mesh_cloud, torus_cloud


@dataclass(frozen=True)
class SyntheticViewConfig:
    voxel_size_m: float | None = None
    registration_mode: str = "synthetic"


@dataclass(frozen=True)
class SyntheticObjectViews:
    object_name: str
    content_key: str
    grid: ActionGrid
    clouds: dict[int, NDArray[np.float32]]
    config: SyntheticViewConfig | ArrayViewConfig = field(default_factory=SyntheticViewConfig)


@dataclass(frozen=True)
class SyntheticSource:
    """``objects`` name the shapes ("torus...", anything else: a box with two holes)."""

    objects: tuple[str, ...] = ("torus", "box")
    n_yaw: int = 4
    n_pitch: int = 2
    points_per_view: int = 600
    spacing_m: float = 1e-3
    noise_m: float = 4e-4
    view_fraction: float = 0.45  # share of the surface one view sees
    empty_actions: tuple[int, ...] = ()  # buckets left without a view (masked)
    seed: int = 0

    @property
    def key(self) -> str:
        return "synthetic:" + hashlib.sha256(json.dumps(asdict(self)).encode()).hexdigest()[:16]

    def describe(self) -> str:
        return f"synthetic views {self.objects} ({self.n_yaw}x{self.n_pitch} buckets)"

    def open(self) -> ViewSource:
        return _OpenSynthetic(self)

    def object_views(self, name: str) -> SyntheticObjectViews:
        if name not in self.objects:
            raise DataError(f"synthetic source has no object {name!r} (it has {self.objects})")
        grid = ActionGrid(self.n_yaw, self.n_pitch)
        k = self.objects.index(name)
        surface_points = round(self.points_per_view / self.view_fraction)
        clouds: dict[int, NDArray[np.float32]] = {}
        for a in range(grid.n_actions):
            if a in self.empty_actions:
                continue
            rng = np.random.default_rng([self.seed, k, a])
            surf = self._surface(name, surface_points, rng)
            d = grid.view_direction(*grid.centre_ticks(a))
            proj = (surf - surf.mean(axis=0)) @ -d  # facing the camera: against its axis
            keep = np.argsort(proj)[-self.points_per_view :]
            clouds[a] = surf[np.sort(keep)].astype(np.float32)
        key = hashlib.sha256(f"{self.key}/{name}".encode()).hexdigest()
        return SyntheticObjectViews(name, key, grid, clouds)

    def _surface(self, name: str, n: int, rng: np.random.Generator) -> NDArray[np.float64]:
        if name.startswith("torus"):
            return torus_cloud(n, rng, self.spacing_m, self.noise_m)
        return mesh_cloud(_box_mesh(), n, rng, self.spacing_m, self.noise_m)


@lru_cache(maxsize=1)
def _box_mesh() -> Any:
    return box_with_holes_mesh(2)


class _OpenSynthetic:
    def __init__(self, spec: SyntheticSource) -> None:
        self._spec = spec

    @property
    def objects(self) -> list[str]:
        return list(self._spec.objects)

    def views(self, object_name: str) -> SyntheticObjectViews:
        return self._spec.object_views(object_name)


@dataclass(frozen=True)
class ArrayViewConfig:
    voxel_size_m: float | None
    registration_mode: str


@dataclass(frozen=True)
class ArraySource:
    """Views saved with :func:`save_array_views`: one .npz per object (a lightweight
    stand-in for the view store in benchmarks; workers load the file themselves)."""

    paths: tuple[Path, ...]

    @property
    def key(self) -> str:
        return "arrays:" + ",".join(str(Path(p).resolve()) for p in self.paths)

    def describe(self) -> str:
        return f"array views {', '.join(str(p) for p in self.paths)}"

    def open(self) -> ViewSource:
        return _OpenArrays(self)


class _OpenArrays:
    def __init__(self, spec: ArraySource) -> None:
        self._files = {Path(p).name.split(".")[0]: Path(p) for p in spec.paths}

    @property
    def objects(self) -> list[str]:
        return sorted(self._files)

    def views(self, object_name: str) -> SyntheticObjectViews:
        path = self._files.get(object_name)
        if path is None:
            raise DataError(f"no array views of {object_name!r} (have {self.objects})")
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            offsets = z["offsets"]
            points = z["points"]
            actions = z["actions"]
        clouds = unpack_clouds(points, offsets, actions)
        grid = ActionGrid(int(meta["n_yaw"]), int(meta["n_pitch"]))
        cfg = ArrayViewConfig(meta["voxel_size_m"], str(meta["registration_mode"]))
        return SyntheticObjectViews(object_name, str(meta["content_key"]), grid, clouds, cfg)


def pack_clouds(
    clouds: dict[int, NDArray[np.float32]],
) -> tuple[NDArray[np.int32], NDArray[np.int64], NDArray[np.float32]]:
    """(actions, offsets, points): the clouds in increasing action order, concatenated;
    cloud k is ``points[offsets[k]:offsets[k + 1]]`` (inverse: :func:`unpack_clouds`)."""
    actions = np.array(sorted(clouds), dtype=np.int32)
    parts = [np.asarray(clouds[int(a)], dtype=np.float32) for a in actions]
    offsets = np.zeros(len(parts) + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(p) for p in parts])
    points = np.concatenate(parts) if parts else np.zeros((0, 3), np.float32)
    return actions, offsets, points


def unpack_clouds(
    points: NDArray[np.float32], offsets: NDArray[np.int64], actions: NDArray[np.int32]
) -> dict[int, NDArray[np.float32]]:
    """The clouds of :func:`pack_clouds`, by action (views into ``points``)."""
    return {int(a): points[offsets[k] : offsets[k + 1]] for k, a in enumerate(actions)}


def save_array_views(
    path: Path,
    grid: ActionGrid,
    clouds: dict[int, NDArray[np.float32]],
    voxel_size_m: float | None,
    registration_mode: str,
) -> Path:
    """Write one object's views (``path`` named ``<object>.npz``) for :class:`ArraySource`."""
    actions, offsets, points = pack_clouds(clouds)
    digest = hashlib.sha256(points.tobytes() + actions.tobytes()).hexdigest()
    meta = {
        "n_yaw": grid.n_yaw,
        "n_pitch": grid.n_pitch,
        "voxel_size_m": voxel_size_m,
        "registration_mode": registration_mode,
        "content_key": digest,
    }
    np.savez(path, meta=np.array(json.dumps(meta)), points=points, offsets=offsets,
             actions=actions)
    return path
