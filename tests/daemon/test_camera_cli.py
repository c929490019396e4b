"""``nbv-capture objects`` and ``nbv-capture snapshot``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from daemon.camera.export import read_ply_points
from daemon.camera.realsense import list_serials
from daemon.cli import main
from daemon.motors.config import DEFAULT_RIG_CONFIG
from daemon.sim.objects import catalogue
from recordings.rig import RigGeometry


def _run(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(main, list(args))
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        result.exception)  # user errors are messages, never tracebacks
    return result.exit_code, result.output


def test_objects_lists_the_catalogue_with_families() -> None:
    code, out = _run("objects")
    assert code == 0
    lines = out.strip().splitlines()
    for spec in catalogue():
        line = next(ln for ln in lines if ln.split()[0] == spec.name)
        assert line.split()[1] == spec.family
    assert lines[-1].endswith("families")
    code, out = _run("objects", "--json")
    assert code == 0
    data = json.loads(out)
    assert [d["name"] for d in data] == [s.name for s in catalogue()]
    assert [d["family"] for d in data] == [s.family for s in catalogue()]


def test_snapshot_sim_writes_cloud_and_preview(tmp_path: Path) -> None:
    out = tmp_path / "cloud.ply"
    code, text = _run("snapshot", "--sim", "--object", "gear", "--yaw", "2048", "--pitch",
                      "2048", "-o", str(out))
    assert code == 0, text
    pts = read_ply_points(out)
    assert 3000 < len(pts) < 40000
    c = RigGeometry().object_centre_camera_m()
    assert np.all(np.abs(pts - c) <= 0.1 + 1e-6)
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    header = out.read_bytes()[:600].decode("ascii", "replace")
    assert "comment object: gear" in header and "comment yaw_ticks: 2048" in header
    assert f"{len(pts):,} points" in text


@pytest.mark.parametrize(("args", "match"), [
    (["--sim", "--object", "teapot"], "unknown object 'teapot'"),
    (["--sim"], "needs --object"),
    (["--yaw", "100"], "--yaw/--pitch need --sim"),
    (["--sim", "--object", "gear", "--pitch", "100"],
     "100 is outside the configured limits 1024..3072"),
    (["--sim", "--object", "gear", "--serial", "1"], "for the real camera"),
])
def test_snapshot_user_errors_are_messages(tmp_path: Path, args: list[str],
                                           match: str) -> None:
    code, text = _run("snapshot", *args, "-o", str(tmp_path / "c.ply"))
    assert code != 0
    assert match in text
    assert not (tmp_path / "c.ply").exists()


def test_snapshot_uses_the_configured_motor_limits(tmp_path: Path) -> None:
    rig_toml = tmp_path / "rig.toml"
    rig_toml.write_text(DEFAULT_RIG_CONFIG.read_text(encoding="utf-8").replace(
        "max_position_limit = 3072", "max_position_limit = 2500"), encoding="utf-8")
    code, text = _run("snapshot", "--sim", "--object", "gear", "--pitch", "2800",
                      "--motor-config", str(rig_toml), "-o", str(tmp_path / "c.ply"))
    assert code == 2 and "2800 is outside the configured limits 1024..2500" in text
    assert not (tmp_path / "c.ply").exists()
    code, text = _run("snapshot", "--help")
    assert code == 0 and "within the configured limits" in text
    assert "4095" not in text and "3072" not in text


def test_snapshot_output_must_be_ply(tmp_path: Path) -> None:
    code, text = _run("snapshot", "--sim", "--object", "gear", "-o", str(tmp_path / "c.pcd"))
    assert code == 2 and "must end in .ply" in text


@pytest.mark.skipif(bool(list_serials()), reason="a RealSense is attached")
def test_snapshot_without_sim_uses_the_real_camera_never_a_fallback(tmp_path: Path) -> None:
    code, text = _run("snapshot", "-o", str(tmp_path / "c.ply"))
    assert code == 1
    assert "no Intel RealSense camera found" in text and "USB 3" in text
    assert "Traceback" not in text
    assert not (tmp_path / "c.ply").exists()


def test_snapshot_playback_runs_the_real_driver(tmp_path: Path) -> None:
    from daemon.camera.config import load_camera_config
    from daemon.sim.camera import SimCamera
    from daemon.sim.software_device import record_depth_file

    with SimCamera(load_camera_config(), RigGeometry(), "mug", lambda: (2048, 2400)) as cam:
        frame = cam.capture()
        intr = cam.intrinsics
    # the shipped config drops 30 warm-up and 2 settle frames before the captured one
    rec = record_depth_file(tmp_path / "rec.db3", [frame.depth] * 33, intr)
    out = tmp_path / "real.ply"
    code, text = _run("snapshot", "--playback", str(rec), "--object", "mug", "-o", str(out))
    assert code == 0, text
    np.testing.assert_array_equal(read_ply_points(out), frame.points_m)
    header = out.read_bytes()[:600].decode("ascii", "replace")
    assert f"comment source: recorded file {rec} SIM-D415-REC" in header
    assert "comment object: mug" in header
