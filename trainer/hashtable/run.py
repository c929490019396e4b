"""The hash stage: fill a Betti hash table with every view and view pair of some objects.

``run(HashConfig(...))`` opens (or creates) the table, checks it was made with the same
settings and views, lists the entries still missing and computes them on an executor
(serial, local process pool or Dask cluster), committing every ``commit_every`` entries
or ``commit_interval_s`` seconds, so that a kill loses at most the uncommitted batch and
the next run picks up where it stopped.
"""

from __future__ import annotations

import logging
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from trainer.errors import ConfigError, DataError
from trainer.hashtable.db import Entry, HashDB, ObjectRecord, TableSettings
from trainer.hashtable.executor import Executor, make_executor
from trainer.hashtable.sources import ViewSource, ViewSourceSpec
from trainer.hashtable.tasks import PairTask, TaskResult, compute_task, warm_up
from trainer.topology import DEFAULT_RADII_M
from trainer.topology.edges import check_radii

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HashConfig:
    """Settings of one hash run (see the module)."""

    source: ViewSourceSpec  # StoreSource(store_dir) for recordings
    db_path: Path
    objects: tuple[str, ...] | None = None  # None: every object of the source
    radii_m: tuple[float, ...] = DEFAULT_RADII_M
    workers: int | None = None  # local processes; None: every available core
    scheduler: str | None = None  # Dask scheduler address: run on that cluster instead
    pairs_per_task: int = 8
    commit_every: int = 200  # entries
    commit_interval_s: float = 10.0
    replace_stale: bool = False  # drop an object's entries computed from other views
    max_entries: int | None = None  # compute at most this many this run (partial runs)
    sample_seed: int | None = None  # with max_entries: a seeded uniform sample of the missing
    progress: bool = True
    # per worker: memory for the views' own edges (trainer.topology.views); an object
    # whose views do not all fit is evaluated from the concatenated clouds instead
    view_cache_mb: int = 2048

    def __post_init__(self) -> None:
        check_radii(self.radii_m)
        if self.workers is not None and self.workers < 1:
            raise ConfigError(f"workers must be >= 1, got {self.workers}")
        if self.pairs_per_task < 1:
            raise ConfigError(f"pairs_per_task must be >= 1, got {self.pairs_per_task}")
        if self.commit_every < 1:
            raise ConfigError(f"commit_every must be >= 1, got {self.commit_every}")
        if self.max_entries is not None and self.max_entries < 0:
            raise ConfigError(f"max_entries must be >= 0, got {self.max_entries}")
        if self.view_cache_mb < 0:
            raise ConfigError(f"view_cache_mb must be >= 0, got {self.view_cache_mb}")


@dataclass(frozen=True)
class ObjectSummary:
    name: str
    n_actions: int
    n_valid: int
    n_entries: int  # all (a <= b) pairs of valid actions
    n_before: int  # already in the table when the run started
    n_computed: int
    replaced: bool  # stale entries were dropped first


@dataclass(frozen=True)
class HashSummary:
    db_path: Path
    executor: str
    n_workers: int
    objects: tuple[ObjectSummary, ...]
    elapsed_s: float
    compute_s: float  # engine time summed over entries (all workers)
    points_mean: float  # mean cloud size of the computed entries
    complete: bool  # every entry of every object is in the table
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def n_entries(self) -> int:
        return sum(o.n_entries for o in self.objects)

    @property
    def n_before(self) -> int:
        return sum(o.n_before for o in self.objects)

    @property
    def n_computed(self) -> int:
        return sum(o.n_computed for o in self.objects)

    @property
    def evals_per_s(self) -> float:
        return self.n_computed / self.elapsed_s if self.elapsed_s > 0 else 0.0

    def text(self) -> str:
        lines = [
            f"hash table {self.db_path}: {self.n_before + self.n_computed}/{self.n_entries} "
            f"entries ({'complete' if self.complete else 'incomplete'})",
            f"  computed {self.n_computed} in {self.elapsed_s:.1f} s "
            f"({self.evals_per_s:.2f} evaluations/s, {self.executor}); engine time "
            f"{self.compute_s:.1f} s, mean cloud {self.points_mean:.0f} points",
        ]
        for o in self.objects:
            lines.append(
                f"  {o.name}: {o.n_valid}/{o.n_actions} buckets with views, "
                f"{o.n_entries} entries, {o.n_before} present, {o.n_computed} computed"
                + (" (stale entries replaced)" if o.replaced else "")
            )
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


@dataclass
class _Plan:
    record: ObjectRecord
    missing: list[tuple[int, int]]
    n_entries: int
    n_before: int
    replaced: bool


def _object_record(source: ViewSource, name: str) -> ObjectRecord:
    views = source.views(name)
    actions = tuple(sorted(int(a) for a, c in views.clouds.items()))
    return ObjectRecord(
        name=name,
        content_key=views.content_key,
        n_actions=views.grid.n_actions,
        actions=actions,
        voxel_size_m=views.config.voxel_size_m,
        registration_mode=views.config.registration_mode,
        grid=views.grid,
    )


