"""``nbv-capture run --sim``: the object's seed, family, source and mounting in the
session metadata, the ground-truth mesh in every segment, resume and its refusals, and a
user's own mesh (--mesh, --mesh-units, --fit). In-process (click's runner) with a small
camera and few poses: a session takes about a second."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh
from click.testing import CliRunner

import daemon.sim.camera
from daemon.cli import main
from daemon.seeds import capture_seed
from daemon.sim.mounting import MountingMode, mount_catalogue_object
from recordings.meshio import GROUND_TRUTH_ATTACHMENT, read_ground_truth, read_ply_mesh
from recordings.reader import open_session
from tests.daemon.test_capture_sim import write_small_camera_toml

OBJECT = "torus_knot"


@pytest.fixture
def rendered(monkeypatch: pytest.MonkeyPatch) -> list[Any]:
    """The meshes the simulated cameras were given, in order."""
    seen: list[Any] = []
    original = daemon.sim.camera.SimCamera.__init__

    def spy(self: Any, *args: Any, **kwargs: Any) -> None:
        seen.append(kwargs.get("mesh"))
        original(self, *args, **kwargs)

    monkeypatch.setattr(daemon.sim.camera.SimCamera, "__init__", spy)
    return seen


def capture(tmp_path: Path, *args: str, poses: int = 3) -> tuple[int, str]:
    cam = tmp_path / "cam.toml"
    if not cam.exists():
        write_small_camera_toml(cam)
    result = CliRunner().invoke(main, [
        "run", "--sim", "--poses", str(poses), "--out", str(tmp_path / "out"),
        "--camera-config", str(cam), "--sim-speed", "200", "--runtime-dir",
        str(tmp_path / "run"), "--no-progress", "--no-fsync", *args])
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        result.exception)
    return result.exit_code, result.output


def test_sim_session_records_object_metadata_and_ground_truth(
        tmp_path: Path, rendered: list[Any]) -> None:
    code, out = capture(tmp_path, "--object", OBJECT, "--captures-per-segment", "2")
    assert code == 0, out
    seed = capture_seed(OBJECT)
    session_dir = tmp_path / "out" / OBJECT / f"uniform-seed{seed}"
    session = open_session(session_dir)
    meta = session.meta
    assert meta.seed == seed and meta.session_id == f"uniform-seed{seed}"
    extra = meta.extra
    assert extra["object_family"] == "knot"
    assert extra["object_source"] == "catalogue"
    assert extra["object_seed_source"] == "name"
    mounting = json.loads(extra["object_mounting"])
    R = np.asarray(mounting["rotation"])
    assert R.shape == (3, 3) and np.linalg.det(R) == pytest.approx(1.0)
    assert len(mounting["translation_m"]) == 3
    expected = mount_catalogue_object(OBJECT, MountingMode.RANDOM)
    assert extra["object_mounting"] == expected.mounting.to_json()
    assert extra["object_mesh_sha256"] == expected.mesh_sha256()
    # the camera rendered the mounted mesh, and every segment carries exactly that
    assert rendered and all(m is not None for m in rendered)
    cam_verts, cam_faces = rendered[-1]
    segments = sorted(session_dir.glob("segment-*.mcap"))
    assert len(segments) == 2
    for seg in segments:
        one = open_session(session_dir)
        one.segments = [seg]  # type: ignore[misc]
        v, f = read_ply_mesh(one.attachments()[GROUND_TRUTH_ATTACHMENT])
        np.testing.assert_array_equal(v, cam_verts)
        np.testing.assert_array_equal(f, cam_faces)
    got = read_ground_truth(session.attachments())
    assert got is not None
    mesh = trimesh.Trimesh(got[0], got[1], process=False)
    assert mesh.is_watertight
    np.testing.assert_array_equal(got[0], expected.vertices)
    # re-running the same command resumes (here: finds the session complete)
    code, out = capture(tmp_path, "--object", OBJECT, "--captures-per-segment", "2")
    assert code == 0 and "3/3 poses" in out and "0 written by this run" in out
    # nbv-capture status --object finds it (status files are per object)
    status = CliRunner().invoke(main, ["status", "--object", OBJECT, "--json",
                                       "--runtime-dir", str(tmp_path / "run")])
    assert status.exit_code == 0, status.output
    [doc] = json.loads(status.output)  # a list: every session of the object (one here)
    assert doc["seed"] == seed and doc["session_dir"] == str(session_dir)


def test_resume_with_another_mounting_is_refused(tmp_path: Path) -> None:
    seed = str(capture_seed(OBJECT))
    code, out = capture(tmp_path, "--object", OBJECT, poses=2)
    assert code == 0, out
    code, out = capture(tmp_path, "--object", OBJECT, "--seed", seed, "--mounting",
                        "canonical", poses=2)
    assert code == 2
    assert "another object mounting (--mounting)" in out and "original" in out
    code, out = capture(tmp_path, "--object", OBJECT, "--seed", seed, poses=2)  # resumes
    assert code == 0 and "2/2 poses" in out and "0 written by this run" in out
    meta = open_session(tmp_path / "out" / OBJECT / f"uniform-seed{seed}").meta
    assert meta.extra["object_seed_source"] == "name"  # the first run's metadata stays


def test_explicit_seed_and_canonical_mounting(tmp_path: Path, rendered: list[Any]) -> None:
    code, out = capture(tmp_path, "--object", "gear", "--seed", "7", "--mounting",
                        "canonical", poses=1)
    assert code == 0, out
    meta = open_session(tmp_path / "out" / "gear" / "uniform-seed7").meta
    assert meta.extra["object_seed_source"] == "explicit"
    assert json.loads(meta.extra["object_mounting"]) == {
        "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "translation_m": [0.0, 0.0, 0.0]}
    from daemon.sim.catalogue import mesh_arrays

    np.testing.assert_array_equal(rendered[-1][0], mesh_arrays("gear")[0])


def test_user_mesh_session(tmp_path: Path) -> None:
    part = trimesh.creation.annulus(r_min=15.0, r_max=35.0, height=20.0)  # mm, a ring
    path = tmp_path / "washer.stl"
    part.export(path)
    code, out = capture(tmp_path, "--mesh", str(path), "--mesh-units", "mm", poses=2)
    assert code == 0, out
    session = open_session(tmp_path / "out" / "washer" /
                           f"uniform-seed{capture_seed('washer')}")
    extra = session.meta.extra
    assert (extra["object_family"], extra["object_source"]) == ("user", "mesh:washer.stl")
    got = read_ground_truth(session.attachments())
    assert got is not None
    ext = got[0].max(axis=0) - got[0].min(axis=0)
    assert 0.04 < ext.max() < 0.08  # 70 mm across, turned
    code, out = capture(tmp_path, "--mesh", str(path), "--mesh-units", "mm", "--object",
                        "ring7", poses=1)
    assert code == 0, out
    assert (tmp_path / "out" / "ring7").is_dir()


def test_user_mesh_errors(tmp_path: Path) -> None:
    big = trimesh.creation.box(extents=(25.0, 2.0, 2.0))  # 25 cm in cm: too large
    path = tmp_path / "beam.obj"
    big.export(path)
    code, out = capture(tmp_path, "--mesh", str(path))
    assert code == 2 and "--mesh needs --mesh-units" in out
    code, out = capture(tmp_path, "--mesh", str(path), "--mesh-units", "cm")
    assert code == 2
    assert "mesh beam.obj in cm as mounted (" in out and "more than the 98.0 mm" in out
    assert "--fit" in out
    assert not (tmp_path / "out" / "beam").exists()
    code, out = capture(tmp_path, "--mesh", str(path), "--mesh-units", "cm", "--fit",
                        poses=1)
    assert code == 0, out
    assert "--fit scaled beam.obj by 0.7" in out
    code, out = capture(tmp_path, "--mesh", str(path), "--mesh-units", "cm", "--object",
                        "gear")
    assert code == 2 and "'gear' is a catalogue object" in out
    result = CliRunner().invoke(main, ["run", "--object", "x", "--mounting", "random",
                                       "--out", str(tmp_path / "o")])
    assert result.exit_code == 2 and "--mounting needs --sim" in result.output


def test_run_help_documents_the_seed_and_the_mounting() -> None:
    result = CliRunner().invoke(main, ["run", "--help"])
    text = " ".join(result.output.split())
    assert "derived from the object name" in text and "SHA-256" in text
    assert "--mounting [random|canonical]" in text and "--mesh-units [mm|cm|m|in]" in text


def test_snapshot_renders_the_mounted_object_and_a_user_mesh(tmp_path: Path) -> None:
    out = tmp_path / "c.ply"
    result = CliRunner().invoke(main, ["snapshot", "--sim", "--object", "mug", "-o", str(out)])
    assert result.exit_code == 0, result.output
    header = out.read_bytes()[:2000].decode("ascii", "replace")
    assert "comment object_family: vessel" in header and '"rotation"' in header
    assert f"comment seed: {capture_seed('mug')}" in header
    path = tmp_path / "knob.obj"
    trimesh.creation.icosphere(radius=3.0).export(path)  # 6 cm across, in cm
    result = CliRunner().invoke(main, ["snapshot", "--sim", "--mesh", str(path),
                                       "--mesh-units", "cm", "-o", str(out)])
    assert result.exit_code == 0, result.output
    header = out.read_bytes()[:2000].decode("ascii", "replace")
    assert "comment object: knob" in header and "comment object_source: mesh:knob.obj" in header
