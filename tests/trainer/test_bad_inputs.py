"""Issue 19, items 5 and 8 (trainer): bad input is a message naming it and exit status 2.

The cloud reader agrees with open3d on every well-formed PLY/PCD open3d writes, and
refuses every malformed one (open3d reads a truncated file, or one whose header claims
more points than it holds, into uninitialised memory). Non-finite option values, a
corrupted or foreign hash table, an unwritable view store: messages, never tracebacks.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from trainer.cli import main
from trainer.cloudio import MAX_ABS_COORDINATE_M, read_cloud
from trainer.errors import CloudFileError, HashDbError, StoreError
from trainer.hashtable.db import Entry, HashDB, ObjectRecord, TableSettings, load_tables


def invoke(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(main, list(args))
    assert res.exception is None or isinstance(res.exception, SystemExit), res.exception
    return res.exit_code, res.output


def _cloud(n: int = 300, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, 0.05, (n, 3)) + np.array([0.0, 0.0, 0.5])


def _open3d_files(tmp: Path, pts: np.ndarray) -> list[Path]:
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(pts)
    pcd.colors = o3d.utility.Vector3dVector(np.full_like(pts, 0.5))  # more properties
    out = []
    for name, ascii_, compressed in (("a.ply", True, False), ("b.ply", False, False),
                                     ("a.pcd", True, False), ("b.pcd", False, False),
                                     ("c.pcd", False, True)):
        p = tmp / name
        assert o3d.io.write_point_cloud(p, pcd, write_ascii=ascii_, compressed=compressed)
        out.append(p)
    return out


def test_reader_agrees_with_open3d_on_well_formed_files(tmp_path: Path) -> None:
    import open3d as o3d

    pts = _cloud()
    for path in _open3d_files(tmp_path, pts):
        ours = read_cloud(path)
        theirs = np.asarray(o3d.io.read_point_cloud(path).points)
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-6, err_msg=path.name)
        np.testing.assert_allclose(ours, pts, atol=1e-5, err_msg=path.name)


def _malformed(tmp: Path) -> list[Path]:
    """At least 50 malformed cloud files."""
    pts = _cloud(200)
    files = _open3d_files(tmp, pts)
    out: list[Path] = []
    rng = np.random.default_rng(7)
    for src in files:
        raw = src.read_bytes()
        body = raw.index(b"end_header") + 11 if src.suffix == ".ply" else raw.index(b"DATA")
        # truncated inside the data, at 8 random offsets each
        for k, cut in enumerate(rng.integers(body + 2, len(raw) - 30, 8)):
            p = tmp / f"trunc{k}-{src.name}"
            p.write_bytes(raw[:int(cut)])
            out.append(p)
        # truncated inside the header
        p = tmp / f"head-{src.name}"
        p.write_bytes(raw[:body // 2])
        out.append(p)
    for src, old, new in ((files[0], b"element vertex 200", b"element vertex 900"),
                          (files[1], b"element vertex 200", b"element vertex 900"),
                          (files[2], b"POINTS 200", b"POINTS 900"),
                          (files[3], b"POINTS 200", b"POINTS 900"),
                          (files[4], b"POINTS 200", b"POINTS 900"),
                          (files[1], b"element vertex 200", b"element vertex -3"),
                          (files[1], b"property double x", b"property quad x"),
                          (files[1], b"binary_little_endian", b"binary_middle_endian"),
                          (files[2], b"FIELDS x y z", b"FIELDS a b c"),
                          (files[0], b"element vertex 200", b"element vertex 0")):
        raw = src.read_bytes()
        assert old in raw, (src.name, old)
        p = tmp / f"hdr{len(out)}-{src.name}"
        p.write_bytes(raw.replace(old, new, 1))
        out.append(p)
    for name, arr in (("nan.npy", np.array([[0.0, np.nan, 0.0]])),
                      ("inf.npy", np.array([[np.inf, 0.0, 0.0]])),
                      ("huge.npy", np.array([[0.0, 0.0, 1e21]])),
                      ("big.npy", np.array([[2 * MAX_ABS_COORDINATE_M, 0.0, 0.0]])),
                      ("cols.npy", np.zeros((5, 4))), ("empty.npy", np.zeros((0, 3)))):
        p = tmp / name
        np.save(p, arr)
        out.append(p)
    (tmp / "zero.ply").write_bytes(b"")
    (tmp / "text.pcd").write_text("hello\n")
    out += [tmp / "zero.ply", tmp / "text.pcd"]
    return out


def test_malformed_clouds_fail_loudly(tmp_path: Path) -> None:
    files = _malformed(tmp_path)
    assert len(files) >= 50
    for p in files:
        with pytest.raises(CloudFileError) as err:
            read_cloud(p)
        assert str(p) in str(err.value) and err.value.path == p
    # the CLI: one line naming the file, exit 2 (a sample: each call loads the kernels)
    for p in files[::9]:
        code, out = invoke("betti", str(p))
        assert code == 2 and str(p) in out and "Traceback" not in out, (p.name, out)


def test_non_finite_option_values_are_refused(tmp_path: Path) -> None:
    cloud = tmp_path / "c.npy"
    np.save(cloud, _cloud())
    for args, name in ((("betti", str(cloud), "--voxel", "nan"), "--voxel"),
                       (("betti", str(cloud), "--alpha", "nan"), "--alpha"),
                       (("betti", str(cloud), "--radii", "0.002,nan"), "--radii"),
                       (("predict", "--model", str(cloud), "--cloud", str(cloud),
                         "--yaw", "inf", "--pitch", "2048"), "--yaw"),
                       (("predict", "--model", str(cloud), "--cloud", str(cloud),
                         "--yaw", "2048", "--pitch", "nan"), "--pitch"),
                       (("train", "--db", str(cloud), "-o", str(tmp_path / "m.pt"),
                         "--lr", "inf"), "--lr")):
        code, out = invoke(*args)
        assert code == 2 and name in out and "Traceback" not in out, (args, out)


def _table(path: Path) -> None:
    with HashDB.open(path) as db:
        db.ensure_settings(TableSettings((0.002, 0.003), None, "global"))
        db.ensure_object(ObjectRecord("o", "k", 4, (0, 1, 2, 3), None, "global"))
        db.add([Entry("o", a, b, 10, (1, 1), (0, 0), 0.1)
                for a in range(4) for b in range(a, 4)])


def test_corrupted_hash_table_is_a_message(tmp_path: Path) -> None:
    good = tmp_path / "t.sqlite"
    _table(good)
    assert load_tables(good)["o"].betti.shape == (4, 4, 2, 2)
    raw = good.read_bytes()
    damaged = []
    for k, (lo, n) in enumerate(((len(raw) // 2, 200), (100, 50), (0, 16))):
        b = bytearray(raw)
        for i in range(lo, lo + n):
            b[i] ^= 0xFF
        p = tmp_path / f"bad{k}.sqlite"
        p.write_bytes(bytes(b))
        damaged.append(p)
    trunc = tmp_path / "trunc.sqlite"
    trunc.write_bytes(raw[:3000])
    rowbad = tmp_path / "row.sqlite"
    rowbad.write_bytes(raw)
    with sqlite3.connect(rowbad) as c:
        c.execute("UPDATE betti SET beta0 = 'not json' WHERE a = 1")
    for p in [*damaged, trunc, rowbad]:
        with pytest.raises(HashDbError) as err:
            load_tables(p)
        assert str(p) in str(err.value)
        code, out = invoke("train", "--db", str(p), "-o", str(tmp_path / "m.pt"),
                           "--cycles", "1", "-q")
        assert code == 2 and str(p) in out and "Traceback" not in out, (p.name, out)


def test_foreign_sqlite_file_is_refused_untouched(tmp_path: Path) -> None:
    foreign = tmp_path / "app.sqlite"
    with sqlite3.connect(foreign) as c:
        c.execute("CREATE TABLE users (id INTEGER, name TEXT)")
        c.execute("INSERT INTO users VALUES (1, 'ann')")
    before = foreign.read_bytes()
    with pytest.raises(HashDbError, match="another application's SQLite database"):
        HashDB.open(foreign)
    assert foreign.read_bytes() == before
    with sqlite3.connect(foreign) as c:
        tables = {r[0] for r in c.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert tables == {"users"}
    with pytest.raises(HashDbError, match="not a hash table"):
        load_tables(foreign)


def test_unwritable_default_view_store_is_a_message(tmp_path: Path) -> None:
    from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, write_session

    rec = tmp_path / "rec"
    scene = SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=16))
    write_session(rec / "block" / "s1", scene, [(0, 2048), (1024, 2048)],
                  np.random.default_rng(0))
    (rec / ".viewstore").write_text("in the way")  # the default store cannot be created
    code, out = invoke("views", "build", "--recordings", str(rec))
    assert code == 2 and "cannot write the view store" in out and "--store" in out, out
    assert "Traceback" not in out
    from trainer.views.store import locked

    with pytest.raises(StoreError) as err, locked(rec / ".viewstore"):
        pass
    assert err.value.path == rec / ".viewstore"


def test_cloud_reader_agrees_with_the_import_pcd_reader(tmp_path: Path) -> None:
    """Two independent PCD readers (trainer.cloudio for clouds given to the CLIs,
    recordings.pcd for ``nbv-rec import``) read the same points and refuse the same
    malformed files (binary_compressed aside, which recordings.pcd refuses by design)."""
    from recordings.pcd import PcdError, parse_pcd

    pts = _cloud()
    for path in _open3d_files(tmp_path, pts):
        if path.suffix != ".pcd" or b"binary_compressed" in path.read_bytes()[:400]:
            continue
        ours = read_cloud(path)
        theirs = parse_pcd(path.read_bytes(), str(path)).points_m
        np.testing.assert_allclose(ours, theirs, atol=1e-6, err_msg=path.name)
    bad = tmp_path / "bad"
    bad.mkdir()
    for p in _malformed(bad):
        if p.suffix != ".pcd" or b"binary_compressed" in p.read_bytes()[:400]:
            continue
        with pytest.raises(CloudFileError):
            read_cloud(p)
        with pytest.raises(PcdError):
            parse_pcd(p.read_bytes(), str(p))
