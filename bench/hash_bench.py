"""Betti hash table throughput: evaluations per second for one object's table.

Views: the TUR synthetic renderer (a pinhole D415 model, 0.5 mm depth noise) looks at the
block with a hole from the centre of every bucket of the 20 x 10 grid; each view is put
in the object frame with the rig's kinematic transform and voxel-filtered with the view
store's default (0.5 mm). ``--stride 2`` casts every second pixel (8-9k points per view,
the "5-20k after the voxel filter" of a realistic store); ``--stride 1`` is the full
1280 x 720 stream (~33k points per view).

A seeded uniform sample of the 20,100 entries is computed through the real hash stage
(``trainer.hashtable.run``: local process pool, SQLite commits), and the whole table's
time is extrapolated from its rate. ``--quick``: a 5 x 4 grid at stride 4, 40 entries.

    .venv/bin/python bench/hash_bench.py [--quick] [--entries N] [--workers N] [--stride S]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from trainer.actions import ActionGrid
from trainer.hashtable import HashConfig, HashDB, LocalPoolExecutor, run
from trainer.hashtable.synthetic import ArraySource, save_array_views
from trainer.tur.synthetic import PinholeCamera, SyntheticRig, block_with_hole
from trainer.tur.transform import apply
from trainer.tur.union import UnionConfig, filter_cloud

TARGET_S = 30 * 60


def render_views(grid: ActionGrid, stride: int, seed: int) -> dict[int, np.ndarray]:
    scene = SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=stride))
    rng = np.random.default_rng(seed)
    out = {}
    for a in range(grid.n_actions):
        yaw, pitch = grid.centre_ticks(a)
        cam = scene.render(yaw, pitch, rng).astype(np.float64)
        obj = apply(scene.rig.object_from_camera(yaw, pitch), cam)
        cloud = filter_cloud(obj, UnionConfig())
        if len(cloud):
            out[a] = cloud
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="small grid, coarse views, 40 entries")
    ap.add_argument("--entries", type=int, default=None, help="entries to time [default 400]")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--stride", type=int, default=None, help="pixel stride [default 2]")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    grid = ActionGrid(5, 4) if args.quick else ActionGrid()
    stride = args.stride or (4 if args.quick else 2)
    n_sample = args.entries or (40 if args.quick else 400)

    t0 = time.perf_counter()
    clouds = render_views(grid, stride, args.seed)
    t_render = time.perf_counter() - t0
    sizes = sorted(len(c) for c in clouds.values())
    n_views = len(clouds)
    n_total = n_views * (n_views + 1) // 2
    print(f"views: {n_views} of {grid.n_actions} buckets (block with hole, stride {stride}, "
          f"voxel 0.5 mm), points per view min/median/max "
          f"{sizes[0]}/{int(statistics.median(sizes))}/{sizes[-1]}, rendered in {t_render:.1f} s")

    with tempfile.TemporaryDirectory() as tmp:
        npz = save_array_views(Path(tmp) / "block.npz", grid, clouds, 0.0005, "kinematic")
        db = Path(tmp) / "hash.sqlite"
        source = ArraySource((npz,))
        with LocalPoolExecutor(args.workers) as pool:
            # start the pool (forkserver, workers, view loading) with a few entries first
            warm = run(HashConfig(source, db, max_entries=2 * args.workers, progress=False),
                       executor=pool)
            startup_s = warm.elapsed_s
            cfg = HashConfig(
                source, db, max_entries=min(n_sample, n_total - warm.n_computed),
                sample_seed=args.seed, progress=False,
            )
            s = run(cfg, executor=pool)
        with HashDB.open(db, readonly=True) as h:
            per_eval = [e.compute_s for e in h.entries()]
            npts = [e.n_points for e in h.entries()]

    rate = s.evals_per_s
    full_s = startup_s + n_total / rate if rate > 0 else float("inf")
    print(f"sample: {s.n_computed} of {n_total} entries (seeded uniform sample), "
          f"{s.executor}; pool start-up {startup_s:.1f} s (first {warm.n_computed} entries)")
    print(f"  wall {s.elapsed_s:.1f} s -> {rate:.2f} evaluations/s (hash stage end to end)")
    print(f"  engine time per evaluation: median {statistics.median(per_eval):.3f} s, "
          f"mean {statistics.fmean(per_eval):.3f} s, max {max(per_eval):.3f} s; "
          f"cloud points mean {statistics.fmean(npts):.0f}, max {max(npts)}")
    print(f"  engine-only rate with {s.n_workers} workers: "
          f"{s.n_workers / statistics.fmean(per_eval):.2f} evaluations/s")
    scaled_s = full_s * 20100 / n_total
    scaled = "" if n_total == 20100 else f", scaled to 20,100: {scaled_s / 60:.1f} min"
    verdict = "met" if scaled_s <= TARGET_S else "NOT met"
    print(f"extrapolated whole table ({n_total} entries): {full_s / 60:.1f} min "
          f"(target {TARGET_S // 60} min for 20,100 entries: {verdict}{scaled})")
    if args.quick:
        print("  (--quick: tiny coarse views, not representative of the target)")


if __name__ == "__main__":
    main()
