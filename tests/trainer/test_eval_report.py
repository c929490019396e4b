"""evaluate() on a trained checkpoint, the report files, and the train/eval CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from trainer.actions import ActionGrid
from trainer.cli import main
from trainer.policy.checkpoint import Checkpoint
from trainer.policy.config import SplitConfig, TrainConfig
from trainer.policy.dataset import build_states, encode_states, save_tables_npz
from trainer.policy.evaluate import EvalConfig, evaluate
from trainer.policy.geometry import angle_matrix_deg
from trainer.policy.report import render_markdown, write_report
from trainer.policy.train import greedy_values, train
from trainer.tables import ObjectTable
from trainer.testing.tables import synthetic_tables, synthetic_views

GRID = ActionGrid()


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, ObjectTable]]:
    tmp = tmp_path_factory.mktemp("eval")
    tables = synthetic_tables(GRID, 3, seed=2)
    cfg = TrainConfig(db=tmp / "t.npz", out=tmp / "m.pt", cycles=3, train_batches=16,
                      test_batches=2, show_progress=False,
                      split=SplitConfig(heldout_objects=("obj2",)))
    train(cfg, tables)
    return cfg.out, tables


def test_evaluate_splits_and_methods(trained: tuple[Path, dict[str, ObjectTable]]) -> None:
    model, tables = trained
    ck = Checkpoint.load(model)
    views = {n: synthetic_views(GRID, 300, seed=i) for i, n in enumerate(sorted(tables))}
    cfg = EvalConfig(model=model, max_states_per_split=25, show_progress=False, n_heatmaps=3)
    rep = evaluate(ck, tables, cfg, views)
    assert [s.name for s in rep.splits] == ["train", "heldout_views", "heldout_objects"]
    assert rep.split("heldout_objects").objects == ("obj2",)
    assert set(rep.split("train").objects) == {"obj0", "obj1"}
    assert all(s.n_states == 25 for s in rep.splits)
    names = [m.method for m in rep.split("train").methods]
    assert names == ["policy (paper)", "oracle", "random", "best fixed action",
                     "offset (yaw +180 deg, pitch +0 deg)", "new surface"]
    for s in rep.splits:
        o = s.method("oracle")
        assert o.regret == 0.0 and o.normalised_score == 1.0 and o.top1_hit_rate == 1.0
        for m in s.methods:
            assert m.n_states == s.n_states and sum(m.choice_counts) == s.n_states
            assert m.mean_reward <= o.oracle_reward + 1e-9
            assert m.coverage_gain is not None and 0.0 <= m.coverage_gain <= 1.0
        nb = s.method("new surface")
        assert nb.coverage_gain is not None
        # the new-surface baseline picks views adding surface: more coverage than random
        assert nb.coverage_gain > s.method("random").coverage_gain  # type: ignore[operator]
        fixed = s.method("best fixed action")
        assert fixed.most_chosen_share > 0.9
    # the policy's metrics on the held-out object's states, recomputed independently
    split = rep.split("heldout_objects")
    states = build_states(tables, ck.config.alpha, objects=["obj2"])
    sub = states.subset(states.select(split.states))
    assert sub.keys() == list(split.states)
    x = torch.from_numpy(encode_states(sub, GRID, ck.config.observation, ck.normalisation))
    v = greedy_values(ck.build_network(), x).numpy() * ck.normalisation.reward_scale
    chosen = np.where(sub.mask, v, -np.inf).argmax(axis=1)
    got = sub.rewards[np.arange(sub.n_states), chosen]
    pm = split.method("policy (paper)")
    assert pm.mean_reward == pytest.approx(float(got.mean()), rel=1e-6)
    assert pm.oracle_reward == pytest.approx(float(np.nanmax(sub.rewards, axis=1).mean()))
    ang = angle_matrix_deg(GRID)[sub.action, chosen]
    assert pm.angular_difference_mean_deg == pytest.approx(float(ang.mean()))
    assert 0.0 < pm.normalised_score <= 1.0  # type: ignore[operator]
    assert len(rep.samples) == 3
    assert {s.split for s in rep.samples} == {"train", "heldout_views", "heldout_objects"}
    for smp in rep.samples:
        assert smp.chosen_action != smp.initial_action  # the same view is masked
        assert np.isnan(smp.rewards[smp.initial_action])


def test_report_files(trained: tuple[Path, dict[str, ObjectTable]], tmp_path: Path) -> None:
    model, tables = trained
    ck = Checkpoint.load(model)
    rep = evaluate(ck, tables, EvalConfig(model=model, max_states_per_split=10,
                                          show_progress=False, n_heatmaps=2))
    files = write_report(rep, tmp_path / "report")
    md = files.markdown.read_text()
    assert "| policy (paper) |" in md and "| oracle |" in md and "| best fixed action |" in md
    assert "61.8 +- 19.2" in md and "(17, 3)" in md
    assert "no view store given" in md  # the new-surface baseline is said to be missing
    for p in files.plots:
        assert p.exists() and p.read_bytes()[:4] == b"\x89PNG"
        assert f"({p.name})" in md
    assert {p.name for p in files.plots} >= {"training_curves.png", "heatmap_0.png",
                                             "heatmap_1.png", "angles_heldout_objects.png"}
    data = json.loads(files.metrics_json.read_text())
    assert [s["name"] for s in data["splits"]] == ["train", "heldout_views", "heldout_objects"]
    assert data["paper"]["angular_difference_mean_deg"] == 61.8
    m = data["splits"][2]["methods"][0]
    assert m["method"] == "policy (paper)" and m["coverage_gain"] is None
    assert len(data["history"]) == 3


def test_cli_train_eval_predict(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    db = tmp_path / "tables.npz"
    save_tables_npz(db, synthetic_tables(GRID, 3, seed=4))
    model = tmp_path / "model.pt"
    runner = CliRunner()
    args = ["train", "--db", str(db), "-o", str(model), "--cycles", "2", "--train-batches",
            "8", "--test-batches", "2", "--heldout-objects", "obj1", "-q"]
    res = runner.invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "2 cycles" in res.output and "obj0, obj2" in res.output
    res = runner.invoke(main, args)  # exists
    assert res.exit_code != 0 and "--resume" in res.output and "Traceback" not in res.output
    res = runner.invoke(main, ["train", "-o", str(model), "--resume", "--cycles", "3", "-q"])
    assert res.exit_code == 0, res.output
    assert Checkpoint.load(model).cycles_done == 3
    res = runner.invoke(main, ["train", "-o", str(model), "--resume", "--lr", "0.5", "-q"])
    assert res.exit_code != 0 and "learning_rate" in res.output

    out = tmp_path / "rep"
    res = runner.invoke(main, ["eval", "--model", str(model), "-o", str(out), "--max-states",
                               "10", "--heatmaps", "1", "-q"])
    assert res.exit_code == 0, res.output
    assert "heldout_objects (10 states of obj1)" in res.output
    assert (out / "report.md").exists() and (out / "heatmap_0.png").exists()
    res = runner.invoke(main, ["eval", "--model", str(model), "--baselines", "nope", "-q"])
    assert res.exit_code != 0 and "unknown baselines" in res.output

    res = runner.invoke(main, ["train", "--db", str(tmp_path / "missing.npz"), "-o",
                               str(tmp_path / "x.pt"), "-q"])
    assert res.exit_code != 0 and "does not exist" in res.output


def test_run_with_a_real_view_store(tmp_path: Path) -> None:
    """Coverage gain and the new-surface baseline from views built by TUR."""
    from trainer.policy.evaluate import run
    from trainer.testing.rig import PinholeCamera, SyntheticRig, block_with_hole, write_session
    from trainer.views.build import ViewStoreConfig, build_views
    from trainer.views.store import ViewStore

    patch = [GRID.index(y, p) for y in range(0, 20, 2) for p in range(3, 6)]  # 30 buckets
    scene = SyntheticRig(block_with_hole(), camera=PinholeCamera(stride=4))
    write_session(tmp_path / "rec" / "block" / "s1", scene,
                  [GRID.centre_ticks(a) for a in patch], np.random.default_rng(4),
                  max_error_deg=1.0, max_error_m=0.001, captures_per_segment=50)
    build_views(ViewStoreConfig(recordings=(tmp_path / "rec",), store_dir=tmp_path / "vs"))
    valid = ViewStore.open(tmp_path / "vs").views("block").valid
    t = synthetic_tables(GRID, 2, seed=6)
    tables = {
        "block": ObjectTable("block", t["obj0"].radii_m, t["obj0"].betti, valid),
        "other": ObjectTable("other", t["obj1"].radii_m, t["obj1"].betti, valid),
    }
    db = tmp_path / "t.npz"
    save_tables_npz(db, tables)
    model = tmp_path / "m.pt"
    train(TrainConfig(db=db, out=model, cycles=2, train_batches=8, test_batches=1,
                      batch_size=16, show_progress=False,
                      split=SplitConfig(heldout_objects=("other",))), tables)
    rep = run(EvalConfig(model=model, view_store=tmp_path / "vs", show_progress=False))
    train_split = rep.split("train")
    assert train_split.n_states == 24 and rep.split("heldout_views").n_states == 6
    nb = train_split.method("new surface")
    for m in train_split.methods:
        assert m.coverage_gain is not None and 0.0 < m.coverage_gain < 1.0
    assert nb.coverage_gain > train_split.method("random").coverage_gain  # type: ignore[operator]
    # the held-out object has no views in the store: said so, baseline left out there
    held = rep.split("heldout_objects")
    assert "new surface" not in [m.method for m in held.methods]
    assert any("no views of ['other']" in n for n in rep.notes)
    md = render_markdown(rep, {})
    assert "| new surface |" in md and "no views of ['other']" in md
