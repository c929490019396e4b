"""Betti hash table throughput: evaluations per second for one object's table at the
project's default settings, and the time of the whole table (target: 20,100 entries in
under 30 minutes with the local pool of 2 workers).

Views (``bench/simviews.py``): one per bucket centre of the 20 x 10 grid, a catalogue
object (default the bunny) seen by the simulated D415 at the shipped camera config
(1280 x 720, librealsense defaults, +-0.1 m crop), placed in the object frame with the
simulator's true pose (registration skipped) and filtered with the view store's default
(0.5 mm voxel). Radii 2/3/4 mm. Rendered views are cached (first run ~8 s per object).

A seeded uniform sample of the table's entries is computed through the real hash stage
(``trainer.hashtable.run`` on a ``LocalPoolExecutor``, SQLite commits) after a warm-up run
of a few entries that starts the pool; the numba load/compile and the pool start-up are
timed and reported separately, not in the rate. Each worker enumerates the own edges of
every view once per object (``trainer.topology.views``; lazily in a real run): the pool's
initializer does it before the sample, and its time, measured in this process, is added
to the whole table's time, which is otherwise extrapolated from the rate. For
comparison, the pair-enumeration bound of the same sample (of a seeded subset of
``--bound-unions`` of its unions, 400 by default, when the sample is larger):
``trainer.topology.edges.build_edges`` (every pair within 4 mm with its length and level:
what any exact method must at least enumerate) on each of those unions in this process,
summed, scaled to the table and divided by the workers.

    .venv/bin/python bench/hash_bench.py [--quick] [--object NAME ...| --all-objects]
        [--entries N] [--workers N] [--camera-config FILE] [--placement true|kinematic]
        [--no-cache] [--seed S] [--bound-unions N]

``--quick``: a 5 x 4 grid, 40 entries (seconds; renders its 20 views if not cached).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.machine import describe_machine
from bench.simviews import PLACEMENTS, SimViews, SimViewsConfig, load_views
from trainer.hashtable import HashConfig, HashDB, LocalPoolExecutor, run
from trainer.hashtable.tasks import clear_caches, prepare_object_views, warm_up
from trainer.testing.view_sources import ArraySource, save_array_views
from trainer.topology import DEFAULT_RADII_M
from trainer.topology.edges import as_points, build_edges

TARGET_S = 30 * 60
TABLE_ENTRIES = 20_100  # 200 views + 19,900 pairs
TABLE_VIEWS = 200


@dataclass(frozen=True)
class ObjectResult:
    name: str
    n_entries: int  # the object's whole table at this grid
    full_s: float  # extrapolated whole table, hash stage end to end
    scaled_s: float  # the same scaled to 20,100 entries
    bound_s: float  # pair-enumeration bound of the whole table, per worker


def _load(after_own_run: bool = False) -> str:
    load = os.getloadavg()
    text = ", ".join(f"{v:.2f}" for v in load)
    if after_own_run:
        text += " (includes this bench's previous object: the 1-minute average lags)"
    elif load[0] > 0.5:
        text += (f" (busy: load {load[0]:.1f} on {os.cpu_count()} CPUs before this run, "
                 "so the times below are pessimistic)")
    return text


def _dur(s: float) -> str:
    return f"{s / 60:.1f} min" if s >= 120 else f"{s:.1f} s"


def bound_time(views: SimViews, pairs: list[tuple[int, int]]) -> tuple[float, float]:
    """Sum of build_edges times over the unions (a, b), in this process; and the mean
    number of edges within the largest radius."""
    build_edges(as_points(np.zeros((4, 3))), DEFAULT_RADII_M)  # compiled before timing
    total, edges = 0.0, 0
    for a, b in pairs:
        ca = views.clouds[a]
        cloud = ca if a == b else np.concatenate([ca, views.clouds[b]])
        pts = as_points(cloud)
        t0 = time.perf_counter()
        es = build_edges(pts, DEFAULT_RADII_M)
        total += time.perf_counter() - t0
        edges += es.n_edges
    return total, edges / max(1, len(pairs))


def bench_object(views: SimViews, n_sample: int, workers: int, seed: int,
                 *, after_own_run: bool = False, bound_unions: int = 400) -> ObjectResult:
    name = views.config.object_name
    n_views = len(views.clouds)
    n_total = n_views * (n_views + 1) // 2
    print(views.describe())
    print(f"  load average before: {_load(after_own_run)}")
    with tempfile.TemporaryDirectory() as tmp:
        npz = save_array_views(Path(tmp) / f"{name}.npz", views.grid, views.clouds,
                               views.voxel_size_m, views.registration_mode)
        db = Path(tmp) / "hash.sqlite"
        source = ArraySource((npz,))
        content_key = source.open().views(name).content_key
        # each worker enumerates every view's own edges once per object (lazily, in a
        # real run): timed here in this process, and done by the pool's initializer
        # before the sample, so that the sample sees a whole table's steady state
        prep_args = (source, name, content_key, DEFAULT_RADII_M)
        prep_s = prepare_object_views(*prep_args)
        clear_caches()
        with LocalPoolExecutor(workers, prepare_object_views, prep_args) as pool:
            pool.start_workers()
            n_warm = min(2 * workers, n_total)
            # the pool (forkserver, workers, view loading) starts with these few entries
            warm = run(HashConfig(source, db, max_entries=n_warm, progress=False),
                       executor=pool)
            with HashDB.open(db, readonly=True) as h:
                warm_keys = {(e.a, e.b) for e in h.entries()}
            cfg = HashConfig(source, db, max_entries=min(n_sample, n_total - warm.n_computed),
                             sample_seed=seed, progress=False)
            s = run(cfg, executor=pool)
        with HashDB.open(db, readonly=True) as h:
            sample = [e for e in h.entries() if (e.a, e.b) not in warm_keys]
    print(f"  load average after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")
    if not sample:
        raise SystemExit(f"{name}: no entries computed (the grid has {n_views} views)")
    per_eval = [e.compute_s for e in sample]
    npts = [e.n_points for e in sample]
    rate = s.evals_per_s
    startup_s = warm.elapsed_s - warm.compute_s / warm.n_workers
    print(f"  start-up (not in the rate): pool start + view loading {max(0.0, startup_s):.1f} s "
          f"(warm-up run of {warm.n_computed} entries took {warm.elapsed_s:.1f} s)")
    print(f"  sample: {s.n_computed} of {n_total} entries (seeded uniform), {s.executor}: "
          f"wall {s.elapsed_s:.1f} s -> {rate:.2f} evaluations/s (hash stage end to end)")
    print(f"  union points mean {statistics.fmean(npts):.0f} (min {min(npts)}, max "
          f"{max(npts)}); engine time per evaluation median {statistics.median(per_eval):.3f} "
          f"s, mean {statistics.fmean(per_eval):.3f} s, max {max(per_eval):.3f} s "
          f"(engine-only rate {s.n_workers / statistics.fmean(per_eval):.2f}/s)")
    print(f"  view preparation (own edges of all {n_views} views, once per worker and "
          f"object; in the whole table, not in the rate): {prep_s:.1f} s")
    pairs_s = n_total / rate if rate > 0 else float("inf")
    full_s = prep_s + pairs_s
    scaled_s = prep_s * TABLE_VIEWS / n_views + pairs_s * TABLE_ENTRIES / n_total
    verdict = "met" if scaled_s <= TARGET_S else "NOT met"
    scaled = "" if n_total == TABLE_ENTRIES else f"; scaled to 20,100: {scaled_s / 60:.1f} min"
    print(f"  whole table ({n_total} entries, {s.n_workers} workers): {_dur(full_s)}"
          f"{scaled} -> target {TARGET_S // 60} min: {verdict}")
    # the bound on a seeded subset of the sample (a whole table's would take minutes more)
    pairs = [(e.a, e.b) for e in sample]
    if len(pairs) > bound_unions:
        keep = np.random.default_rng(seed).choice(len(pairs), bound_unions, replace=False)
        pairs = [pairs[k] for k in sorted(keep)]
    b_sum, b_edges = bound_time(views, pairs)
    bound_s = b_sum * n_total / len(pairs) / s.n_workers
    of = "" if len(pairs) == len(sample) else f" of the {len(sample)}"
    print(f"  pair-enumeration bound (build_edges, one process, {len(pairs)}{of} unions, mean "
          f"{b_edges:.0f} edges): {1000 * b_sum / len(pairs):.1f} ms per union -> "
          f"{_dur(bound_s)} for the table on {s.n_workers} workers; hash stage / "
          f"bound {full_s / bound_s:.1f}x")
    return ObjectResult(name, n_total, full_s, scaled_s, bound_s)


def main() -> None:
    from daemon.sim.objects import object_names

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="5x4 grid, 40 entries, seconds")
    ap.add_argument("--object", action="append", default=None, metavar="NAME",
                    help=f"catalogue object (repeatable) [bunny]; one of {object_names()}")
    ap.add_argument("--all-objects", action="store_true", help="every catalogue object")
    ap.add_argument("--entries", type=int, default=None,
                    help="entries to time per object [400; quick 40]")
    ap.add_argument("--workers", type=int, default=2, help="local pool workers [2]")
    ap.add_argument("--camera-config", type=Path, default=None, metavar="FILE",
                    help="camera TOML [firmware_config/camera/d415.toml]")
    ap.add_argument("--placement", choices=PLACEMENTS, default="true",
                    help="view placement: the simulator's true pose or the kinematic "
                         "transform alone [true]")
    ap.add_argument("--no-cache", action="store_true", help="render, do not read/write cache")
    ap.add_argument("--seed", type=int, default=0, help="render noise and entry sample [0]")
    ap.add_argument("--bound-unions", type=int, default=400, metavar="N",
                    help="unions of the sample (a seeded subset) timed for the "
                         "pair-enumeration bound [400]")
    args = ap.parse_args()

    names = object_names() if args.all_objects else (args.object or ["bunny"])
    unknown = [n for n in names if n not in object_names()]
    if unknown:
        ap.error(f"unknown object(s) {unknown}; catalogue: {', '.join(object_names())}")
    if args.camera_config is not None and not args.camera_config.is_file():
        ap.error(f"--camera-config {args.camera_config} is not a file")
    if args.workers < 1:
        ap.error(f"--workers must be >= 1, got {args.workers}")
    if args.bound_unions < 1:
        ap.error(f"--bound-unions must be >= 1, got {args.bound_unions}")
    n_yaw, n_pitch = (5, 4) if args.quick else (20, 10)
    n_sample = args.entries or (40 if args.quick else 400)

    print(describe_machine())
    t0 = time.perf_counter()
    warm_up()
    print(f"numba kernels loaded/compiled in this process: {time.perf_counter() - t0:.2f} s "
          f"(not in the rate; the pool's forkserver does the same once)")
    print(f"radii {DEFAULT_RADII_M} m; {n_sample} sampled entries per object, "
          f"{args.workers} workers")
    results: list[ObjectResult] = []
    for name in names:
        cfg = SimViewsConfig(name, n_yaw, n_pitch, camera_config=args.camera_config,
                             placement=args.placement, seed=args.seed)
        views = load_views(cfg, cache=not args.no_cache)
        results.append(bench_object(views, n_sample, args.workers, args.seed,
                                    after_own_run=bool(results),
                                    bound_unions=args.bound_unions))
    if len(results) > 1:
        print("summary (whole table scaled to 20,100 entries):")
        for r in results:
            print(f"  {r.name:<14} {r.scaled_s / 60:6.1f} min "
                  f"({'met' if r.scaled_s <= TARGET_S else 'NOT met'}), bound "
                  f"{r.bound_s * TABLE_ENTRIES / r.n_entries / 60:5.1f} min")
    if args.quick:
        print("(--quick: a 5x4 grid and 40 entries; the figures are rough)")


if __name__ == "__main__":
    main()
