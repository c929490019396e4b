"""Training: learning on a small table, determinism, resume, the online bandit."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.policy import train as train_mod
from trainer.policy.checkpoint import Checkpoint, CycleRecord
from trainer.policy.config import EpsilonConfig, SplitConfig, TrainConfig
from trainer.policy.dataset import build_states, encode_states
from trainer.policy.train import greedy_values, train
from trainer.tables import ObjectTable
from trainer.testing.tables import planted_tables, synthetic_tables

GRID = ActionGrid()


@pytest.fixture(scope="module")
def tables() -> dict[str, ObjectTable]:
    return synthetic_tables(GRID, 3, seed=1)


def _cfg(tmp_path: Path, name: str = "m.pt", **kw: object) -> TrainConfig:
    base = TrainConfig(
        db=tmp_path / "t.npz", out=tmp_path / name, cycles=4, train_batches=24,
        test_batches=4, show_progress=False,
    )
    return dataclasses.replace(base, **kw)  # type: ignore[arg-type]


def _strip(h: tuple[CycleRecord, ...] | list[CycleRecord]) -> list[CycleRecord]:
    return [dataclasses.replace(r, seconds=0.0) for r in h]


def _greedy_reward(ck: Checkpoint, tables: dict[str, ObjectTable]) -> tuple[float, float, float]:
    """Mean reward of the policy, a random action and the oracle on the training states."""
    states = build_states(tables, ck.config.alpha, objects=list(ck.training_objects))
    sub = states.subset(states.select(ck.train_states))
    x = torch.from_numpy(encode_states(sub, ck.config.grid, ck.config.observation,
                                       ck.normalisation))
    v = greedy_values(ck.build_network(), x).numpy()
    a = np.where(sub.mask, v, -np.inf).argmax(axis=1)
    got = sub.rewards[np.arange(sub.n_states), a]
    return float(got.mean()), float(sub.random_rewards().mean()), float(
        sub.oracle_rewards().mean())


def test_tiny_run_reduces_loss_and_beats_random(tmp_path: Path,
                                                tables: dict[str, ObjectTable]) -> None:
    cfg = _cfg(tmp_path, cycles=6)
    res = train(cfg, tables)
    assert res.cycles_done == 6 and len(res.history) == 6
    losses = [h.train_loss for h in res.history]
    assert losses[-1] < 0.7 * losses[0]
    ck = Checkpoint.load(cfg.out)
    policy, random, oracle = _greedy_reward(ck, tables)
    assert policy > random + 0.4 * (oracle - random)
    last = res.history[-1]
    assert last.test_random_reward < last.test_reward <= last.test_oracle_reward
    assert res.test_states_source == "heldout_views" and res.n_test_states > 0
    # the split is saved: training and held-out views are disjoint and cover all states
    assert not set(ck.train_states) & set(ck.heldout_view_states)
    n_all = build_states(tables, cfg.alpha).n_states
    assert len(ck.train_states) + len(ck.heldout_view_states) == n_all
    assert abs(len(ck.heldout_view_states) / n_all - 0.2) < 0.02


def test_same_seed_same_run_other_seed_other_run(tmp_path: Path,
                                                 tables: dict[str, ObjectTable]) -> None:
    runs = [train(_cfg(tmp_path, f"m{i}.pt", cycles=2, seed=s), tables) for i, s in
            enumerate((7, 7, 8))]
    cks = [Checkpoint.load(r.checkpoint) for r in runs]
    assert _strip(runs[0].history) == _strip(runs[1].history)
    for k, v in cks[0].model_state.items():
        assert torch.equal(v, cks[1].model_state[k]), k
    assert not torch.equal(cks[0].model_state["out.weight"], cks[2].model_state["out.weight"])


@pytest.mark.parametrize(
    ("error", "saved_at"),
    [(KeyboardInterrupt, 3), (RuntimeError, 2)],  # Ctrl-C saves the last cycle boundary;
)  # any other failure leaves the last periodic checkpoint (as a kill would)
def test_resume_after_a_crash_equals_an_uninterrupted_run(
    tmp_path: Path, tables: dict[str, ObjectTable], monkeypatch: pytest.MonkeyPatch,
    error: type[BaseException], saved_at: int,
) -> None:
    full = train(_cfg(tmp_path, "full.pt", checkpoint_every=2), tables)
    real_cycle = train_mod.TrainingLoop.cycle

    def crashing(self: train_mod.TrainingLoop, number: int) -> CycleRecord:
        if number == 4:
            raise error  # during cycle 4
        return real_cycle(self, number)

    monkeypatch.setattr(train_mod.TrainingLoop, "cycle", crashing)
    cfg = _cfg(tmp_path, "part.pt", checkpoint_every=2)
    with pytest.raises(error):
        train(cfg, tables)
    assert Checkpoint.load(cfg.out).cycles_done == saved_at
    monkeypatch.setattr(train_mod.TrainingLoop, "cycle", real_cycle)
    resumed = train(dataclasses.replace(cfg, resume=True), tables)
    assert resumed.cycles_done == 4
    assert _strip(resumed.history) == _strip(full.history)
    a, b = Checkpoint.load(full.checkpoint), Checkpoint.load(resumed.checkpoint)
    for k, v in a.model_state.items():
        assert torch.equal(v, b.model_state[k]), k
    # extending a finished run continues it
    more = train(dataclasses.replace(cfg, resume=True, cycles=5), tables)
    assert more.cycles_done == 5 and _strip(more.history[:4]) == _strip(full.history)


def test_refuses_to_clobber_or_resume_another_config(tmp_path: Path,
                                                     tables: dict[str, ObjectTable]) -> None:
    cfg = _cfg(tmp_path, cycles=1, train_batches=4, test_batches=1)
    train(cfg, tables)
    with pytest.raises(ConfigError, match="exists"):
        train(cfg, tables)
    with pytest.raises(ConfigError, match="learning_rate"):
        train(dataclasses.replace(cfg, resume=True, learning_rate=0.1), tables)
    with pytest.raises(ConfigError, match="nothing to resume"):
        train(dataclasses.replace(cfg, out=tmp_path / "none.pt", resume=True), tables)
    with pytest.raises(ConfigError, match="not in the table"):
        train(dataclasses.replace(cfg, overwrite=True,
                                  split=SplitConfig(heldout_objects=("nope",))), tables)


def test_heldout_objects_are_not_trained_on(tmp_path: Path,
                                            tables: dict[str, ObjectTable]) -> None:
    cfg = _cfg(tmp_path, cycles=1, train_batches=4, test_batches=1,
               split=SplitConfig(heldout_objects=("obj2",)))
    res = train(cfg, tables)
    ck = Checkpoint.load(cfg.out)
    assert res.training_objects == ("obj0", "obj1") == ck.training_objects
    assert all(o != "obj2" for o, _ in ck.train_states + ck.heldout_view_states)


def test_epsilon_schedules() -> None:
    lin = EpsilonConfig(decay_fraction=0.5)
    assert lin.value(0, 100) == 1.0
    assert lin.value(25, 100) == pytest.approx(0.5)
    assert lin.value(50, 100) == 0.0 and lin.value(99, 100) == 0.0
    exp = EpsilonConfig(kind="exponential", end=0.05, decay_fraction=1.0)
    vals = [exp.value(s, 100) for s in range(0, 101, 10)]
    assert vals[0] == 1.0 and all(a > b for a, b in itertools.pairwise(vals))
    assert vals[-1] == 0.05


def test_online_mode_learns_a_planted_bandit(tmp_path: Path) -> None:
    grid = ActionGrid(5, 4)  # 20 actions, one clearly best per state
    tables, best = planted_tables(grid, 1, seed=3)
    cfg = TrainConfig(
        db=tmp_path / "p.npz", out=tmp_path / "p.pt", mode="online", alpha=0.5, n_yaw=5,
        n_pitch=4, cycles=20, train_batches=50, test_batches=4, batch_size=16,
        learning_rate=3e-3, test_on="train", show_progress=False,
        split=SplitConfig(heldout_view_fraction=0.0),
    )
    res = train(cfg, tables)
    eps = [h.epsilon for h in res.history]
    assert eps[0] > 0.9 and eps[-1] == 0.0  # decayed from 1 to 0
    ck = Checkpoint.load(cfg.out)
    policy, random, oracle = _greedy_reward(ck, tables)
    assert (policy - random) / (oracle - random) > 0.9
    states = build_states(tables, 0.5)
    x = torch.from_numpy(encode_states(states, grid, ck.config.observation, ck.normalisation))
    chosen = np.where(states.mask, greedy_values(ck.build_network(), x).numpy(),
                      -np.inf).argmax(axis=1)
    assert np.mean(chosen == best["planted0"][states.action]) > 0.9
