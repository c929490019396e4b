"""The unit of work: Betti numbers of the unions (a, b) for one view a and a few b.

A task names its views (source spec, object, content key, actions) but carries no
clouds: the worker opens the source itself and keeps the last objects' views in memory,
so consecutive tasks of one object cost one load. Each view also keeps its own edges
once enumerated (:func:`~trainer.topology.views.prepare_view`, on a grid shared by the
object's views), so a union only searches the pairs between its two views.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from trainer.errors import DataError
from trainer.hashtable.db import Entry
from trainer.hashtable.sources import ObjectViewsLike, ViewSourceSpec
from trainer.topology import BettiNumbers, compute_betti
from trainer.topology.views import (
    ViewEdges,
    prepare_view,
    shared_origin,
    union_betti,
    view_betti,
)
from trainer.topology.warmup import warm_up as warm_up_parts

_CACHE_OBJECTS = 2
_views_cache: OrderedDict[tuple[str, str, str], ObjectViewsLike] = OrderedDict()
_ViewKey = tuple[str, str, str, tuple[float, ...], int]


class _PreparedViews:
    """Prepared views, least recently used first, holding at most ``max_bytes`` (thread
    safe: a Dask worker runs tasks in threads)."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self.views: OrderedDict[_ViewKey, ViewEdges] = OrderedDict()
        self.nbytes = 0
        self._lock = threading.Lock()

    def get(self, key: _ViewKey) -> ViewEdges | None:
        with self._lock:
            hit = self.views.get(key)
            if hit is not None:
                self.views.move_to_end(key)
            return hit

    def clear(self) -> None:
        with self._lock:
            self.views.clear()
            self.nbytes = 0

    def put(self, key: _ViewKey, view: ViewEdges) -> None:
        with self._lock:
            if key in self.views:
                return
            self.views[key] = view
            self.nbytes += view.nbytes
            while self.nbytes > self.max_bytes and len(self.views) > 2:  # keep a and b
                _, old = self.views.popitem(last=False)
                self.nbytes -= old.nbytes


# per worker process; a 1280x720 view holds 3-6 MB, so an object's 200 views fit
_prepared = _PreparedViews(2 << 30)
_origins: dict[tuple[str, str, str], tuple[float, float, float]] = {}
_too_big: set[tuple[str, str, str, int]] = set()  # objects whose views do not fit the cache


@dataclass(frozen=True)
class PairTask:
    source: ViewSourceSpec
    object_name: str
    content_key: str
    a: int
    bs: tuple[int, ...]
    radii_m: tuple[float, ...]
    view_cache_bytes: int = 2 << 30  # this worker's memory for prepared views


@dataclass(frozen=True)
class TaskResult:
    task: PairTask
    entries: tuple[Entry, ...]
    load_s: float  # time spent loading views (0 when cached)


def object_views(source: ViewSourceSpec, name: str, content_key: str) -> ObjectViewsLike:
    """The views of an object, from this process's cache or the source."""
    key = (source.key, name, content_key)
    hit = _views_cache.get(key)
    if hit is not None:
        _views_cache.move_to_end(key)
        return hit
    views = source.open().views(name)
    if views.content_key != content_key:
        raise DataError(
            f"{source.describe()}: the views of {name!r} changed during the run (content key "
            f"{views.content_key[:12]}, expected {content_key[:12]}); run nbv-train hash again"
        )
    _views_cache[key] = views
    while len(_views_cache) > _CACHE_OBJECTS:
        _views_cache.popitem(last=False)
    return views


def prepared_view(task: PairTask, views: ObjectViewsLike, action: int) -> ViewEdges | None:
    """View ``action`` of the task's object with its own edges, from this process's cache
    or prepared now (on the grid shared by all the object's views); None when the
    object's views would not all fit in ``task.view_cache_bytes`` (judged by the first
    one prepared: a cache that cycles would cost more than it saves)."""
    obj = (task.source.key, task.object_name, task.content_key)
    key = (*obj, tuple(task.radii_m), action)
    _prepared.max_bytes = task.view_cache_bytes
    hit = _prepared.get(key)
    if hit is not None:
        return hit
    if (*obj, task.view_cache_bytes) in _too_big:
        return None
    origin = _origins.get(obj)
    if origin is None:
        origin = _origins[obj] = shared_origin(list(views.clouds.values()))
    view = prepare_view(views.clouds[action], task.radii_m, origin)
    if 1.25 * view.nbytes * len(views.clouds) > task.view_cache_bytes:
        _too_big.add((*obj, task.view_cache_bytes))
        return None
    _prepared.put(key, view)
    return view


def clear_caches() -> None:
    """Forget the views and prepared views this process holds."""
    _views_cache.clear()
    _prepared.clear()
    _origins.clear()
    _too_big.clear()


def prepare_object_views(
    source: ViewSourceSpec, name: str, content_key: str, radii_m: tuple[float, ...]
) -> float:
    """Prepare every view of an object in this process's cache now (a pool initializer
    for benchmarks, whose samples should see the steady state of a whole table); returns
    the seconds it took."""
    t0 = time.perf_counter()
    views = object_views(source, name, content_key)
    task = PairTask(source, name, content_key, 0, (), tuple(radii_m))
    for action in sorted(views.clouds):
        prepared_view(task, views, action)
    return time.perf_counter() - t0


def pair_betti(task: PairTask, views: ObjectViewsLike, b: int) -> BettiNumbers:
    """Betti numbers of the union of views ``task.a`` and ``b`` (view a alone when
    b == a): from the prepared views, exactly :func:`compute_betti` of the concatenated
    cloud (which is the fallback when a view does not fit the shared grid)."""
    try:
        va = prepared_view(task, views, task.a)
        vb = va if b == task.a or va is None else prepared_view(task, views, b)
    except DataError:
        va = vb = None
    if va is not None and vb is not None:
        return view_betti(va) if b == task.a else union_betti(va, vb)
    ca = views.clouds[task.a]
    cloud = ca if b == task.a else np.concatenate([ca, views.clouds[b]])
    return compute_betti(cloud, task.radii_m)


def compute_task(task: PairTask) -> TaskResult:
    """Evaluate every pair of the task (run in a worker)."""
    t0 = time.perf_counter()
    views = object_views(task.source, task.object_name, task.content_key)
    load_s = time.perf_counter() - t0
    out = []
    for b in task.bs:
        t1 = time.perf_counter()
        betti = pair_betti(task, views, b)
        dt = time.perf_counter() - t1
        out.append(
            Entry(task.object_name, task.a, b, betti.n_points, betti.beta0, betti.beta1, dt)
        )
    return TaskResult(task, tuple(out), load_s)


def warm_up() -> None:
    """Compile (or load from the cache) the kernels a worker calls once in this process:
    :func:`compute_betti` (views that do not fit the shared grid) and the unions of
    prepared views (:func:`pair_betti`)."""
    warm_up_parts(("betti", "views"))
