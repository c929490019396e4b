"""The NBV benchmark, from capture to report, on the emulated rig.

    .venv/bin/python bench/nbv_bench.py --size demo|medium|paper -o DIR
        [--objects NAME,...] [--mesh PART.stl --mesh-units mm ...] [--jobs N]
        [--scheduler tcp://HOST:PORT] [--seed S]

Steps (each resumable: a rerun reuses what is done):

1. capture every object of the size's catalogue selection on the emulated rig
   (``nbv-capture run --sim``; each object with its own name-derived seed and mounting),
   ``--jobs`` objects at a time;
2. the TUR view store (``nbv-train views build``) and the Betti hash table
   (``nbv-train hash``) on the size's action grid;
3. ``trainer.benchmark.run``: k-fold cross-validation over the development families,
   the choice of the default policy on the validation folds, one evaluation on the test
   families (single step, with bootstrap intervals, and multi-view episodes against
   the ground truth); ``DIR/report/report.md`` and ``results.json``.

Sizes (``SIZES``): ``demo`` (one object per family, 8 x 4 grid: minutes), ``medium``
(the whole catalogue, 10 x 5 grid, 250 poses: under an hour on 2 cores), ``paper``
(the whole catalogue, the paper's 20 x 10 grid, 5,000 poses at 1280 x 720: hours; give
``--scheduler`` to hash on a Dask cluster).
"""

from __future__ import annotations

import argparse
import logging
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.machine import describe_machine  # noqa: E402


@dataclass(frozen=True)
class Size:
    """One benchmark size."""

    name: str
    one_per_family: bool
    poses: int
    n_yaw: int
    n_pitch: int
    camera_config: str | None  # None: the shipped default (1280 x 720)
    paper_cycles: int
    paper_train_batches: int
    episodes_per_object: int
    n_boot: int


SIZES = {
    "demo": Size("demo", True, 100, 8, 4, "firmware_config/camera/d415-848x480.toml", 15, 32,
                 2, 500),
    "medium": Size("medium", False, 250, 10, 5, "firmware_config/camera/d415-848x480.toml", 60,
                   128, 6, 2000),
    "paper": Size("paper", False, 5000, 20, 10, None, 1000, 512, 10, 2000),
}


def _bin(name: str) -> str:
    here = Path(sys.executable).parent / name
    return str(here) if here.exists() else name


def catalogue_selection(size: Size) -> list[str]:
    from daemon.sim.objects import catalogue

    specs = catalogue()
    if not size.one_per_family:
        return [s.name for s in specs]
    seen: set[str] = set()
    out = []
    for s in specs:
        if s.family not in seen:
            seen.add(s.family)
            out.append(s.name)
    return out


def _run(cmd: list[str], log_path: Path | None = None) -> None:
    t = time.perf_counter()
    if log_path is None:
        proc = subprocess.run(cmd, cwd=ROOT, check=False)
    else:
        with log_path.open("ab") as fh:
            proc = subprocess.run(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, check=False)
    if proc.returncode != 0:
        where = f" (log: {log_path})" if log_path else ""
        raise SystemExit(f"nbv_bench: {' '.join(cmd[:3])} ... failed with exit "
                         f"{proc.returncode}{where}")
    logging.getLogger("nbv_bench").debug("%s: %.1f s", " ".join(cmd[:3]), time.perf_counter() - t)


def capture_commands(objects: list[str], meshes: list[tuple[Path, str]], size: Size, *,
                     rec: Path, seed: int | None) -> list[tuple[str, list[str]]]:
    """(name, ``nbv-capture run --sim ...``) of every object and mesh to capture."""
    base = [_bin("nbv-capture"), "run", "--sim", "--sim-speed", "100", "--poses",
            str(size.poses), "--out", str(rec), "--no-fsync", "--no-progress"]
    if size.camera_config:
        base += ["--camera-config", str(ROOT / size.camera_config)]
    if seed is not None:
        base += ["--seed", str(seed)]
    cmds = [(o, [*base, "--object", o]) for o in objects]
    cmds += [(p.stem, [*base, "--mesh", str(p), "--mesh-units", units]) for p, units in meshes]
    return cmds


def capture(cmds: list[tuple[str, list[str]]], *, logs: Path, jobs: int) -> None:
    logs.mkdir(parents=True, exist_ok=True)
    done = 0

    def one(item: tuple[str, list[str]]) -> str:
        name, cmd = item
        _run(cmd, logs / f"capture-{name}.log")
        return name

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        for name in pool.map(one, cmds):
            done += 1
            print(f"  captured {name} ({done}/{len(cmds)})", flush=True)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", choices=sorted(SIZES), default="demo")
    ap.add_argument("-o", "--out", type=Path, default=Path("nbv-bench-out"))
    ap.add_argument("--objects", default=None,
                    help="comma-separated catalogue objects (default: the size's selection)")
    ap.add_argument("--mesh", action="append", default=[], type=Path,
                    help="a user's mesh to capture and evaluate too (repeatable)")
    ap.add_argument("--mesh-units", default="mm", help="units of the --mesh files")
    ap.add_argument("--jobs", type=int, default=3,
                    help="objects captured at once (a capture keeps about half a core busy)")
    ap.add_argument("--workers", type=int, default=None, help="hash workers (default: all cores)")
    ap.add_argument("--scheduler", default=None, help="Dask scheduler for the hash table")
    ap.add_argument("--seed", type=int, default=None,
                    help="capture seed for every object (default: each object's own)")
    ap.add_argument("--cv-only", action="store_true",
                    help="stop after the cross-validation and the choice of the default "
                         "policy: nothing is computed on the test families")
    ap.add_argument("--model", type=Path, default=None,
                    help="evaluate this model bundle (report/models/bundle.pkl of an earlier "
                         "run) on the objects instead of training: every object it was not "
                         "trained on, or those of --objects/--mesh")
    ap.add_argument("--no-progress", action="store_true")
    return ap


