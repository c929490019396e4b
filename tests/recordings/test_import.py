"""``nbv-rec import``: generated release trees (ascii and binary PCD, malformed files)
become sessions that verify, import identically from both encodings, resume without
duplicates, and are ingested by the trainer (``nbv-train views build``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import click
import numpy as np
from click.testing import CliRunner

from recordings.cli_import import import_cmd
from recordings.importer import IMPORT_SOURCE, SESSION_ID, import_release
from recordings.pcd import pcd_bytes, write_pcd
from recordings.reader import open_session
from recordings.rig import RigGeometry, transform_points
from recordings.types import Capture
from recordings.verify import verify

RIG = RigGeometry()
POSES = [(0, 1024), (431, 1479), (1078, 2162), (2048, 2048), (2803, 2617), (3880, 3072)]
MTIME_NS = 1_600_000_000_000_000_000


def release_cloud(yaw: int, pitch: int, n: int = 150, seed: int = 0) -> np.ndarray:
    """What the release stores for a view: the camera-facing half of a 5 cm sphere in the
    rig frame (object centre at the origin), as the pose turns it."""
    rng = np.random.default_rng(seed + yaw * 7 + pitch)
    d = rng.normal(size=(n * 2, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    p_rig = transform_points(np.linalg.inv(RIG.object_from_rig(yaw, pitch)), 0.05 * d)
    cam_in_rig = RIG.rig_from_camera()[:3, 3]
    facing = ((cam_in_rig - p_rig) * p_rig).sum(axis=1) > 0
    return p_rig[facing][:n].astype(np.float32)


def make_tree(root: Path, encoding: str, poses: list[tuple[int, int]] = POSES,
              name: str = "bunny") -> Path:
    d = root / name
    d.mkdir(parents=True)
    for i, (y, p) in enumerate(poses):
        f = write_pcd(d / f"{y}_{p}.pcd", release_cloud(y, p), encoding)
        os.utime(f, ns=(MTIME_NS + i * 10**9, MTIME_NS + i * 10**9))
    return d


def captures(session: Path) -> list[Capture]:
    return list(open_session(session).captures())


def key(c: Capture) -> tuple[object, ...]:
    return (c.index, c.status, c.yaw_ticks, c.pitch_ticks, c.goal_yaw_ticks,
            c.goal_pitch_ticks, c.stamp_ns, c.failure_reason, c.points_m.tobytes())


def test_ascii_and_binary_trees_import_to_identical_captures(tmp_path: Path) -> None:
    results = {}
    for enc in ("ascii", "binary"):
        src = make_tree(tmp_path / f"src-{enc}", enc)
        res = import_release(src, tmp_path / f"out-{enc}", fsync=False)
        assert res.ok and res.imported == len(POSES)
        (obj,) = res.objects
        assert obj.object_name == "bunny"
        assert obj.session_dir == tmp_path / f"out-{enc}" / "bunny" / SESSION_ID
        assert verify(obj.session_dir).ok
        results[enc] = captures(obj.session_dir)
    a, b = results["ascii"], results["binary"]
    assert [key(c) for c in a] == [key(c) for c in b]
    # indices follow the files' times; the poses are the names' ticks
    assert [(c.yaw_ticks, c.pitch_ticks) for c in a] == POSES
    assert [c.index for c in a] == list(range(len(POSES)))
    assert all(c.ok and c.reached_tolerance and c.depth is None for c in a)
    assert a[0].stamp_ns == MTIME_NS


def test_clouds_go_back_to_the_camera_frame_and_tf_maps_them_to_the_object(
    tmp_path: Path,
) -> None:
    src = make_tree(tmp_path / "src", "binary")
    (obj,) = import_release(src, tmp_path / "out", fsync=False).objects
    reader = open_session(obj.session_dir)
    for c in reader.captures():
        release = release_cloud(c.yaw_ticks, c.pitch_ticks)
        back = transform_points(reader.meta.rig.rig_from_camera(), c.points_m)
        assert np.allclose(back, release, atol=1e-6)
        in_object = transform_points(reader.meta.rig.object_from_camera(
            c.yaw_ticks, c.pitch_ticks), c.points_m)
        assert np.allclose(np.linalg.norm(in_object, axis=1), 0.05, atol=1e-5)


def test_session_metadata_records_the_release_conventions(tmp_path: Path) -> None:
    src = make_tree(tmp_path / "src", "ascii")
    (obj,) = import_release(src, tmp_path / "out", fsync=False).objects
    meta = open_session(obj.session_dir).meta
    assert meta.object_name == "bunny" and meta.session_id == SESSION_ID
    assert meta.planned_poses == len(POSES) and meta.intrinsics is None
    assert meta.rig == RigGeometry()
    ex = meta.extra
    assert ex["import_source"] == IMPORT_SOURCE and ex["rig"] == "hardware"
    assert ex["import_cloud_frame"] == "rig" and ex["import_source_dir"] == "bunny"
    assert ex["release_tick_to_angle"] == "angle = tick * 2*pi / 4095 - pi (both axes)"
    assert "pitch about X" in ex["release_rotation"]
    assert ex["release_crop_half_extent_m"] == "0.1"


def write_bad_files(d: Path) -> dict[str, str]:
    """Malformed files next to good ones; name -> words of the reason."""
    good = pcd_bytes(release_cloud(100, 2000), "binary")
    (d / "100_2000.pcd").write_bytes(good[:-10])  # truncated
    pts = release_cloud(200, 2000)
    n = len(pts)
    text = pcd_bytes(pts, "ascii").decode()
    (d / "200_2000.pcd").write_text(text.replace(f"POINTS {n}", f"POINTS {n + 1}")
                                    .replace(f"WIDTH {n}", f"WIDTH {n + 1}"))  # claims more
    (d / "300_2000.pcd").write_text(text.replace("FIELDS x y z", "FIELDS x y q"))  # field
    lines = text.splitlines()
    lines[-1] = "nan 0 0"
    (d / "400_2000.pcd").write_text("\n".join(lines) + "\n")  # non-finite
    (d / "500_2000.pcd").write_bytes(pcd_bytes(release_cloud(500, 2000) + 0.5, "binary"))
    (d / "union.pcd").write_bytes(good)  # not a pose name
    (d / "600_4000.pcd").write_bytes(good)  # pitch beyond the limits
    (d / "notes.txt").write_text("not a cloud\n")
    return {"100_2000.pcd": "truncated", "200_2000.pcd": "claims more points",
            "300_2000.pcd": "no field 'z'", "400_2000.pcd": "non-finite",
            "500_2000.pcd": "outside the rig's crop box", "union.pcd": "{yaw}_{pitch}",
            "600_4000.pcd": "pitch 4000 outside 1024..3072"}


def run(*args: str) -> tuple[int, str, str]:
    result = CliRunner().invoke(import_cmd, list(args), catch_exceptions=False)
    return result.exit_code, result.stdout, result.stderr


def test_bad_files_are_reported_by_name_and_skipped_and_rerun_adds_only_the_missing(
    tmp_path: Path,
) -> None:
    src = make_tree(tmp_path / "src", "ascii", POSES[:4])
    expected = write_bad_files(src)
    (src / "700_2000.pcd").write_bytes(pcd_bytes(np.zeros((0, 3)), "ascii"))  # empty
    out = tmp_path / "out"
    code, stdout, stderr = run(str(src), "--out", str(out), "--no-fsync", "--no-progress")
    assert code == 2
    assert "bunny: 5 imported, 1 of them empty (recorded FAILED), 7 bad (skipped), 1 " \
           "non-PCD file(s) ignored; 5 capture(s)" in stdout
    for name, words in expected.items():
        line = next(ln for ln in stderr.splitlines() if f"/{name}: " in ln)
        assert words in line, line
    session = out / "bunny" / SESSION_ID
    assert verify(session).ok
    caps = captures(session)
    assert [c.ok for c in caps] == [True] * 4 + [False]
    assert caps[4].failure_reason == "release file 700_2000.pcd holds no points"
    # rerun: nothing is missing, nothing is written (no new segment)
    code, stdout, _ = run(str(src), "--out", str(out), "--no-fsync", "--json")
    doc = json.loads(stdout)
    assert code == 2 and doc["objects"][0]["imported"] == 0
    assert doc["objects"][0]["already"] == 5 and len(doc["objects"][0]["bad"]) == 7
    assert len(list(session.glob("segment-*.mcap"))) == 1
    # fix two files, add a new one: only those three are added, with the next indices
    for name in ("100_2000.pcd", "400_2000.pcd"):
        y, p = (int(v) for v in name[:-4].split("_"))
        write_pcd(src / name, release_cloud(y, p), "binary")
    for name in ("200_2000.pcd", "300_2000.pcd", "500_2000.pcd", "union.pcd",
                 "600_4000.pcd"):
        (src / name).unlink()
    write_pcd(src / "3000_1500.pcd", release_cloud(3000, 1500), "ascii")
    code, stdout, _ = run(str(src), "--out", str(out), "--no-fsync")
    assert code == 0, stdout
    assert "3 imported, 5 already in the session" in stdout
    caps = captures(session)
    assert [c.index for c in caps] == list(range(8))
    poses = [(c.yaw_ticks, c.pitch_ticks) for c in caps]
    assert len(set(poses)) == 8 and (3000, 1500) in poses and (100, 2000) in poses
    # planned: the pose files of the first run (two were deleted since): a note, not damage
    v = verify(session)
    assert v.ok and "unfinished: 8 of 10 planned poses recorded" in v.notes
    assert open_session(session).meta.planned_poses == 10


def test_interrupted_import_is_repaired_and_completed(tmp_path: Path) -> None:
    from recordings.writer import SessionWriter

    src = make_tree(tmp_path / "src", "binary")
    out = tmp_path / "out"
    (obj,) = import_release(src, out, fsync=False).objects
    # simulate a kill after three captures: a footerless copy of the first three
    session = obj.session_dir
    reader = open_session(session)
    first = list(reader.captures())[:3]
    for p in session.iterdir():
        p.unlink()
    w = SessionWriter(session, reader.meta, fsync=False)
    for c in first:
        w.write_capture(c)
    w.abort()
    assert not verify(session).ok
    res = import_release(src, out, fsync=False)
    (o,) = res.objects
    assert o.already == 3 and o.imported == 3 and len(o.repaired) == 1
    assert verify(session).ok
    assert sorted((c.yaw_ticks, c.pitch_ticks) for c in captures(session)) == sorted(POSES)


def test_a_tree_of_object_directories_and_bad_sources(tmp_path: Path) -> None:
    root = tmp_path / "release"
    make_tree(root, "ascii", POSES[:2], name="mug")
    make_tree(root, "binary", POSES[2:4], name="Stanford bunny")
    (root / "empty-dir").mkdir()
    out = tmp_path / "out"
    code, stdout, _ = run(str(root), "--out", str(out), "--no-fsync")
    assert code == 0
    assert "Stanford_bunny: 2 imported" in stdout and "mug: 2 imported" in stdout
    assert {p.parent.name for p in out.glob("*/release")} == {"mug", "Stanford_bunny"}
    code, _, stderr = run(str(root), "--out", str(out), "--object", "x")
    assert code == 2 and "names a single one" in stderr
    code, _, stderr = run(str(root / "empty-dir"), "--out", str(out))
    assert code == 2 and "no .pcd files" in stderr
    code, _, stderr = run(str(root / "mug"), "--out", str(out), "--object", "a/b")
    assert code == 2 and "not usable as a directory name" in stderr
    code, _, stderr = run(str(root / "mug"), "--out", str(out), "--frame", "camera")
    assert code == 2 and "--frame rig" in stderr


def test_registered_on_a_group_and_ingested_by_the_trainer(tmp_path: Path) -> None:
    from trainer.cli import main as nbv_train

    @click.group()
    def group() -> None:
        pass

    group.add_command(import_cmd)
    src = make_tree(tmp_path / "src", "ascii")
    rec = tmp_path / "rec"
    r = CliRunner().invoke(group, ["import", str(src), "--out", str(rec), "--no-fsync"])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(nbv_train, ["views", "build", "--recordings", str(rec), "--store",
                                       str(tmp_path / "store"), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    (entry,) = doc["objects"]
    assert entry["object"] == "bunny" and entry["status"] == "built"
    assert entry["n_views"] == len(POSES)


def test_camera_frame_files(tmp_path: Path) -> None:
    src = tmp_path / "src" / "cube"
    src.mkdir(parents=True)
    cam = transform_points(np.linalg.inv(RIG.rig_from_camera()), release_cloud(0, 2048))
    write_pcd(src / "0_2048.pcd", cam, "binary")
    (obj,) = import_release(src, tmp_path / "out", frame="camera", fsync=False).objects
    (c,) = captures(obj.session_dir)
    assert np.allclose(c.points_m, cam, atol=1e-7)
    assert open_session(obj.session_dir).meta.extra["import_cloud_frame"] == "camera"


def test_a_foreign_session_or_a_held_lock_is_refused_untouched(tmp_path: Path) -> None:
    import fcntl

    from recordings.synthetic import write_demo_session

    src = make_tree(tmp_path / "src", "ascii", POSES[:2])
    out = tmp_path / "out"
    foreign = write_demo_session(out, "bunny", n_captures=2, session_id=SESSION_ID)
    before = {p.name: p.read_bytes() for p in foreign.iterdir()}
    code, _, stderr = run(str(src), "--out", str(out), "--no-fsync")
    assert code == 2 and "not imported from the release" in stderr
    assert {p.name: p.read_bytes() for p in foreign.iterdir()} == before
    other = tmp_path / "out2"
    lock = other / "bunny" / f".{SESSION_ID}.lock"
    lock.parent.mkdir(parents=True)
    with lock.open("w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        code, _, stderr = run(str(src), "--out", str(other), "--no-fsync")
    assert code == 2 and "another process is writing this session" in stderr
    assert not (other / "bunny" / SESSION_ID).exists()


def test_the_import_and_the_capture_daemon_meet_on_one_session_lock(tmp_path: Path) -> None:
    """The daemon's session lock (taken through a symlinked spelling of the output
    directory) keeps an import out of the same session."""
    from daemon.lock import FileLock
    from recordings.layout import session_lock_path

    src = make_tree(tmp_path / "src", "ascii", POSES[:2])
    real = tmp_path / "real"
    (real / "bunny").mkdir(parents=True)
    link = tmp_path / "link"
    link.symlink_to(real, target_is_directory=True)
    with FileLock(session_lock_path(link / "bunny" / SESSION_ID), "capture session"):
        code, _, stderr = run(str(src), "--out", str(real), "--no-fsync")
    assert code == 2 and "another process is writing this session" in stderr
    assert not (real / "bunny" / SESSION_ID).exists()
    code, _, _ = run(str(src), "--out", str(real), "--no-fsync")
    assert code == 0 and (real / "bunny" / SESSION_ID).is_dir()
