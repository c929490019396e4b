"""User errors of the trainer CLIs are one-line messages naming the file and the problem:
cloud files (``betti``, ``predict``), ``views build`` on a directory without recordings,
``tur`` with a malformed view name (refused before any recording is read)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from trainer.cli import main
from trainer.cloudio import read_cloud
from trainer.errors import ConfigError, DataError
from trainer.views import tur_stage as tur_run


def invoke(*args: str) -> tuple[int, str]:
    res = CliRunner().invoke(main, list(args))
    return res.exit_code, res.output


def _bad_clouds(tmp: Path) -> list[tuple[Path, str]]:
    """(file, expected message part) of every kind of bad cloud file."""
    empty_npy = tmp / "empty.npy"
    empty_npy.write_bytes(b"")
    garbage_npy = tmp / "garbage.npy"
    garbage_npy.write_bytes(b"this is not numpy")
    truncated = tmp / "truncated.npy"
    np.save(truncated, np.zeros((100, 3)))
    truncated.write_bytes(truncated.read_bytes()[:150])
    flat = tmp / "flat.npy"
    np.save(flat, np.zeros((4, 2)))
    none = tmp / "none.npy"
    np.save(none, np.zeros((0, 3)))
    nan = tmp / "nan.npy"
    np.save(nan, np.array([[0.0, np.nan, 0.0]]))
    xyz = tmp / "c.xyz"
    xyz.write_text("0 0 0\n")
    bad_ply = tmp / "bad.ply"
    bad_ply.write_text("this is not a ply file\n")
    zero_ply = tmp / "zero.ply"
    zero_ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n"
    )
    return [
        (empty_npy, "the file is empty"),
        (garbage_npy, "not a readable .npy array"),
        (truncated, "not a readable .npy array"),
        (flat, "shape (N, 3), got shape (4, 2)"),
        (none, "no points"),
        (nan, "non-finite"),
        (xyz, "unknown cloud format '.xyz'"),
        (bad_ply, "cannot read a point cloud"),
        (zero_ply, "no points"),
    ]


def test_read_cloud_formats_and_errors(tmp_path: Path) -> None:
    pts = np.array([[0.0, 0.1, 0.2], [0.3, 0.4, 0.5], [-0.1, 0.0, 0.05]])
    ply = tmp_path / "c.ply"
    ply.write_text(
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
        "property float z\nend_header\n" + "\n".join(" ".join(map(str, p)) for p in pts) + "\n"
    )
    np.testing.assert_allclose(read_cloud(ply), pts, atol=1e-7)
    npy = tmp_path / "c.npy"
    np.save(npy, pts.astype(np.float32))
    got = read_cloud(npy)
    assert got.dtype == np.float64
    np.testing.assert_allclose(got, pts, atol=1e-7)
    with pytest.raises(DataError, match="does not exist"):
        read_cloud(tmp_path / "missing.npy")
    for path, msg in _bad_clouds(tmp_path):
        with pytest.raises(DataError, match="^" + str(path).replace(".", r"\.") + ": ") as err:
            read_cloud(path)
        assert msg in str(err.value), (path.name, str(err.value))


def test_betti_cloud_errors_are_messages(tmp_path: Path) -> None:
    for path, msg in _bad_clouds(tmp_path):
        code, out = invoke("betti", str(path))
        assert code == 2, (path.name, out)
        assert msg in out and str(path) in out, (path.name, out)
        assert "Traceback" not in out and "Aborted" not in out


def test_predict_cloud_and_model_errors_are_messages(tmp_path: Path) -> None:
    # the model is loaded first: a foreign file gets a plain message, not torch's text
    bad_model = tmp_path / "model.pt"
    bad_model.write_bytes(b"not a checkpoint")
    cloud = tmp_path / "empty.npy"
    cloud.write_bytes(b"")
    code, out = invoke("predict", "--model", str(bad_model), "--cloud", str(cloud),
                       "--yaw", "2048", "--pitch", "2048")
    assert code == 2, out
    assert f"{bad_model} is not a topo-nbv policy checkpoint (not a torch checkpoint file)" in out
    assert "Traceback" not in out


def test_predict_reads_clouds_with_the_shared_reader(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from trainer.policy import predict as predict_mod

    class _Loaded:
        """Stands in for a loaded predictor: the cloud must fail before it is used."""

    monkeypatch.setattr(predict_mod.NbvPredictor, "load", classmethod(lambda cls, p: _Loaded()))
    model = tmp_path / "model.pt"
    model.write_bytes(b"x")
    for path, msg in _bad_clouds(tmp_path):
        code, out = invoke("predict", "--model", str(model), "--cloud", str(path),
                           "--yaw", "2048", "--pitch", "2048")
        assert code == 2 and msg in out and str(path) in out, (path.name, out)
        assert "Traceback" not in out


def test_views_build_without_recordings(tmp_path: Path) -> None:
    empty = tmp_path / "rec"
    empty.mkdir()
    code, out = invoke("views", "build", "--recordings", str(empty))
    assert code == 2, out
    assert f"no recordings under {empty}" in out
    assert "<object>/<session>/segment-*.mcap" in out
    assert "is not a view store" not in out


def test_tur_view_syntax_is_checked_before_reading(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def no_reading(*args: object, **kwargs: object) -> None:
        raise AssertionError("recordings read before the view names were checked")

    monkeypatch.setattr(tur_run, "build_view_store", no_reading)
    monkeypatch.setattr(tur_run, "ingest", no_reading)
    rec = tmp_path / "rec"
    rec.mkdir()
    for mode in ("global", "pairwise"):
        code, out = invoke("tur", "--recordings", str(rec), "--object", "block", "--mode", mode,
                           "--views", "3,4", "3,x", "-o", str(tmp_path / "u.ply"))
        assert code == 2, out
        assert "view '3,x': expected Y,P" in out and "Traceback" not in out
    with pytest.raises(ConfigError, match="a:x"):
        tur_run.TurRunConfig(recordings=(rec,), object_name="block", views=("a:x",),
                             output=tmp_path / "u.ply")
    # ranges need the grid: a well-formed but out-of-range view passes the syntax check
    tur_run.TurRunConfig(recordings=(rec,), object_name="block", views=("99,99",),
                         output=tmp_path / "u.ply")
