"""One checkpoint file: weights, optimiser and RNG state, config, split and history.

Saved with :func:`torch.save` from plain types and tensors only, and loaded with
``weights_only=True`` (no pickled code is ever executed on load).
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import torch

from trainer.errors import DataError
from trainer.policy.config import TrainConfig
from trainer.policy.dataset import Normalisation
from trainer.policy.network import PolicyNetwork

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class CycleRecord:
    """What one train/test cycle measured (rewards in reward units of the table)."""

    cycle: int  # 1-based
    train_loss: float  # mean masked MSE of the cycle, in normalised reward units
    train_reward: float  # mean reward of the actions chosen on the training batches
    test_reward: float  # mean reward of the greedy action on the test batches (NaN: none)
    test_oracle_reward: float  # mean best reward of the same test states
    test_random_reward: float  # mean expected reward of a random action on them
    epsilon: float  # online mode: epsilon at the end of the cycle (paper: 0)
    seconds: float


@dataclass
class Checkpoint:
    """Everything needed to resume training, evaluate, or predict."""

    config: TrainConfig
    model_state: dict[str, torch.Tensor]
    normalisation: Normalisation
    radii_m: tuple[float, ...]
    feature_names: tuple[str, ...]
    n_actions: int
    training_objects: tuple[str, ...]
    train_states: list[tuple[str, int]]
    heldout_view_states: list[tuple[str, int]]
    train_action_mean_reward: list[float]  # per action over the training states; NaN: never
    view_voxel_m: float | None = None  # voxel filter of the table's views (None: none)
    cycles_done: int = 0
    steps_done: int = 0
    history: list[CycleRecord] = field(default_factory=list)
    optimizer_state: dict[str, Any] | None = None
    generator_state: torch.Tensor | None = None

    def build_network(self) -> PolicyNetwork:
        """The network with its weights, in eval mode."""
        net = PolicyNetwork(len(self.feature_names), self.n_actions, self.config.network)
        net.load_state_dict(self.model_state)
        net.eval()
        return net

    # ------------------------------------------------------------------ I/O
    def save(self, path: Path) -> None:
        """Write atomically (a temporary file renamed over ``path``)."""
        payload: dict[str, Any] = {
            "format": CHECKPOINT_FORMAT,
            "config": self.config.to_json(),
            "model_state": self.model_state,
            "normalisation": self.normalisation.to_dict(),
            "radii_m": list(self.radii_m),
            "feature_names": list(self.feature_names),
            "n_actions": self.n_actions,
            "training_objects": list(self.training_objects),
            "train_states": [[o, a] for o, a in self.train_states],
            "heldout_view_states": [[o, a] for o, a in self.heldout_view_states],
            "train_action_mean_reward": list(self.train_action_mean_reward),
            "view_voxel_m": self.view_voxel_m,
            "cycles_done": self.cycles_done,
            "steps_done": self.steps_done,
            "history": [asdict(h) for h in self.history],
            "optimizer_state": self.optimizer_state,
            "generator_state": self.generator_state,
        }
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(payload, tmp)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> Checkpoint:
        if not path.is_file():
            raise DataError(f"checkpoint {path} does not exist")
        try:
            d = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # torch raises many kinds on a foreign file
            # torch's own text ("... 105", an opcode number) means nothing to the user
            log.debug("torch.load(%s) failed", path, exc_info=True)
            raise DataError(
                f"{path} is not a topo-nbv policy checkpoint (not a torch checkpoint file)"
            ) from exc
        if not isinstance(d, dict) or d.get("format") != CHECKPOINT_FORMAT:
            fmt = d.get("format") if isinstance(d, dict) else None
            raise DataError(f"{path}: unsupported checkpoint format {fmt!r}")
        try:
            return cls(
                config=TrainConfig.from_json(d["config"]),
                model_state=d["model_state"],
                normalisation=Normalisation.from_dict(d["normalisation"]),
                radii_m=tuple(float(r) for r in d["radii_m"]),
                feature_names=tuple(str(n) for n in d["feature_names"]),
                n_actions=int(d["n_actions"]),
                training_objects=tuple(str(n) for n in d["training_objects"]),
                train_states=[(str(o), int(a)) for o, a in d["train_states"]],
                heldout_view_states=[(str(o), int(a)) for o, a in d["heldout_view_states"]],
                train_action_mean_reward=[float(v) for v in d["train_action_mean_reward"]],
                view_voxel_m=None if d["view_voxel_m"] is None else float(d["view_voxel_m"]),
                cycles_done=int(d["cycles_done"]),
                steps_done=int(d["steps_done"]),
                history=[CycleRecord(**h) for h in d["history"]],
                optimizer_state=d["optimizer_state"],
                generator_state=d["generator_state"],
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f"{path}: malformed checkpoint: {exc!r}") from exc
