"""Where the hash stage gets its views: the registered view store, behind a Protocol.

A *source spec* is a small picklable description that any worker (a local process or a
Dask worker on another machine) can ``open()`` itself, so tasks never carry clouds: the
workers load the view store file once per object and keep it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid


class ViewConfigLike(Protocol):
    """The settings the views were made with that the table records."""

    @property
    def voxel_size_m(self) -> float | None: ...

    @property
    def registration_mode(self) -> str: ...


class ObjectViewsLike(Protocol):
    """One object's registered views (``trainer.views.store.ObjectViews`` satisfies it)."""

    @property
    def object_name(self) -> str: ...

    @property
    def content_key(self) -> str: ...

    @property
    def grid(self) -> ActionGrid: ...

    @property
    def clouds(self) -> dict[int, NDArray[np.float32]]: ...

    @property
    def config(self) -> ViewConfigLike: ...


class ViewSource(Protocol):
    """An opened collection of objects' views."""

    @property
    def objects(self) -> list[str]: ...

    def views(self, object_name: str) -> ObjectViewsLike: ...


class ViewSourceSpec(Protocol):
    """Picklable recipe for a :class:`ViewSource`; ``key`` identifies it in caches."""

    @property
    def key(self) -> str: ...

    def describe(self) -> str: ...

    def open(self) -> ViewSource: ...


@dataclass(frozen=True)
class StoreSource:
    """The registered view store directory built by ``nbv-train views build``.

    On a cluster it must be readable at this same path by every worker (shared storage).
    """

    store_dir: Path

    @property
    def key(self) -> str:
        return f"store:{Path(self.store_dir).resolve()}"

    def describe(self) -> str:
        return f"view store {self.store_dir}"

    def open(self) -> ViewSource:
        from trainer.views.store import ViewStore

        return ViewStore.open(Path(self.store_dir))
