"""The sample recording shipped in ``recordings/samples``: small, verifies, lists, plots,
is ingested by ``nbv-train views build``, and is the only recording anything finds under
the package directory (its Python files are never taken for recordings)."""

from __future__ import annotations

import json
from pathlib import Path

from click.testing import CliRunner

from recordings.cli import main as nbv_rec
from recordings.reader import find_sessions, open_session
from recordings.types import CaptureStatus
from recordings.verify import verify

REPO = Path(__file__).resolve().parents[2]
SAMPLES = REPO / "recordings" / "samples"
SESSION = SAMPLES / "mug" / "uniform-seed564060759"
FAILED = [4, 11, 16]


def tree() -> dict[str, int]:
    return {str(p.relative_to(SAMPLES)): p.stat().st_size
            for p in SAMPLES.rglob("*") if p.is_file() and "__pycache__" not in p.parts}


def test_sample_is_small_and_documented() -> None:
    files = tree()
    assert "mug/uniform-seed564060759/segment-00000.mcap" in files
    assert sum(files.values()) <= 10 * 2**20
    readme = (SAMPLES / "README.md").read_text()
    assert ".venv/bin/python recordings/samples/make_sample.py" in readme
    assert "nbv-train views build --recordings recordings/samples --store" in readme


def test_sample_verifies_with_failed_poses() -> None:
    result = verify(SESSION)
    assert result.ok, result.problems
    assert any("3 capture(s) recorded as FAILED: 4, 11, 16" in n for n in result.notes)
    reader = open_session(SESSION)
    meta = reader.meta
    assert meta.object_name == "mug" and meta.planned_poses == 20
    assert meta.extra["rig"] == "simulated" and meta.extra["object_family"] == "vessel"
    caps = list(reader.captures())
    assert [c.index for c in caps] == list(range(20))
    assert [c.index for c in caps if c.status is CaptureStatus.FAILED] == FAILED
    assert all("MoveTimeoutError" in c.failure_reason for c in caps if not c.ok)
    assert all(len(c.points_m) > 1000 for c in caps if c.ok)
    assert "ground_truth_mesh.ply" in reader.attachments()


def test_only_the_sample_is_found_under_the_package_directory() -> None:
    refs = find_sessions(REPO / "recordings")
    assert [(r.object_name, r.session_dir) for r in refs] == [("mug", SESSION)]
    assert find_sessions(SAMPLES) == refs


def test_nbv_rec_commands_work_on_the_sample(tmp_path: Path) -> None:
    before = tree()
    runner = CliRunner()
    r = runner.invoke(nbv_rec, ["ls", str(SAMPLES), "--json"])
    assert r.exit_code == 0, r.output
    doc = json.loads(r.stdout)
    assert doc["totals"] == {"sessions": 1, "captures": 20, "size_bytes":
                             before["mug/uniform-seed564060759/segment-00000.mcap"],
                             "leftover_bytes": 0}
    r = runner.invoke(nbv_rec, ["info", str(SAMPLES)])
    assert r.exit_code == 0 and "captures: 20 complete (17 ok, 3 failed)" in r.stdout
    r = runner.invoke(nbv_rec, ["verify", str(SAMPLES)])
    assert r.exit_code == 0 and r.stdout.startswith("OK  ")
    out = tmp_path / "poses.png"
    r = runner.invoke(nbv_rec, ["plot", str(SAMPLES), "-o", str(out)])
    assert r.exit_code == 0 and "17 pose(s) from 1 session(s), 3 failed" in r.stdout
    assert out.stat().st_size > 0
    assert tree() == before  # nothing written into the repository


def test_views_build_ingests_the_sample(tmp_path: Path) -> None:
    from trainer.cli import main as nbv_train

    before = tree()
    r = CliRunner().invoke(nbv_train, ["views", "build", "--recordings", str(SAMPLES),
                                       "--store", str(tmp_path / "x"), "--json"])
    assert r.exit_code == 0, r.output
    (entry,) = json.loads(r.stdout)["objects"]
    assert entry["object"] == "mug" and entry["status"] == "built"
    assert 10 <= entry["n_views"] <= 17
    assert tree() == before
