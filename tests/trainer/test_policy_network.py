"""Policy network: shapes, masking, dropout masks, observation layout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.policy.config import NetworkConfig, ObservationConfig, SplitConfig, TrainConfig
from trainer.policy.dataset import build_states, encode_states, fit_normalisation
from trainer.policy.network import PolicyNetwork, masked_argmax, masked_topk
from trainer.testing.tables import synthetic_tables


def test_shapes_and_layers() -> None:
    net = PolicyNetwork(9, 200, NetworkConfig())
    x = torch.randn(64, 9)
    net.train()
    assert net(x).shape == (64, 200)
    net.eval()
    assert net(x[:1]).shape == (1, 200)  # eval mode works on a single sample
    sizes = [(lin.in_features, lin.out_features) for lin in net.linears
             if isinstance(lin, torch.nn.Linear)]
    assert sizes == [(9, 64), (64, 128)]
    assert net.out.in_features == 128 and net.out.out_features == 200
    assert all(isinstance(n, torch.nn.BatchNorm1d) for n in net.norms)
    assert all(m.bias is None for m in net.linears)  # cancelled by batch norm anyway


def test_without_batch_norm_layers_have_bias() -> None:
    net = PolicyNetwork(5, 7, NetworkConfig(hidden_sizes=(8,), batch_norm=False, dropout=0.0))
    assert net.linears[0].bias is not None
    assert net(torch.randn(1, 5)).shape == (1, 7)


def test_eval_is_deterministic_and_batch_independent() -> None:
    torch.manual_seed(0)
    net = PolicyNetwork(9, 20, NetworkConfig())
    net.train()
    for _ in range(3):  # move the running statistics away from their init
        net(torch.randn(32, 9))
    net.eval()
    x = torch.randn(16, 9)
    full = net(x)
    one_by_one = torch.cat([net(x[i : i + 1]) for i in range(16)])
    assert torch.allclose(full, one_by_one, atol=1e-6)


def test_dropout_masks_are_used_in_training_only() -> None:
    torch.manual_seed(0)
    net = PolicyNetwork(4, 3, NetworkConfig(hidden_sizes=(6, 5), dropout=0.5, batch_norm=False))
    g = torch.Generator().manual_seed(1)
    masks = net.sample_dropout_masks((2, 8), g)
    assert masks is not None
    assert [m.shape for m in masks] == [(2, 8, 6), (2, 8, 5)]
    assert set(torch.unique(masks[0]).tolist()) <= {0.0, 2.0}  # scaled by 1 / (1 - p)
    x = torch.randn(8, 4)
    net.train()
    zeros = [torch.zeros(8, 6), torch.zeros(8, 5)]
    out = net(x, zeros)
    assert torch.allclose(out, net.out.bias.expand(8, 3))  # everything dropped: bias only
    ones = [torch.ones(8, 6), torch.ones(8, 5)]
    net.eval()
    assert torch.allclose(net(x), net.train()(x, ones))
    assert PolicyNetwork(4, 3, NetworkConfig(dropout=0.0)).sample_dropout_masks((1, 2), g) is None


def test_masked_argmax_and_topk_never_pick_masked() -> None:
    v = torch.tensor([[5.0, 1.0, 3.0, 4.0], [0.0, 9.0, -1.0, 2.0]])
    m = torch.tensor([[False, True, True, True], [True, False, True, True]])
    assert masked_argmax(v, m).tolist() == [3, 3]
    vals, idx = masked_topk(v, m, 2)
    assert idx.tolist() == [[3, 2], [3, 0]]
    assert vals.tolist() == [[4.0, 3.0], [2.0, 0.0]]
    vals, idx = masked_topk(v, m, 10)  # capped at the number of actions
    assert idx.shape == (2, 4) and torch.isinf(vals[:, -1]).all()


def test_masked_loss_gives_no_gradient_to_masked_outputs() -> None:
    torch.manual_seed(0)
    net = PolicyNetwork(3, 4, NetworkConfig(hidden_sizes=(5,), dropout=0.0, batch_norm=False))
    x = torch.randn(6, 3)
    r = torch.randn(6, 4)
    w = torch.ones(6, 4)
    w[:, 2] = 0.0  # action 2 masked everywhere
    loss = ((net(x) - r).square() * w).sum() / w.sum()
    loss.backward()
    assert net.out.weight.grad is not None and net.out.bias.grad is not None
    assert torch.all(net.out.weight.grad[2] == 0) and net.out.bias.grad[2] == 0
    assert torch.any(net.out.weight.grad[0] != 0)


def test_observation_layout() -> None:
    grid = ActionGrid()
    tables = synthetic_tables(grid, 2)
    states = build_states(tables, 0.15)
    cfg = ObservationConfig()
    norm = fit_normalisation(states, cfg)
    x = encode_states(states, grid, cfg, norm)
    names = cfg.feature_names(states.radii_m)
    assert names == (
        "beta0@0.002", "beta0@0.003", "beta0@0.004",
        "beta1@0.002", "beta1@0.003", "beta1@0.004",
        "sin_yaw", "cos_yaw", "pitch",
    )
    assert x.shape == (states.n_states, len(names)) and x.dtype == np.float32
    betti = x[:, :6]
    np.testing.assert_allclose(betti.mean(axis=0), 0.0, atol=1e-4)  # standardised
    np.testing.assert_allclose(betti.std(axis=0), 1.0, atol=1e-3)
    np.testing.assert_allclose(x[:, 6] ** 2 + x[:, 7] ** 2, 1.0, atol=1e-5)  # yaw wraps
    assert x[:, 8].min() >= -1.0 and x[:, 8].max() <= 1.0
    # the same yaw bucket 0 and the last bucket are neighbours on the circle
    a0, a_last = grid.index(0, 0), grid.index(grid.n_yaw - 1, 0)
    i0 = int(np.flatnonzero(states.action == a0)[0])
    il = int(np.flatnonzero(states.action == a_last)[0])
    assert np.hypot(x[i0, 6] - x[il, 6], x[i0, 7] - x[il, 7]) < 0.35


def test_config_round_trip_and_validation() -> None:
    cfg = TrainConfig(db=Path("t.npz"), out=Path("m.pt"), mode="online", cycles=3,
                      network=NetworkConfig(hidden_sizes=(8, 16), dropout=0.1))
    assert TrainConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ConfigError, match="dropout"):
        NetworkConfig(dropout=1.0)
    with pytest.raises(ConfigError, match="mode"):
        TrainConfig(db=Path("t"), out=Path("m"), mode="offline")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="both trained on and held out"):
        TrainConfig(db=Path("t"), out=Path("m"), objects=("a",),
                    split=SplitConfig(heldout_objects=("a",)))
