"""The object catalogue: names, sizes, topology (holes), determinism and caching."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from daemon.errors import ConfigError
from daemon.sim import objects
from daemon.sim.objects import (
    UnknownObjectError,
    build_mesh_arrays,
    catalogue,
    load_mesh,
    mesh_arrays,
    object_names,
)
from daemon.sim.scene import rod_attachment_y

CAD = ["perforated_cube", "bracket", "gear", "mug", "lattice", "torus_knot", "stool",
       "pipe_tee", "window"]  # the first catalogue's CAD parts (all with through-holes)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("TOPO_NBV_CACHE_DIR", str(tmp_path))
    return tmp_path


def test_catalogue_has_at_least_eight_unique_objects_with_bunny_and_held_out() -> None:
    specs = catalogue()
    names = [s.name for s in specs]
    assert len(specs) >= 8
    assert len(set(names)) == len(names)
    assert "bunny" in names
    assert {"perforated_cube", "gear", "mug", "bracket", "lattice", "torus_knot"} <= set(names)
    held = object_names(held_out=True)
    assert 1 <= len(held) < len(names)
    assert set(held) | set(object_names(held_out=False)) == set(names)
    assert all(s.description for s in specs)


def test_unknown_object_names_the_catalogue() -> None:
    with pytest.raises(UnknownObjectError, match="perforated_cube") as info:
        mesh_arrays("teapot")
    assert "teapot" in str(info.value)
    assert isinstance(info.value, ConfigError)


@pytest.mark.parametrize("name", object_names())
def test_mesh_size_and_centre(name: str) -> None:
    verts, faces = mesh_arrays(name)
    assert verts.dtype == np.float32 and faces.dtype == np.int32
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    extent = hi - lo
    assert 0.05 <= extent.max() <= 0.15, extent  # 5 to 15 cm
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)  # centred on the object centre
    assert faces.min() >= 0 and faces.max() < len(verts)


@pytest.mark.parametrize("name", CAD)
def test_cad_parts_are_watertight_with_holes(name: str) -> None:
    mesh = load_mesh(name)
    assert mesh.is_watertight
    assert mesh.volume > 0  # outward normals
    genus = (2 - mesh.euler_number) // 2
    assert genus >= 1, f"{name} should have a through-hole (genus {genus})"


def test_expected_genus_of_a_few_parts() -> None:
    # cube with crossed bores (3) + 4 vertical holes; gear bore + 5 holes; mug handle
    assert (2 - load_mesh("perforated_cube").euler_number) // 2 == 7
    assert (2 - load_mesh("gear").euler_number) // 2 == 6
    assert (2 - load_mesh("mug").euler_number) // 2 == 1


def test_mug_is_concave_and_window_is_thin() -> None:
    mug = load_mesh("mug")
    assert mug.volume < 0.5 * mug.convex_hull.volume  # the cavity
    window = load_mesh("window")
    assert (window.bounds[1] - window.bounds[0]).min() < 0.025


def test_bunny_comes_from_pymeshfix_in_metres_upright() -> None:
    mesh = load_mesh("bunny")
    assert len(mesh.faces) > 50_000
    ext = mesh.bounds[1] - mesh.bounds[0]
    assert 0.08 < ext.max() < 0.13
    # upright in the object frame: -y up; the bunny's ears are tall and thin, so the top
    # slab holds far fewer vertices than the bottom slab
    y = mesh.vertices[:, 1]
    top = np.sum(y < mesh.bounds[0][1] + 0.2 * ext[1])
    bottom = np.sum(y > mesh.bounds[1][1] - 0.2 * ext[1])
    assert top < bottom


def test_build_is_deterministic() -> None:
    for name in ("gear", "torus_knot"):
        a = build_mesh_arrays(name)
        b = build_mesh_arrays(name)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])


def test_disk_cache_is_written_and_reused(cache: Path) -> None:
    verts, faces = mesh_arrays("lattice")
    files = list(cache.rglob("lattice.npz"))
    assert len(files) == 1
    objects._cached_arrays.cache_clear()  # force a disk read
    t0 = time.perf_counter()
    v2, f2 = mesh_arrays("lattice")
    assert time.perf_counter() - t0 < 0.5
    np.testing.assert_array_equal(verts, v2)
    np.testing.assert_array_equal(faces, f2)
    assert not v2.flags.writeable  # the cached arrays are shared: read-only


def test_corrupt_cache_file_is_rebuilt(cache: Path) -> None:
    path = cache / objects.cache_key() / "gear.npz"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    objects._cached_arrays.cache_clear()
    verts, _ = mesh_arrays("gear")
    assert len(verts) > 100


def test_load_mesh_returns_an_independent_copy() -> None:
    a = load_mesh("gear")
    a.vertices += 1.0
    b = load_mesh("gear")
    assert abs(b.bounds.mean()) < 1e-6
    assert isinstance(b, trimesh.Trimesh)


@pytest.mark.parametrize("name", object_names())
def test_rod_reaches_every_object_from_the_top(name: str) -> None:
    verts, faces = mesh_arrays(name)
    y = rod_attachment_y((verts, faces))
    assert y != 0.0, f"the yaw axis misses {name}: the rod would hang in the air"
    # into a vessel the rod goes down to its inner bottom; past an open bracket or the
    # chair's back to the part below
    if name not in {"mug", "cup", "bowl", "jug", "l_bracket", "u_channel", "chair"}:
        assert y < 0.0
