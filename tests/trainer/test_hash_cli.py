"""``nbv-train hash`` end to end: recordings -> view store -> table, resume, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from trainer.actions import ActionGrid
from trainer.cli import main
from trainer.hashtable import load_tables
from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, write_session
from trainer.topology import compute_betti
from trainer.views.store import ViewStore

GRID = ActionGrid()
ACTIONS = [GRID.index(y, p) for y in range(2) for p in range(4, 6)]


@pytest.fixture(scope="module")
def recordings(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("rec")
    scene = SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=6))
    poses = [GRID.centre_ticks(a) for a in ACTIONS]
    write_session(root / "block" / "s1", scene, poses, np.random.default_rng(1))
    return root


def _hash(*args: str) -> str:
    res = CliRunner().invoke(main, ["hash", "--no-progress", *args])
    assert res.exit_code == 0, res.output
    return res.output


def test_hash_fills_resumes_and_refuses_other_views(recordings: Path, tmp_path: Path) -> None:
    db = tmp_path / "t.sqlite"
    store = tmp_path / "store"
    out = _hash("--recordings", str(recordings), "--store", str(store), "--db", str(db),
                "--workers", "1", "--objects", "block")
    assert "10/10 entries (complete)" in out and "10 computed" in out
    tables = load_tables(db)
    t = tables["block"]
    assert t.n_actions == 200 and sorted(np.flatnonzero(t.valid)) == sorted(ACTIONS)
    views = ViewStore.open(store).views("block")
    a, b = ACTIONS[0], ACTIONS[3]
    want = compute_betti(np.concatenate([views.clouds[a], views.clouds[b]]))
    np.testing.assert_array_equal(t.betti[b, a, :, 0], want.beta0)
    np.testing.assert_array_equal(t.betti[a, b, :, 1], want.beta1)

    again = _hash("--recordings", str(recordings), "--store", str(store), "--db", str(db))
    assert "10 present, 0 computed" in again

    # other radii: refused
    res = CliRunner().invoke(main, ["hash", "--recordings", str(recordings), "--store",
                                    str(store), "--db", str(db), "--radii", "0.002,0.004"])
    assert res.exit_code == 2 and "radii" in res.output and "Traceback" not in res.output
    # the store rebuilt with another voxel size: the table is refused, not mixed
    res = CliRunner().invoke(main, ["hash", "--recordings", str(recordings), "--store",
                                    str(store), "--db", str(db), "--voxel-m", "0.001",
                                    "--no-progress"])
    assert res.exit_code == 2 and "voxel_size_m" in res.output
