"""Betti numbers at the default radii (2, 3, 4 mm): the engine against ripser.py (sparse,
float64), giotto-ph (if installed) and the pair-enumeration bound, side by side.

Clouds: noisy torus surfaces (~1 mm spacing, 0.5 mm noise) of 5k, 20k, 50k and 100k
points, and unions of two simulated views at the default settings (``bench/simviews.py``:
a catalogue object, default the bunny, seen by the simulated D415 at the shipped
1280 x 720 camera config, +-0.1 m crop, placed with the simulator's true pose, 0.5 mm
voxel filter: the view store's default), from the bucket centres of the 20 x 10 grid:
neighbouring buckets (overlapping) and buckets 90 degrees of yaw apart. The rendered
views are cached (see ``bench/simviews.py``).

Every method runs in a forked child (so its peak memory is its own): median time of a
few runs, peak RSS increase. ripser.py is skipped where its predicted time exceeds
``--ripser-limit`` seconds (said so). The bound: KD-tree pairs within 4 mm plus their
lengths (no exact method can do less). Agreement: identical Betti numbers.

    .venv/bin/python bench/betti_bench.py [--quick] [--reps N] [--object NAME ...]
        [--camera-config FILE] [--no-cache]

``--quick``: the 5k and 20k tori and the 90-degree union only, 3 runs (about 30 s).
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # for bench.simviews

from bench.machine import describe_machine
from trainer.testing.surfaces import torus_cloud
from trainer.topology import DEFAULT_RADII_M, BettiNumbers, compute_betti
from trainer.topology.edges import as_points, candidate_pairs, edge_lengths, edge_levels
from trainer.topology.reference import ripser_betti_raw

R = DEFAULT_RADII_M


@dataclass
class Timing:
    median_s: float
    peak_mb: float
    result: BettiNumbers | None


def _rss_bytes() -> int:
    return int(Path("/proc/self/statm").read_text().split()[1]) * resource.getpagesize()


def _child(fn: Callable[[], BettiNumbers | None], reps: int, conn: Any) -> None:
    base = _rss_bytes()
    times, res = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        res = fn()
        times.append(time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    conn.send((statistics.median(times), max(0, peak - base) / 2**20, res))
    conn.close()


def measure(fn: Callable[[], BettiNumbers | None], reps: int) -> Timing:
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    p = ctx.Process(target=_child, args=(fn, reps, child))
    p.start()
    child.close()
    median_s, peak_mb, res = parent.recv()
    p.join()
    return Timing(median_s, peak_mb, res)


def bound(pts: NDArray[np.float64]) -> None:
    pairs = candidate_pairs(pts, R[-1])
    edge_lengths(pts, pairs[:, 0], pairs[:, 1])


def giotto(pts: NDArray[np.float64]) -> BettiNumbers:
    import gph

    pairs = candidate_pairs(pts, R[-1])
    d = edge_lengths(pts, pairs[:, 0], pairs[:, 1])
    keep = edge_levels(d, R) < len(R)
    n = len(pts)
    dm = coo_matrix((d[keep], (pairs[keep, 0], pairs[keep, 1])), shape=(n, n))
    dgms = gph.ripser_parallel(
        dm, metric="precomputed", maxdim=1, thresh=R[-1], n_threads=2
    )["dgms"]

    def count(dgm: NDArray[np.float64], r: float) -> int:
        return int(((dgm[:, 0] <= r) & (r < dgm[:, 1])).sum()) if len(dgm) else 0

    return BettiNumbers(R, tuple(count(dgms[0], r) for r in R),
                        tuple(count(dgms[1], r) for r in R), n)


def view_unions(names: list[str], camera_config: Path | None, cache: bool, seed: int,
                near: bool = True) -> list[tuple[str, NDArray[np.float64]]]:
    """Two unions per object: views of neighbouring buckets (unless ``near`` is False),
    and 90 degrees of yaw apart."""
    from bench.simviews import SimViewsConfig, load_views
    from trainer.actions import ActionGrid

    grid = ActionGrid()
    a, b, c = grid.index(0, 5), grid.index(1, 5), grid.index(5, 5)
    out = []
    for name in names:
        views = load_views(SimViewsConfig(name, grid.n_yaw, grid.n_pitch, actions=(a, b, c),
                                          camera_config=camera_config, seed=seed),
                           cache=cache)
        print(views.describe())
        missing = [x for x in (a, b, c) if x not in views.clouds]
        if missing:
            print(f"  ({name}: buckets {missing} saw nothing; its unions are left out)")
            continue
        va, vb, vc = (np.asarray(views.clouds[x], dtype=np.float64) for x in (a, b, c))
        if near:
            out.append((f"{name[:9]} near", np.concatenate([va, vb])))
        out.append((f"{name[:9]} 90deg", np.concatenate([va, vc])))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="5k and 20k tori, the 90-degree view union only")
    ap.add_argument("--reps", type=int, default=None, help="runs per method [5; quick 3]")
    ap.add_argument("--ripser-limit", type=float, default=60.0,
                    help="skip ripser.py where predicted slower than this (s)")
    ap.add_argument("--object", action="append", default=None, metavar="NAME",
                    help="catalogue object of the view unions (repeatable) [bunny]")
    ap.add_argument("--camera-config", type=Path, default=None, metavar="FILE",
                    help="camera TOML of the views [firmware_config/camera/d415.toml]")
    ap.add_argument("--no-cache", action="store_true", help="render the views, no cache")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from daemon.sim.objects import object_names

    names = args.object or ["bunny"]
    unknown = [n for n in names if n not in object_names()]
    if unknown:
        ap.error(f"unknown object(s) {unknown}; catalogue: {', '.join(object_names())}")
    if args.camera_config is not None and not args.camera_config.is_file():
        ap.error(f"--camera-config {args.camera_config} is not a file")
    reps = args.reps or (3 if args.quick else 5)
    rng = np.random.default_rng(args.seed)
    sizes = (5_000, 20_000) if args.quick else (5_000, 20_000, 50_000, 100_000)
    clouds = [(f"torus {n // 1000}k", torus_cloud(n, rng, 1e-3, 5e-4)) for n in sizes]
    clouds += view_unions(names, args.camera_config, not args.no_cache, args.seed,
                          near=not args.quick)
    try:
        import gph  # noqa: F401

        have_gph = True
    except ImportError:
        have_gph = False
    compute_betti(np.zeros((4, 3)))  # compile / load the kernels before forking

    print(describe_machine())
    print(f"radii {R} m; {reps} runs per method (ripser.py / giotto-ph: "
          f"{max(1, reps // 2)}); giotto-ph {'2 threads' if have_gph else 'not installed'}; "
          f"load average {', '.join(f'{v:.2f}' for v in os.getloadavg())} "
          f"({os.cpu_count()} CPUs"
          f"{'; busy: the times are pessimistic' if os.getloadavg()[0] > 0.5 else ''})")
    head = (f"{'cloud':<18} {'points':>7} {'edges':>8} {'engine_s':>9} {'ripser_s':>9} "
            f"{'gph_s':>7} {'bound_s':>8} {'rip/eng':>8} {'gph/eng':>8} {'eng/bnd':>8} "
            f"{'eng_MB':>7} {'rip_MB':>7} agree")
    print(head)
    rip_per_edge: tuple[float, int] | None = None
    notes = []
    for name, cloud in clouds:
        pts = as_points(cloud)
        n_edges = int((edge_levels(edge_lengths(pts, *candidate_pairs(pts, R[-1]).T), R)
                       < len(R)).sum())
        eng = measure(lambda p=pts: compute_betti(p), reps)  # type: ignore[misc]
        bnd = measure(lambda p=pts: bound(p), reps)  # type: ignore[misc]
        rip: Timing | None = None
        predicted = (
            rip_per_edge[0] * (n_edges / rip_per_edge[1]) ** 1.1 if rip_per_edge else 0.0
        )
        if predicted <= args.ripser_limit:
            rip = measure(lambda p=pts: ripser_betti_raw(p), max(1, reps // 2))  # type: ignore[misc]
            rip_per_edge = (rip.median_s, n_edges)
        else:
            notes.append(f"{name}: ripser.py skipped (predicted {predicted:.0f} s)")
        gp = measure(lambda p=pts: giotto(p), max(1, reps // 2)) if have_gph else None  # type: ignore[misc]
        agree = []
        if rip is not None:
            agree.append("rip" if rip.result == eng.result else "RIP-DIFF")
        if gp is not None:
            agree.append("gph" if gp.result == eng.result else "GPH-DIFF")

        def f(t: Timing | None, w: int, fmt: str = ".3f") -> str:
            return f"{t.median_s:>{w}{fmt}}" if t is not None else f"{'-':>{w}}"

        def ratio(a: Timing | None, b: Timing | None) -> str:
            return f"{a.median_s / b.median_s:>8.1f}" if a and b else f"{'-':>8}"

        print(f"{name:<18} {len(pts):>7} {n_edges:>8} {f(eng, 9)} {f(rip, 9)} {f(gp, 7)} "
              f"{f(bnd, 8)} {ratio(rip, eng)} {ratio(gp, eng)} {ratio(eng, bnd)} "
              f"{eng.peak_mb:>7.0f} {(rip.peak_mb if rip else float('nan')):>7.0f} "
              f"{','.join(agree) or '-'}", flush=True)
        if eng.result is not None:
            b = eng.result
            notes.append(f"{name}: beta0 {b.beta0}, beta1 {b.beta1}")
    for n in notes:
        print("  " + n)
    print(f"load average at the end: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
