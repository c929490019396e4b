"""``nbv-rec`` through click's CliRunner (and the functions behind it)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from recordings.cli import main
from recordings.layout import list_segments
from recordings.poses import PoseGrid
from recordings.reader import find_sessions, open_session
from recordings.synthetic import write_demo_session


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    r = tmp_path_factory.mktemp("recs")
    write_demo_session(r, "bunny", n_captures=12, failed_every=5, captures_per_segment=5,
                       session_id="s-a", n_points=100)
    write_demo_session(r, "bunny", n_captures=3, seed=1, session_id="s-b", n_points=100)
    write_demo_session(r, "cube", n_captures=4, seed=2, session_id="s-c", n_points=100)
    return r


def run(*args: str, code: int = 0) -> str:
    res = CliRunner().invoke(main, list(args))
    assert res.exit_code == code, res.output
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res.output


def _torn_copy(root: Path, tmp_path: Path) -> Path:
    """A copy of session s-a whose last segment lost its second half."""
    src = root / "bunny" / "s-a"
    dst = tmp_path / "bunny" / "s-a"
    dst.mkdir(parents=True)
    for seg in list_segments(src):
        (dst / seg.name).write_bytes(seg.read_bytes())
    last = list_segments(dst)[-1]
    data = last.read_bytes()
    last.write_bytes(data[: len(data) // 2])
    return dst


def test_help_and_version() -> None:
    out = run("--help")
    for cmd in ("ls", "info", "verify", "recover", "export", "plot"):
        assert cmd in out
    assert "0.1.0" in run("--version")


def test_ls_table_and_json(root: Path) -> None:
    out = run("ls", str(root))
    assert "bunny" in out and "s-a" in out and "12/12" in out and "cube" in out
    assert "2 object(s), 3 session(s), 19 capture(s)" in out
    doc = json.loads(run("ls", "--json", str(root)))
    assert doc["objects"] == {"bunny": {"captures": 15, "sessions": {"s-a": 12, "s-b": 3}},
                              "cube": {"captures": 4, "sessions": {"s-c": 4}}}
    assert doc["totals"]["captures"] == 19
    s_a = next(s for s in doc["sessions"] if s["session_id"] == "s-a")
    assert len(s_a["segments"]) == 3 and s_a["finalized"] and s_a["planned_poses"] == 12


def test_ls_counts_footerless_segments_by_scanning(root: Path, tmp_path: Path) -> None:
    d = _torn_copy(root, tmp_path)
    doc = json.loads(run("ls", "--json", str(d)))
    (s,) = doc["sessions"]
    assert not s["finalized"]
    expected = len(list(open_session(d).captures()))
    assert s["captures"] == expected < 12


def test_info_json(root: Path) -> None:
    doc = json.loads(run("info", "--json", str(root / "bunny" / "s-a")))
    (s,) = doc["sessions"]
    assert s["captures"] == {"complete": 12, "ok": 10, "failed": 2, "incomplete": 0,
                             "first_index": 0, "last_index": 11, "reached_tolerance": 10}
    topics = {t["topic"]: t for t in s["topics"]}
    assert topics["/topo_nbv/capture"]["messages"] == 12
    assert topics["/topo_nbv/cloud"]["schema"] == "sensor_msgs/msg/PointCloud2"
    assert topics["/topo_nbv/cloud"]["messages"] == 10
    assert s["meta"]["planned_poses"] == 12 and s["meta"]["rig"]["yaw"]["motor_id"] == 2
    caps = list(open_session(root / "bunny" / "s-a").captures())
    assert s["pose_ranges"]["yaw_ticks"] == [min(c.yaw_ticks for c in caps),
                                             max(c.yaw_ticks for c in caps)]
    assert set(s["metadata"]) == {"topo_nbv.session", "topo_nbv.rig", "topo_nbv.segment"}
    assert doc["objects"] == {"bunny": {"captures": 12, "sessions": {"s-a": 12}}}
    text = run("info", str(list_segments(root / "cube" / "s-c")[0]))
    assert "/topo_nbv/capture" in text and "object cube" in text


def test_verify_ok_and_damaged(root: Path, tmp_path: Path) -> None:
    out = run("verify", str(root))
    assert out.count("OK ") == 3 and "FAILED" in out
    doc = json.loads(run("verify", "--json", str(root)))
    assert doc["ok"] is True and len(doc["sessions"]) == 3
    d = _torn_copy(root, tmp_path)
    doc = json.loads(run("verify", "--json", str(d), code=1))
    (s,) = doc["sessions"]
    assert not doc["ok"] and not s["ok"]
    assert any("truncated" in p for p in s["problems"])
    assert any("incomplete" in p for p in s["problems"])
    out = run("verify", str(d), code=1)
    assert "DAMAGED" in out


def test_verify_reports_duplicates_and_gaps(root: Path, tmp_path: Path) -> None:
    d = tmp_path / "bunny" / "s-a"
    d.mkdir(parents=True)
    segs = list_segments(root / "bunny" / "s-a")
    (d / "segment-00000.mcap").write_bytes(segs[0].read_bytes())  # indices 0..4
    (d / "segment-00001.mcap").write_bytes(segs[2].read_bytes())  # indices 10, 11
    (d / "segment-00002.mcap").write_bytes(segs[2].read_bytes())  # again
    doc = json.loads(run("verify", "--json", str(d), code=1))
    (s,) = doc["sessions"]
    assert s["duplicates"] == [10, 11]
    assert s["missing"] == [5, 6, 7, 8, 9]


def test_recover(root: Path, tmp_path: Path) -> None:
    d = _torn_copy(root, tmp_path)
    torn = list_segments(d)[-1]
    out_file = tmp_path / "recovered.mcap"
    out = run("recover", str(torn), "-o", str(out_file))
    saved = len(list(open_session(torn).captures()))
    assert f"saved {saved} capture(s), lost 1" in out
    assert json.loads(run("verify", "--json", str(out_file)))["ok"] is True
    assert [c.index for c in open_session(out_file).captures()] == [
        c.index for c in open_session(torn).captures()]
    # never overwrites
    out = run("recover", str(torn), "-o", str(out_file), code=1)
    assert "already exists" in out


def test_export_ply_and_pcd(root: Path, tmp_path: Path) -> None:
    import open3d as o3d

    session = root / "cube" / "s-c"
    cap = next(c for c in open_session(session).captures() if c.index == 2)
    ply = tmp_path / "c2.ply"
    assert "100 points" in run("export", str(session), "--capture", "2", "--format", "ply",
                               "-o", str(ply))
    pts = np.asarray(o3d.io.read_point_cloud(ply).points)
    np.testing.assert_allclose(pts, cap.points_m, atol=1e-6)
    pcd = tmp_path / "c2.pcd"
    run("export", str(list_segments(session)[0]), "--capture", "2", "--format", "pcd",
        "--frame", "object", "--ascii", "-o", str(pcd))
    assert pcd.read_text().startswith("# .PCD")
    obj = np.asarray(o3d.io.read_point_cloud(pcd).points)
    rig = open_session(session).meta.rig
    back = (obj - rig.object_from_camera(cap.yaw_ticks, cap.pitch_ticks)[:3, 3]) @ \
        rig.object_from_camera(cap.yaw_ticks, cap.pitch_ticks)[:3, :3]
    np.testing.assert_allclose(back, cap.points_m, atol=1e-5)


def test_export_errors(root: Path, tmp_path: Path) -> None:
    session = str(root / "bunny" / "s-a")
    out = run("export", session, "--capture", "4", "--format", "ply", "-o",
              str(tmp_path / "x.ply"), code=2)
    assert "FAILED" in out  # failed_every=5 -> capture 4 failed
    out = run("export", session, "--capture", "99", "--format", "ply", "-o",
              str(tmp_path / "x.ply"), code=2)
    assert "no complete capture 99" in out
    out = run("export", session, "--capture", "0", "--format", "pcd", "-o",
              str(tmp_path / "x.ply"), code=2)
    assert "must end in .pcd" in out


def test_plot(root: Path, tmp_path: Path) -> None:
    png = tmp_path / "poses.png"
    out = run("plot", str(root), "-o", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "19 pose(s)" not in out  # failed ones are not poses
    assert "17 pose(s) from 3 session(s), 2 failed" in out


def test_user_errors_have_no_traceback(tmp_path: Path) -> None:
    bad = tmp_path / "segment-00000.mcap"
    bad.write_text("not mcap")
    for cmd in ("info", "verify"):
        out = run(cmd, str(bad), code=2)
        assert "not an MCAP file" in out and str(bad) in out and "Traceback" not in out
    out = run("ls", str(tmp_path))
    assert "! segment-00000.mcap" in out and "not an MCAP file" in out
    out = run("info", str(tmp_path / "empty"), code=2)  # click: path does not exist
    (tmp_path / "empty").mkdir()
    out = run("verify", str(tmp_path / "empty"), code=2)
    assert "no recordings found" in out


def test_find_sessions_uses_metadata(root: Path) -> None:
    refs = find_sessions(root)
    assert [(r.object_name, r.session_id) for r in refs] == [
        ("bunny", "s-a"), ("bunny", "s-b"), ("cube", "s-c")]
    assert find_sessions(root / "cube" / "s-c")[0].session_id == "s-c"


def test_pose_grid_agrees_with_trainer_action_grid() -> None:
    """Two implementations of the bucket grid (recordings must not import the trainer)."""
    from trainer.actions import ActionGrid

    grid, ref = PoseGrid(), ActionGrid()
    rng = np.random.default_rng(5)
    poses = [(int(y), int(p)) for y, p in zip(rng.integers(0, 4097, 2000),
                                               rng.integers(1000, 3100, 2000), strict=True)]
    poses += [(0, 1024), (4096, 3072), (4095, 2048), (2048, 1023)]
    for yaw, pitch in poses:
        b = ref.bucket_of(yaw, pitch)
        mine = grid.pitch_bucket(pitch)
        if b is None:
            assert mine is None
        else:
            assert mine is not None
            assert ref.index(grid.yaw_bucket(yaw), mine) == b
    counts = grid.count(poses)
    assert counts.counts.sum() + counts.out_of_range == len(poses)
    assert grid.yaw_bucket(0) == grid.yaw_bucket(4096)


def test_synth_writes_a_session(tmp_path: Path) -> None:
    out = run("synth", str(tmp_path), "--object", "cup", "--captures", "3",
              "--failed-every", "2", "--size", "32", "24")
    d = Path(out.strip())
    assert d.parent == tmp_path / "cup"
    caps = list(open_session(d).captures(load_depth=True))
    assert [c.ok for c in caps] == [True, False, True]
    assert caps[0].depth is not None and caps[0].depth.shape == (24, 32)
    out = run("synth", str(tmp_path), "--object", "bad/name", code=2)
    assert "not usable as a directory name" in out
