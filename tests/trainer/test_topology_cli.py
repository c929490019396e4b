"""``nbv-train betti``: one cloud's Betti numbers and value, text and JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from trainer.cli import main
from trainer.testing.surfaces import torus_cloud
from trainer.topology import compute_betti, topological_value


@pytest.fixture(scope="module")
def cloud() -> np.ndarray:
    return torus_cloud(1200, np.random.default_rng(1))


def test_json_is_one_object_with_the_numbers(cloud: np.ndarray, tmp_path: Path) -> None:
    path = tmp_path / "c.npy"
    np.save(path, cloud)
    res = CliRunner().invoke(main, ["betti", str(path), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output)
    want = compute_betti(cloud)
    assert doc["beta0"] == list(want.beta0) and doc["beta1"] == list(want.beta1)
    assert doc["radii"] == [0.002, 0.003, 0.004] and doc["n_points"] == 1200
    assert doc["V"] == pytest.approx(topological_value(want))


def test_text_ply_radii_and_voxel(cloud: np.ndarray, tmp_path: Path) -> None:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(cloud)
    path = tmp_path / "c.ply"
    o3d.io.write_point_cloud(path, pcd)
    res = CliRunner().invoke(main, ["betti", str(path), "--radii", "0.0025,0.004"])
    assert res.exit_code == 0, res.output
    want = compute_betti(cloud, (0.0025, 0.004))
    assert f"{want.beta1[0]:>8d}" in res.output and "V (alpha=0.15)" in res.output
    res = CliRunner().invoke(main, ["betti", str(path), "--voxel", "0.002", "--json"])
    doc = json.loads(res.output)
    assert res.exit_code == 0 and doc["n_points"] < 1200 and doc["voxel_m"] == 0.002


def test_user_errors_are_messages_not_tracebacks(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npy"
    np.save(bad, np.zeros((4, 2)))
    res = CliRunner().invoke(main, ["betti", str(bad)])
    assert res.exit_code == 2 and "shape (N, 3)" in res.output and "Traceback" not in res.output
    nan = tmp_path / "nan.npy"
    np.save(nan, np.array([[0.0, np.nan, 0.0]]))
    res = CliRunner().invoke(main, ["betti", str(nan)])
    assert res.exit_code == 2 and "non-finite" in res.output
    res = CliRunner().invoke(main, ["betti", str(bad), "--radii", "0.004,0.002"])
    assert res.exit_code == 2 and "increasing" in res.output
    other = tmp_path / "c.xyz"
    other.write_text("0 0 0\n")
    res = CliRunner().invoke(main, ["betti", str(other)])
    assert res.exit_code == 2 and "unknown cloud format" in res.output
