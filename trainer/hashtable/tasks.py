"""The unit of work: Betti numbers of the unions (a, b) for one view a and a few b.

A task names its views (source spec, object, content key, actions) but carries no
clouds: the worker opens the source itself and keeps the last objects' views in memory,
so consecutive tasks of one object cost one load.
"""

from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from trainer.errors import DataError
from trainer.hashtable.db import Entry
from trainer.hashtable.sources import ObjectViewsLike, ViewSourceSpec
from trainer.topology import compute_betti

_CACHE_OBJECTS = 2
_views_cache: OrderedDict[tuple[str, str, str], ObjectViewsLike] = OrderedDict()


@dataclass(frozen=True)
class PairTask:
    source: ViewSourceSpec
    object_name: str
    content_key: str
    a: int
    bs: tuple[int, ...]
    radii_m: tuple[float, ...]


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


def compute_task(task: PairTask) -> TaskResult:
    """Evaluate every pair of the task (run in a worker)."""
    t0 = time.perf_counter()
    views = object_views(task.source, task.object_name, task.content_key)
    load_s = time.perf_counter() - t0
    ca = views.clouds[task.a]
    out = []
    for b in task.bs:
        cloud = ca if b == task.a else np.concatenate([ca, views.clouds[b]])
        t1 = time.perf_counter()
        betti = compute_betti(cloud, task.radii_m)
        dt = time.perf_counter() - t1
        out.append(
            Entry(task.object_name, task.a, b, betti.n_points, betti.beta0, betti.beta1, dt)
        )
    return TaskResult(task, tuple(out), load_s)


def warm_up() -> None:
    """Compile (or load from the cache) the engine's kernels once in this process."""
    rng = np.random.default_rng(0)
    compute_betti(rng.uniform(0.0, 0.005, (64, 3)))
