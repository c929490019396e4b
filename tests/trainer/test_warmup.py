"""The set-up step (:mod:`trainer.topology.warmup`): after it every kernel a command can
reach is compiled, cached on disk, and loaded by a new process without compiling."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trainer.testing.surfaces import torus_cloud
from trainer.topology import compute_beta0, compute_betti
from trainer.topology.edges import build_edges
from trainer.topology.engine import compute_betti_per_radius
from trainer.topology.grid import cell_coordinates
from trainer.topology.views import prepare_view, shared_origin, union_betti, view_betti
from trainer.topology.warmup import (
    PARTS,
    STAMP_NAME,
    cache_dirs,
    drop_stale_cache,
    kernels,
    sources_fingerprint,
    warm_up,
    write_stamp,
)

pytestmark = pytest.mark.skipif(not kernels(), reason="numba JIT disabled")

# kernels called from Python by each entry point (the rest are compiled into them)
ENTRY_KERNELS = {
    "engine._betti_kernel",
    "grid._cell_coordinates",
    "grid._sorted_cells",
    "grid._neighbour_cells",
    "grid._partner_cells",
    "grid._grid_edges",
    "union_find.components_per_level",
    "edges._bucket_edges",
    "grid.cells_from_origin",
    "views._merge_points",
    "views._cells_around",
    "views._union_sweep",
}


def _signatures() -> dict[str, int]:
    return {k.name: len(k.dispatcher.signatures) for k in kernels() if not k.inline}


def test_warm_up_compiles_the_entry_kernels_into_the_disk_cache() -> None:
    warm_up()
    compiled = {name for name, n in _signatures().items() if n}
    assert compiled >= ENTRY_KERNELS
    by_name = {k.name: k for k in kernels()}
    for name in sorted(ENTRY_KERNELS):
        (where,) = cache_dirs([by_name[name]])
        module, func = name.split(".")
        assert list(where.glob(f"{module}.{func}-*.nbi")), f"no cache index for {name} in {where}"
        assert list(where.glob(f"{module}.{func}-*.nbc")), f"no cached code for {name} in {where}"


def test_nothing_is_left_to_compile_after_warm_up() -> None:
    """Every entry point, on other clouds and dtypes, finds its kernels compiled."""
    warm_up()
    before = _signatures()
    rng = np.random.default_rng(7)
    cloud = torus_cloud(800, rng).astype(np.float32)
    compute_betti(cloud)
    compute_betti_per_radius(cloud, (0.002, 0.004))
    compute_beta0(cloud)
    # 10 km wide, more than MAX_CELLS_PER_AXIS cells of 4 mm: the KD-tree builder
    wide = np.vstack([cloud.astype(np.float64), [[1e4, 0.0, 0.0], [1e4, 0.001, 0.0]]])
    assert cell_coordinates(wide, 0.004) is None
    assert build_edges(wide, (0.002, 0.003, 0.004)).n_edges > 0
    compute_betti(wide)
    a, b = cloud[:400], cloud[400:] + 0.001
    origin = shared_origin([a, b])
    va, vb = prepare_view(a, (0.002, 0.003, 0.004), origin), prepare_view(
        b, (0.002, 0.003, 0.004), origin
    )
    union_betti(va, vb)
    view_betti(vb)
    assert _signatures() == before


def test_a_new_process_loads_every_kernel_from_the_cache() -> None:
    warm_up()  # this process compiles what the cache lacks (or is stale), and writes it
    code = (
        "import json; from trainer.topology.warmup import kernels, warm_up\n"
        "warm_up()\n"
        "ks = kernels()\n"
        "print(json.dumps({'hits': sum(sum(k.dispatcher.stats.cache_hits.values()) for k in ks),"
        " 'misses': sum(sum(k.dispatcher.stats.cache_misses.values()) for k in ks),"
        " 'compiled': sorted(k.name for k in ks if k.dispatcher.signatures)}))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=240)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["misses"] == 0, got
    assert set(got["compiled"]) >= ENTRY_KERNELS
    assert got["hits"] >= len(ENTRY_KERNELS)


def test_unknown_parts_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown warm-up parts"):
        warm_up(("betti", "nope"))
    assert set(PARTS) == {"betti", "beta0", "kdtree", "views"}


def test_stale_cache_files_are_dropped_and_others_kept(tmp_path: Path) -> None:
    ours = [tmp_path / "grid._grid_edges-369.py311.nbi",
            tmp_path / "grid._grid_edges-369.py311.1.nbc",
            tmp_path / "engine._betti_kernel-156.py311.nbi"]
    others = [tmp_path / "grid.cpython-311.pyc", tmp_path / "other.f-3.py311.nbi"]
    for p in ours + others:
        p.write_bytes(b"x")
    fingerprint = sources_fingerprint()
    assert len(fingerprint) == 64
    assert drop_stale_cache(tmp_path, fingerprint) == 3  # no stamp yet: not trusted
    assert not any(p.exists() for p in ours)
    assert all(p.exists() for p in others)
    write_stamp(tmp_path, fingerprint)
    assert (tmp_path / STAMP_NAME).read_text().strip() == fingerprint
    ours[0].write_bytes(b"x")
    assert drop_stale_cache(tmp_path, fingerprint) == 0  # compiled from these sources
    assert ours[0].exists()
    assert drop_stale_cache(tmp_path, "0" * 64) == 1  # sources changed since
    assert not ours[0].exists()


def test_the_set_up_step_drops_stale_kernels_warms_up_and_stamps(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """``python -m trainer.topology.warmup`` (here without compiling: the cache directory
    and the warm-up itself are stand-ins)."""
    from trainer.topology import warmup

    stale = tmp_path / "views._union_sweep-286.py311.nbi"
    stale.write_bytes(b"x")
    (tmp_path / STAMP_NAME).write_text("0" * 64 + "\n")  # compiled from other sources
    calls: list[tuple[str, ...]] = []
    monkeypatch.setattr(warmup, "cache_dirs", lambda ks=None: [tmp_path])
    monkeypatch.setattr(warmup, "warm_up", lambda parts=PARTS: calls.append(tuple(parts)))
    assert warmup.main([]) == 0
    assert calls == [PARTS]
    assert not stale.exists()
    assert (tmp_path / STAMP_NAME).read_text().strip() == sources_fingerprint()
    out = capsys.readouterr().out
    assert out.startswith("warm-up: ") and out.count("\n") == 1
    assert "dropped 1 stale cache files" in out and str(tmp_path) in out
    assert warmup.main(["--quiet"]) == 0  # again: nothing stale, nothing printed
    assert capsys.readouterr().out == ""
    assert calls == [PARTS, PARTS]
