"""The policy network: observation -> one value per action (the paper's dense net)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn
from torch.nn import functional

from trainer.policy.config import NetworkConfig


class PolicyNetwork(nn.Module):
    """Dense layers (default 64, 128) with batch norm, leaky ReLU and dropout, and a
    linear output of ``n_actions`` values (predicted rewards, in training units)."""

    def __init__(self, n_inputs: int, n_actions: int, cfg: NetworkConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.n_inputs = n_inputs
        self.n_actions = n_actions
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        prev = n_inputs
        for size in cfg.hidden_sizes:
            # a bias before batch norm is cancelled by its mean subtraction
            self.linears.append(nn.Linear(prev, size, bias=not cfg.batch_norm))
            self.norms.append(nn.BatchNorm1d(size) if cfg.batch_norm else nn.Identity())
            prev = size
        self.out = nn.Linear(prev, n_actions)

    def forward(self, x: Tensor, dropout_masks: Sequence[Tensor] | None = None) -> Tensor:
        """Values (B, n_actions). In training mode, ``dropout_masks`` (one per hidden
        layer, already scaled by 1/(1-p)) replace drawing dropout on the fly."""
        h = x
        for i, (lin, norm) in enumerate(zip(self.linears, self.norms, strict=True)):
            h = functional.leaky_relu(norm(lin(h)), self.cfg.leaky_slope)
            if self.training and self.cfg.dropout > 0.0:
                if dropout_masks is not None:
                    h = h * dropout_masks[i]
                else:
                    h = functional.dropout(h, self.cfg.dropout, training=True)
        out: Tensor = self.out(h)
        return out

    def sample_dropout_masks(
        self, leading: tuple[int, ...], generator: torch.Generator
    ) -> list[Tensor] | None:
        """Dropout masks for ``leading`` = (batches, batch_size), drawn in one call per
        layer (much cheaper than per batch); None without dropout."""
        p = self.cfg.dropout
        if p <= 0.0:
            return None
        return [
            torch.empty((*leading, size)).bernoulli_(1.0 - p, generator=generator).div_(1.0 - p)
            for size in self.cfg.hidden_sizes
        ]


def masked_argmax(values: Tensor, mask: Tensor) -> Tensor:
    """Index of the largest value among the allowed actions of each row."""
    return values.masked_fill(~mask, float("-inf")).argmax(dim=-1)


def masked_topk(values: Tensor, mask: Tensor, k: int) -> tuple[Tensor, Tensor]:
    """The ``k`` largest allowed values per row and their indices (k capped at the
    number of actions; rows with fewer allowed actions end in -inf)."""
    k = min(k, values.shape[-1])
    top = values.masked_fill(~mask, float("-inf")).topk(k, dim=-1)
    return top.values, top.indices