def _tasks(cfg: HashConfig, plan: _Plan, budget: int | None) -> list[PairTask]:
    by_a: dict[int, list[int]] = {}
    for a, b in plan.missing[: budget if budget is not None else None]:
        by_a.setdefault(a, []).append(b)
    out = []
    for a, bs in sorted(by_a.items()):
        for k in range(0, len(bs), cfg.pairs_per_task):
            out.append(
                PairTask(
                    cfg.source,
                    plan.record.name,
                    plan.record.content_key,
                    a,
                    tuple(bs[k : k + cfg.pairs_per_task]),
                    cfg.radii_m,
                    cfg.view_cache_mb << 20,
                )
            )
    return out


def run(cfg: HashConfig, executor: Executor | None = None) -> HashSummary:
    """Fill what is missing in ``cfg.db_path`` (see the module). ``executor`` overrides
    the one ``cfg`` describes (tests)."""
    t_start = time.perf_counter()
    radii = check_radii(cfg.radii_m)
    source = cfg.source.open()
    names = list(cfg.objects) if cfg.objects is not None else list(source.objects)
    unknown = [n for n in names if n not in source.objects]
    if unknown:
        raise DataError(
            f"{cfg.source.describe()} has no object(s) {', '.join(map(repr, unknown))} "
            f"(it has: {', '.join(source.objects) or 'none'})"
        )
    if not names:
        raise DataError(f"{cfg.source.describe()} holds no objects")
    records = [_object_record(source, n) for n in names]
    first = records[0]
    settings = TableSettings(radii, first.voxel_size_m, first.registration_mode)
    for r in records[1:]:
        if (r.voxel_size_m, r.registration_mode) != (first.voxel_size_m, first.registration_mode):
            raise DataError(
                f"objects {first.name!r} and {r.name!r} have views made with other settings "
                f"(voxel {first.voxel_size_m} vs {r.voxel_size_m}, registration "
                f"{first.registration_mode!r} vs {r.registration_mode!r}): one table holds one"
            )

    with HashDB.open(cfg.db_path) as db:
        db.ensure_settings(settings)
        plans = []
        for rec in records:
            replaced = db.ensure_object(rec, replace_stale=cfg.replace_stale)
            have = db.present(rec.name)
            acts = rec.actions
            wanted = [(a, b) for i, a in enumerate(acts) for b in acts[i:]]
            missing = [p for p in wanted if p not in have]
            if cfg.sample_seed is not None:
                rng = random.Random(cfg.sample_seed)
                rng.shuffle(missing)
            plans.append(_Plan(rec, missing, len(wanted), len(wanted) - len(missing), replaced))

        budget = cfg.max_entries
        tasks: list[PairTask] = []
        for plan in plans:
            left = None if budget is None else budget - sum(len(t.bs) for t in tasks)
            if left is not None and left <= 0:
                break
            tasks += _tasks(cfg, plan, left)
        n_todo = sum(len(t.bs) for t in tasks)
        computed = {p.record.name: 0 for p in plans}
        compute_s = 0.0
        points = 0
        notes: list[str] = []

        own = executor is None
        ex = make_executor(cfg.workers, cfg.scheduler) if executor is None else executor
        try:
            if n_todo:
                warm_up()  # compile the kernels once here, so that workers find them cached
            buffer: list[Entry] = []
            last_commit = time.monotonic()
            bar = _progress(n_todo, cfg.progress, ex.description)
            try:
                result: TaskResult
                for result in ex.map_unordered(compute_task, tasks):
                    buffer.extend(result.entries)
                    for e in result.entries:
                        compute_s += e.compute_s
                        points += e.n_points
                    computed[result.task.object_name] += len(result.entries)
                    if bar is not None:
                        bar.update(len(result.entries))
                    now = time.monotonic()
                    due = now - last_commit >= cfg.commit_interval_s
                    if len(buffer) >= cfg.commit_every or due:
                        db.add(buffer)
                        buffer.clear()
                        last_commit = now
            finally:
                if buffer:
                    db.add(buffer)
                if bar is not None:
                    bar.close()
            description, n_workers = ex.description, ex.n_workers
        finally:
            if own:
                ex.close()
        n_done = sum(computed.values())
        if cfg.max_entries is not None and n_done < sum(len(p.missing) for p in plans):
            notes.append(f"stopped after {n_done} entries (max_entries={cfg.max_entries})")
        complete = all(db.count(p.record.name) == p.n_entries for p in plans)

    return HashSummary(
        db_path=cfg.db_path,
        executor=description,
        n_workers=n_workers,
        objects=tuple(
            ObjectSummary(
                p.record.name,
                p.record.n_actions,
                len(p.record.actions),
                p.n_entries,
                p.n_before,
                computed[p.record.name],
                p.replaced,
            )
            for p in plans
        ),
        elapsed_s=time.perf_counter() - t_start,
        compute_s=compute_s,
        points_mean=points / n_done if n_done else 0.0,
        complete=complete,
        notes=tuple(notes),
    )


def _progress(total: int, enabled: bool, what: str) -> Any:
    if not enabled or total == 0:
        return None
    from tqdm import tqdm

    # disable=None: drawn on a terminal only, so logs and pipes stay free of bar redraws
    return tqdm(total=total, unit="eval", desc="betti", dynamic_ncols=True, postfix=what,
                disable=None)