@dataclass(frozen=True)
class Plan:
    """What a run of the benchmark does, from its arguments (nothing done yet)."""

    size: Size
    out: Path
    objects: list[str]  # catalogue objects to capture
    capture: list[tuple[str, list[str]]]
    views: list[str]
    hash: list[str]
    cfg: Any  # trainer.benchmark.config.BenchConfig
    model: Path | None  # evaluate this bundle instead of training
    jobs: int  # objects captured at once


def plan(argv: list[str] | None = None) -> Plan:
    """The run the arguments ask for (no side effect: nothing is created or run)."""
    args = parser().parse_args(argv)
    from trainer.benchmark.config import BenchConfig
    from trainer.benchmark.paper import PaperSettings

    size = SIZES[args.size]
    out: Path = args.out.resolve()
    rec, store, db = out / "recordings", out / "viewstore", out / "betti.sqlite"
    if args.objects:
        objects = [o for o in args.objects.split(",") if o]
    elif args.model is not None and args.mesh:
        objects = []  # a given model on the user's meshes only
    else:
        objects = catalogue_selection(size)
    grid = ["--yaw-buckets", str(size.n_yaw), "--pitch-buckets", str(size.n_pitch)]
    views = [_bin("nbv-train"), "views", "build", "--recordings", str(rec), "--store",
             str(store), *grid]
    hash_cmd = [_bin("nbv-train"), "hash", "--recordings", str(rec), "--store", str(store),
                "--db", str(db), *grid]
    if args.workers:
        hash_cmd += ["--workers", str(args.workers)]
    if args.scheduler:
        hash_cmd += ["--scheduler", args.scheduler]
    if args.no_progress:
        hash_cmd += ["--no-progress"]
    # the objects of this run only (not whatever else an earlier run left under -o)
    selected = tuple(objects) + tuple(p.stem for p in args.mesh)
    evaluated = selected if args.model is None or args.objects or args.mesh else None
    cfg = BenchConfig(
        recordings=(rec,), store_dir=store, db=db,
        out_dir=out / ("report" if args.model is None else "model-report"),
        cv_only=args.cv_only, objects=evaluated, feature_cache_dir=out / "features",
        paper=replace(PaperSettings(), cycles=size.paper_cycles,
                      train_batches=size.paper_train_batches),
        n_boot=size.n_boot, episodes_per_object=size.episodes_per_object,
        progress=not args.no_progress,
    )
    cmds = capture_commands(objects, [(p, args.mesh_units) for p in args.mesh], size, rec=rec,
                            seed=args.seed)
    return Plan(size, out, objects, cmds, views, hash_cmd, cfg, args.model, args.jobs)


def main(argv: list[str] | None = None) -> int:
    p = plan(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    size, out, objects, cfg = p.size, p.out, p.objects, p.cfg
    stamp = out / "nbv-bench-size"
    if stamp.is_file() and stamp.read_text().strip() != size.name:
        raise SystemExit(f"nbv_bench: {out} holds a run of size {stamp.read_text().strip()!r}, "
                         f"not {size.name!r}: give another -o (its hash table and view store "
                         "are on that size's grid)")
    out.mkdir(parents=True, exist_ok=True)
    stamp.write_text(size.name + "\n")
    print(f"nbv_bench: size {size.name}: {len(objects)} objects, {size.n_yaw} x {size.n_pitch} "
          f"grid, {size.poses} poses each; {describe_machine()}", flush=True)
    t0 = time.perf_counter()
    stages: dict[str, float] = {}

    t = time.perf_counter()
    print("== 1/4 capture on the emulated rig", flush=True)
    capture(p.capture, logs=out / "logs", jobs=p.jobs)
    stages["capture"] = time.perf_counter() - t

    t = time.perf_counter()
    print("== 2/4 TUR view store", flush=True)
    _run(p.views)
    stages["views"] = time.perf_counter() - t

    t = time.perf_counter()
    print("== 3/4 Betti hash table", flush=True)
    _run(p.hash)
    stages["hash"] = time.perf_counter() - t

    t = time.perf_counter()
    print("== 4/4 cross-validation, choice of the default policy, test families", flush=True)
    from trainer.benchmark.report import summary_lines
    from trainer.benchmark.run import evaluate_model, run

    if p.model is not None:
        ev = evaluate_model(cfg, p.model)
        stages["evaluate"] = time.perf_counter() - t
        print(f"model {p.model} on {', '.join(ev.table.objects)}:")
        for m in ev.table.methods:
            print(f"  {m.method:40s} {m.score.fmt()}")
    else:
        result = run(cfg)
        stages["evaluate"] = time.perf_counter() - t
        for line in summary_lines(result, cfg.auc_views):
            print(line)
    total = time.perf_counter() - t0
    print("nbv_bench: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in stages.items())
          + f"; total {total / 60:.1f} min; load average {os.getloadavg()[0]:.2f}")
    print(f"nbv_bench: report {cfg.out_dir / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
