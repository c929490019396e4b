"""``nbv-train tur`` and ``nbv-train views``: files written, view names, clean errors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from trainer.actions import ActionGrid
from trainer.cli import main
from trainer.errors import ConfigError
from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, write_session
from trainer.views.store import ViewStore
from trainer.views.tur_stage import parse_view

GRID = ActionGrid()
PATCH = [GRID.index(y, p) for y in range(4) for p in range(3, 6)]


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rec")
    scene = SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=5))
    write_session(
        root / "block" / "s1",
        scene,
        [GRID.centre_ticks(a) for a in PATCH],
        np.random.default_rng(0),
        max_error_deg=2.0,
        max_error_m=0.002,
    )
    return root


def invoke(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.output


def invoke_stdout(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    return result.exit_code, result.stdout


def test_parse_view_forms() -> None:
    assert parse_view("3,4", GRID) == 34
    assert parse_view(" 19 , 9 ", GRID) == 199
    assert parse_view("a:57", GRID) == 57
    assert parse_view("t:4096,1024", GRID) == parse_view("t:0,1024", GRID) == 0
    assert parse_view("t:4095,3072", GRID) == 199
    for bad, msg in [
        ("20,0", "bucket outside"),
        ("a:200", "action outside"),
        ("t:0,1000", "outside 1024..3072"),
        ("x", "expected Y,P"),
        ("a:x", "integer"),
    ]:
        with pytest.raises(ConfigError, match=msg):
            parse_view(bad, GRID)


def test_tur_writes_union_and_preview(rec: Path, tmp_path: Path) -> None:
    out = tmp_path / "union.ply"
    code, text = invoke(
        "tur",
        "--recordings",
        str(rec),
        "--object",
        "block",
        "--views",
        "0,3",
        "1,4",
        "a:25",
        "-o",
        str(out),
    )
    assert code == 0, text
    assert out.is_file() and out.with_suffix(".png").is_file()
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    import open3d as o3d

    pts = np.asarray(o3d.io.read_point_cloud(out).points)
    views = ViewStore.open(rec / ".viewstore").views("block")
    expected = views.union([3, 14, 25])
    assert pts.shape == expected.shape
    np.testing.assert_allclose(pts, expected, atol=1e-6)
    assert f"wrote {len(expected)} points of 3 views" in text


def test_tur_pairwise_npy_and_pcd(rec: Path, tmp_path: Path) -> None:
    code, text = invoke(
        "tur",
        "--recordings",
        str(rec),
        "--object",
        "block",
        "--mode",
        "pairwise",
        "--views",
        "t:102,1740",
        "--views",
        "1,3",
        "-o",
        str(tmp_path / "u.npy"),
        "--no-preview",
    )
    assert code == 0, text
    assert np.load(tmp_path / "u.npy").shape[1] == 3
    assert not (tmp_path / "u.png").exists()
    assert "pairwise/union: 2 views, 1 registrations" in text
    code, text = invoke(
        "tur",
        "--recordings",
        str(rec),
        "--object",
        "block",
        "--views",
        "0,3",
        "-o",
        str(tmp_path / "u.pcd"),
        "--store",
        str(tmp_path / "st"),
        "--voxel-m",
        "0",
    )
    assert code == 0, text
    assert (tmp_path / "u.pcd").is_file() and (tmp_path / "st" / "index.json").is_file()


def test_tur_user_errors_are_clean(rec: Path, tmp_path: Path) -> None:
    base = ["tur", "--recordings", str(rec), "--object", "block", "-o", str(tmp_path / "u.ply")]
    code, text = invoke(*base, "--views", "10,5")
    assert code == 2 and "no capture in bucket(s) 10,5 (a:105)" in text
    assert "Traceback" not in text
    code, text = invoke(*base, "--views", "nonsense")
    assert code == 2 and "expected Y,P" in text
    code, text = invoke(
        "tur",
        "--recordings",
        str(rec),
        "--object",
        "ghost",
        "--views",
        "0,3",
        "-o",
        str(tmp_path / "u.ply"),
    )
    assert code == 2 and "'ghost'" in text
    code, text = invoke(*base[:-2], "--views", "0,3", "-o", str(tmp_path / "u.xyz"))
    assert code == 2 and "unknown cloud format" in text


def test_views_build_show_check(rec: Path, tmp_path: Path) -> None:
    store = tmp_path / "store"
    code, text = invoke_stdout(
        "views", "build", "--recordings", str(rec), "--store", str(store), "--json"
    )
    assert code == 0, text
    doc = json.loads(text)
    (obj,) = doc["objects"]
    assert obj["object"] == "block" and obj["status"] == "built"
    assert obj["n_views"] == len(PATCH) and len(obj["empty_actions"]) == 200 - len(PATCH)
    code, text = invoke("views", "show", "--store", str(store))
    assert code == 0 and f"block: {len(PATCH)} views" in text and "coverage:" in text
    code, text = invoke_stdout("views", "show", "--store", str(store), "--json")
    assert json.loads(text)["objects"]["block"]["n_views"] == len(PATCH)
    code, text = invoke("views", "check", "--recordings", str(rec), "--store", str(store))
    assert code == 0 and "block: current" in text
    code, text = invoke(
        "views", "check", "--recordings", str(rec), "--store", str(store), "--voxel-m", "0.001"
    )
    assert code == 1 and "STALE" in text
    code, text = invoke("views", "show", "--store", str(tmp_path))
    assert code == 2 and "not a view store" in text
