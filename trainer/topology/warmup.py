"""Compile the engine's numba kernels once, at set-up, instead of at a user's first command.

Every kernel is ``@numba.njit(cache=True)``: numba writes the machine code of each
signature it compiles to an on-disk cache and later processes load it from there (about
0.2 s for all of them instead of about 15 s of compiling). :func:`warm_up` runs each entry
point of the engine on a tiny cloud, so that every kernel a command can reach is compiled
(or loaded) with the argument types the commands use. ``python -m trainer.topology.warmup``
is the set-up step (``scripts/bootstrap.sh`` runs it): it also drops the cached kernels
when a source file of the engine changed since the last warm-up, because numba checks only
the file that defines a kernel, not the files of the kernels it calls or inlines.

Where the cache is (numba's rules): ``$NUMBA_CACHE_DIR/<path of trainer/topology>`` when
that variable is set, else ``trainer/topology/__pycache__`` beside the sources when it is
writable (an editable install, or a writable site-packages), else the user-wide
``~/.cache/numba``. An entry is valid for the numba version, the source file's contents
(hashed) and the CPU model and features: another machine, or another numba, recompiles.
"""

from __future__ import annotations

import hashlib
import importlib
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# the modules that define kernels (decorated with numba.njit)
KERNEL_MODULES = ("edges", "engine", "gf2", "grid", "union_find", "views")
# what warm_up compiles: compute_betti (grid edges + elimination), compute_beta0 (the
# union-find alone), the KD-tree edge builder (clouds too wide for the grid), and the
# unions of prepared views (the hash table's workers)
PARTS = ("betti", "beta0", "kdtree", "views")
STAMP_NAME = "trainer-topology-kernels.sha256"
_PACKAGE = "trainer.topology"


@dataclass(frozen=True)
class Kernel:
    """One numba dispatcher of the engine: ``name`` is ``module.function``."""

    name: str
    dispatcher: Any
    inline: bool  # inline="always": compiled into its callers, never called on its own


def kernels() -> list[Kernel]:
    """Every numba kernel defined in the engine's modules (imports them, and numba)."""
    from numba.core.dispatcher import Dispatcher

    out: list[Kernel] = []
    for short in KERNEL_MODULES:
        mod = importlib.import_module(f"{_PACKAGE}.{short}")
        for attr, obj in sorted(vars(mod).items()):
            if isinstance(obj, Dispatcher) and obj.py_func.__module__ == mod.__name__:
                inline = obj.targetoptions.get("inline", "never") == "always"
                out.append(Kernel(f"{short}.{attr}", obj, inline))
    return out


def sources_fingerprint() -> str:
    """SHA-256 over the source files of the kernel modules (names and contents)."""
    here = Path(__file__).resolve().parent
    h = hashlib.sha256()
    for short in KERNEL_MODULES:
        h.update(short.encode() + b"\0")
        h.update((here / f"{short}.py").read_bytes())
    return h.hexdigest()


def cache_dirs(ks: Iterable[Kernel] | None = None) -> list[Path]:
    """The directories numba caches the kernels in (one for the package in practice)."""
    dirs = {
        Path(path)
        for k in (kernels() if ks is None else ks)
        if (path := getattr(getattr(k.dispatcher, "_cache", None), "cache_path", None))
    }
    return sorted(dirs)


def drop_stale_cache(cache_dir: Path, fingerprint: str) -> int:
    """Remove the engine's cache files from ``cache_dir`` unless its stamp matches
    ``fingerprint``; returns how many files were removed. Other files stay (the
    in-tree cache directory is also Python's ``__pycache__``). The stamp is written by
    :func:`write_stamp` after a successful warm-up."""
    stamp = cache_dir / STAMP_NAME
    try:
        if stamp.read_text().strip() == fingerprint:
            return 0
    except OSError:
        pass
    removed = 0
    prefixes = tuple(f"{short}." for short in KERNEL_MODULES)
    for path in cache_dir.glob("*.nb[ic]"):
        if path.name.startswith(prefixes):
            path.unlink(missing_ok=True)
            removed += 1
    return removed


