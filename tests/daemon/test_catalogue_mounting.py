"""The catalogue's families and sizes, the name-derived capture seeds, the mountings,
and a user's own mesh (units, centring, working volume, --fit)."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh

from daemon.cli_object import MESH_UNITS
from daemon.errors import ConfigError
from daemon.seeds import capture_seed, name_uniforms
from daemon.sim.catalogue import catalogue, families, load_mesh, mesh_arrays, object_names
from daemon.sim.mounting import (
    FIT_MARGIN_M,
    Mounting,
    MountingMode,
    check_fits,
    mount_catalogue_object,
    mount_user_mesh,
    mounting_rotation,
    reach_m,
)
from daemon.sim.scene import rod_attachment_y
from daemon.sim.user_mesh import UNITS_M, load_user_mesh
from recordings.meshio import read_ply_mesh
from recordings.rig import RigGeometry

NAMES = object_names()
CROP_M = RigGeometry().crop_half_extent_m


def test_at_least_32_objects_in_10_families_of_3() -> None:
    specs = catalogue()
    assert len(specs) >= 32
    assert len({s.name for s in specs}) == len(specs)
    fams = families()
    assert len(fams) >= 10
    assert all(len(members) >= 3 for members in fams.values()), fams
    assert all(s.family and s.description for s in specs)
    first = {"perforated_cube", "bracket", "gear", "mug", "lattice", "torus_knot", "bunny",
             "stool", "pipe_tee", "window"}
    assert first <= set(NAMES)  # the first catalogue is still there, by name
    assert {n: s.family for s in specs for n in [s.name] if n in first} == {
        "perforated_cube": "perforated", "bracket": "bracket", "gear": "gear",
        "mug": "vessel", "lattice": "lattice", "torus_knot": "knot", "bunny": "organic",
        "stool": "furniture", "pipe_tee": "pipe", "window": "frame"}
    assert object_names(family="knot") == fams["knot"]


@pytest.mark.parametrize("name", NAMES)
def test_every_object_is_a_watertight_6_to_12_cm_mesh(name: str) -> None:
    mesh = load_mesh(name)
    assert mesh.is_watertight, name
    assert mesh.volume > 0  # outward normals
    assert len(mesh.faces) < 100_000
    lo, hi = mesh.bounds
    assert 0.06 - 1e-6 <= (hi - lo).max() <= 0.12 + 1e-6, hi - lo
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-6)


def test_capture_seeds_are_distinct_stable_and_below_2_31() -> None:
    seeds = [capture_seed(n) for n in NAMES]
    assert len(set(seeds)) == len(seeds)
    assert all(0 <= s < 2**31 for s in seeds)
    assert capture_seed("bunny") == 1774468189  # computed once: catches accidental changes
    assert capture_seed("gear") == 1890401765
    u = name_uniforms("bunny", "salt", 0, 4)
    assert len(u) == 4 and all(0 <= x < 1 for x in u)
    assert name_uniforms("bunny", "salt", 1, 4) != u
    with pytest.raises(ValueError, match="1 to 4"):
        name_uniforms("bunny", "salt", 0, 5)


def test_mountings_are_distinct_proper_rotations_and_stable() -> None:
    mounts = {n: mount_catalogue_object(n, MountingMode.RANDOM) for n in NAMES}
    rots = []
    for name, obj in mounts.items():
        R = np.asarray(obj.mounting.rotation)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(R, mounting_rotation(name, obj.mounting.attempt))
        rots.append(R.ravel())
    gaps = [np.abs(a - b).max() for i, a in enumerate(rots) for b in rots[i + 1:]]
    assert min(gaps) > 1e-3  # no two objects share a mounting
    np.testing.assert_allclose(mounting_rotation("bunny")[0],
                               [-0.975547702, -0.206970682822, -0.07395821506], atol=1e-9)
    np.testing.assert_allclose(mounting_rotation("gear")[2],
                               [0.093889670383, 0.797225128832, 0.596336166733], atol=1e-9)
    again = mount_catalogue_object("bunny", MountingMode.RANDOM)
    assert again.mounting == mounts["bunny"].mounting
    np.testing.assert_array_equal(again.vertices, mounts["bunny"].vertices)


@pytest.mark.parametrize("name", NAMES)
def test_mounted_object_fits_is_recentred_and_takes_the_rod(name: str) -> None:
    obj = mount_catalogue_object(name, MountingMode.RANDOM)
    v = obj.vertices.astype(np.float64)
    np.testing.assert_allclose((v.min(axis=0) + v.max(axis=0)) / 2, 0.0, atol=1e-6)
    canonical = mesh_arrays(name)[0].astype(np.float64)
    np.testing.assert_allclose(v, canonical @ np.asarray(obj.mounting.rotation).T
                               + obj.mounting.translation_m, atol=1e-6)
    obj.check_fits(CROP_M)  # the default crop
    assert reach_m(v) <= CROP_M - FIT_MARGIN_M
    assert rod_attachment_y(obj.mesh) != 0.0
    assert obj.family == next(s.family for s in catalogue() if s.name == name)
    assert obj.source == "catalogue"
    meta = obj.metadata()
    assert set(meta) == {"object_family", "object_source", "object_mounting",
                         "object_mesh_sha256"}
    gt_v, gt_f = read_ply_mesh(obj.ground_truth_ply())
    np.testing.assert_array_equal(gt_v, obj.vertices)
    np.testing.assert_array_equal(gt_f, obj.faces)


def test_canonical_mounting_is_the_catalogue_mesh() -> None:
    obj = mount_catalogue_object("gear", MountingMode.CANONICAL)
    assert obj.mounting == Mounting.canonical()
    np.testing.assert_array_equal(obj.vertices, mesh_arrays("gear")[0])
    assert obj.mounting.to_json() == ('{"rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], '
                                      '[0.0, 0.0, 1.0]], "translation_m": [0.0, 0.0, 0.0]}')


def test_an_object_beyond_the_working_volume_is_refused_naming_size_and_limit() -> None:
    obj = mount_catalogue_object("bunny", MountingMode.RANDOM)
    with pytest.raises(ConfigError, match=r"object 'bunny' as mounted \(.* mm\) reaches "
                                          r"\d+\.\d mm .* the 48\.0 mm the working volume"):
        obj.check_fits(0.05)
    with pytest.raises(ConfigError, match=r"crops a cube of \+-50\.0 mm"):
        check_fits("x", obj.vertices, 0.05)


# ------------------------------------------------------------------ a user's mesh
def _box_file(path: Path, size: tuple[float, float, float],
              offset: tuple[float, float, float] = (10.0, 20.0, 30.0)) -> Path:
    mesh = trimesh.creation.box(extents=size)
    mesh.apply_translation(offset)  # not centred in its file
    mesh.export(path)
    return path


def test_mesh_units_match_the_command_line_choices() -> None:
    assert tuple(UNITS_M) == MESH_UNITS


@pytest.mark.parametrize(("suffix", "units", "scale"), [
    ("stl", "mm", 0.001), ("obj", "cm", 0.01), ("ply", "in", 0.0254), ("stl", "m", 1.0)])
def test_user_mesh_is_converted_to_metres_and_centred(tmp_path: Path, suffix: str,
                                                      units: str, scale: float) -> None:
    size = (0.08 / scale, 0.05 / scale, 0.03 / scale)
    path = _box_file(tmp_path / f"part.{suffix}", size, (0.01 / scale, 0.02 / scale, 0))
    verts, faces = load_user_mesh(path, units)
    lo, hi = verts.min(axis=0), verts.max(axis=0)
    np.testing.assert_allclose(hi - lo, [0.08, 0.05, 0.03], rtol=1e-6)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    assert trimesh.Trimesh(verts, faces).is_watertight  # STL's vertices are merged
    obj = mount_user_mesh(path, units, "part", MountingMode.RANDOM, crop_half_extent_m=CROP_M)
    assert (obj.family, obj.source) == ("user", f"mesh:part.{suffix}")
    R = np.asarray(obj.mounting.rotation)
    np.testing.assert_allclose(R, mounting_rotation("part", obj.mounting.attempt))


def test_user_mesh_too_large_is_refused_unless_fit(tmp_path: Path) -> None:
    path = _box_file(tmp_path / "big.stl", (300.0, 40.0, 40.0))  # 30 cm in mm
    with pytest.raises(ConfigError, match=r"mesh big\.stl in mm as mounted \(.* mm\) reaches "
                                          r"1\d\d\.\d mm from its centre, more than the 98\.0 "
                                          r"mm .*--fit") as info:
        mount_user_mesh(path, "mm", "big", MountingMode.RANDOM, crop_half_extent_m=CROP_M)
    assert "--mesh-units" in str(info.value)
    fitted = mount_user_mesh(path, "mm", "big", MountingMode.RANDOM,
                             crop_half_extent_m=CROP_M, fit=True)
    assert reach_m(fitted.vertices) <= CROP_M - FIT_MARGIN_M
    assert reach_m(fitted.vertices) > CROP_M - FIT_MARGIN_M - 1e-4  # scaled just enough
    assert "--fit scaled big.stl by 0.6" in fitted.note


def test_user_mesh_not_watertight_warns(tmp_path: Path, caplog: pytest.LogCaptureFixture
                                        ) -> None:
    mesh = trimesh.creation.box(extents=(60.0, 50.0, 40.0))
    mesh.update_faces(np.arange(len(mesh.faces)) != 0)  # a hole
    path = tmp_path / "open.obj"
    mesh.export(path)
    with caplog.at_level(logging.WARNING):
        obj = mount_user_mesh(path, "mm", "open", MountingMode.CANONICAL,
                              crop_half_extent_m=CROP_M)
    assert "mesh_not_watertight" in caplog.text
    assert len(obj.faces) == 11


def test_user_mesh_errors_are_config_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"solid nothing\nendsolid nothing\n")
    with pytest.raises(ConfigError, match=r"bad\.stl"):
        load_user_mesh(bad, "mm")
    with pytest.raises(ConfigError, match="unknown mesh units 'ft'"):
        load_user_mesh(bad, "ft")