def write_stamp(cache_dir: Path, fingerprint: str) -> None:
    """Record that ``cache_dir`` holds kernels compiled from sources of ``fingerprint``."""
    tmp = cache_dir / f".{STAMP_NAME}.tmp"
    tmp.write_text(fingerprint + "\n")
    tmp.replace(cache_dir / STAMP_NAME)


def _cloud(n: int, seed: int) -> Any:
    import numpy as np

    # a 1 cm cube: edges at every level of the default radii
    return np.random.default_rng(seed).uniform(0.0, 0.01, (n, 3))


def warm_up(parts: Sequence[str] = PARTS) -> None:
    """Compile (or load from numba's cache) the kernels of ``parts`` in this process:
    ``betti`` (:func:`~trainer.topology.compute_betti`), ``beta0``
    (:func:`~trainer.topology.compute_beta0`), ``kdtree``
    (:func:`~trainer.topology.edges.build_edges_kdtree`) and ``views``
    (:func:`~trainer.topology.views.union_betti` of prepared views)."""
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise ValueError(f"unknown warm-up parts {unknown}; known: {list(PARTS)}")
    from trainer.topology.edges import DEFAULT_RADII_M

    radii = tuple(DEFAULT_RADII_M)
    if "betti" in parts:
        from trainer.topology.engine import compute_betti

        compute_betti(_cloud(200, 0), radii)
    if "beta0" in parts:
        from trainer.topology.engine import compute_beta0

        compute_beta0(_cloud(200, 1), radii)
    if "kdtree" in parts:
        from trainer.topology.edges import build_edges_kdtree
        from trainer.topology.engine import betti_of_edges

        betti_of_edges(build_edges_kdtree(_cloud(200, 2), radii))
    if "views" in parts:
        from trainer.topology.views import prepare_view, shared_origin, union_betti, view_betti

        a, b = _cloud(150, 3), _cloud(150, 4)
        origin = shared_origin([a, b])
        va, vb = prepare_view(a, radii, origin), prepare_view(b, radii, origin)
        union_betti(va, vb)
        view_betti(va)


def _counts(ks: Iterable[Kernel]) -> tuple[int, int]:
    hits = misses = 0
    for k in ks:
        hits += sum(k.dispatcher.stats.cache_hits.values())
        misses += sum(k.dispatcher.stats.cache_misses.values())
    return hits, misses


def main(argv: Sequence[str] | None = None) -> int:
    """The set-up step: drop stale cached kernels, warm up every part, print one line."""
    import argparse

    parser = argparse.ArgumentParser(
        prog="python -m trainer.topology.warmup",
        description="Compile the Betti engine's numba kernels into numba's on-disk cache.",
    )
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing")
    args = parser.parse_args(argv)
    t0 = time.perf_counter()
    ks = kernels()
    if not ks:  # NUMBA_DISABLE_JIT=1: plain Python functions, nothing to compile
        if not args.quiet:
            print("warm-up: numba JIT disabled, nothing to compile")
        return 0
    fingerprint = sources_fingerprint()
    dirs = cache_dirs(ks)
    dropped = sum(drop_stale_cache(d, fingerprint) for d in dirs if d.is_dir())
    warm_up()
    for d in cache_dirs(ks):
        if d.is_dir():
            write_stamp(d, fingerprint)
    hits, misses = _counts(ks)
    dt = time.perf_counter() - t0
    if not args.quiet:
        where = ", ".join(str(d) for d in dirs) or "no cache directory"
        what = (f"compiled {misses} kernel signatures" if misses
                else f"{hits} kernel signatures loaded from the cache")
        stale = f" (dropped {dropped} stale cache files)" if dropped else ""
        print(f"warm-up: {what} in {dt:.1f} s{stale}; numba cache: {where}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
