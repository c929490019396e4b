"""Training of the bandit policy from the Betti hash table.

Two modes (``TrainConfig.mode``):

* ``paper`` (the paper's protocol): every cycle, ``train_batches`` batches of
  ``batch_size`` random (object, initial view) states train the network on the reward
  labels of all (valid) output nodes with a masked MSE; then ``test_batches`` batches
  are run with epsilon = 0 and the mean reward of the chosen action is recorded.
* ``online`` (a true multi-armed bandit): only the reward of the action taken is
  observed; actions are epsilon-greedy with epsilon decaying on a schedule, and the
  loss is on the chosen action only.

Speed: all observations, rewards and masks are tensors built once; every random draw
of a cycle (state indices, dropout masks, exploration) is made up front from one
seeded :class:`torch.Generator`, so the inner loop is a forward, a backward and an
optimiser step. The test batches run in eval mode, where batch norm uses its running
statistics and samples are independent, so they are evaluated as one large batch
(identical to 512 separate batches). Every RNG state is saved at cycle boundaries:
``--resume`` continues exactly as an uninterrupted run.
"""

from __future__ import annotations

import copy
import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor
from torch.nn import functional
from tqdm import tqdm

from trainer.errors import ConfigError, DataError
from trainer.policy.checkpoint import Checkpoint, CycleRecord
from trainer.policy.config import TrainConfig
from trainer.policy.dataset import (
    Normalisation,
    StateSet,
    build_states,
    encode_states,
    fit_normalisation,
    load_tables,
    split_views,
    table_voxel_size_m,
)
from trainer.policy.network import PolicyNetwork, masked_argmax
from trainer.tables import ObjectTable

log = logging.getLogger(__name__)

#: Samples per forward pass when evaluating many states at once (bounds memory).
EVAL_CHUNK = 8192


@dataclass(frozen=True)
class TrainResult:
    """Outcome of :func:`run` / :func:`train`."""

    checkpoint: Path
    mode: str
    cycles_done: int
    history: tuple[CycleRecord, ...]
    n_train_states: int
    n_test_states: int
    test_states_source: str  # "heldout_views" or "train"
    training_objects: tuple[str, ...]
    seconds: float


def run(cfg: TrainConfig) -> TrainResult:
    """Load the tables at ``cfg.db`` and train (or resume) the policy."""
    tables = load_tables(cfg.db)
    return train(adopt_table_grid(cfg, tables), tables, view_voxel_m=table_voxel_size_m(cfg.db))


def adopt_table_grid(cfg: TrainConfig, tables: Mapping[str, ObjectTable]) -> TrainConfig:
    """The config with the action grid (bucket counts and rig geometry) the tables were
    built on, when they record one; tables on different grids are refused."""
    grids = {t.grid for t in tables.values() if t.grid is not None}
    if not grids:
        return cfg
    if len(grids) > 1:
        sizes = sorted({f"{g.n_yaw} x {g.n_pitch}" for g in grids})
        raise ConfigError(f"the tables were bucketed on different grids ({', '.join(sizes)})")
    grid = grids.pop()
    return replace(cfg, n_yaw=grid.n_yaw, n_pitch=grid.n_pitch, rig=grid.rig)


def training_objects(cfg: TrainConfig, tables: Mapping[str, ObjectTable]) -> tuple[str, ...]:
    """The objects a run trains on: ``cfg.objects`` or all but the held-out ones."""
    unknown = [n for n in (*cfg.objects, *cfg.split.heldout_objects) if n not in tables]
    if unknown:
        raise ConfigError(f"objects not in the table: {unknown} (have {sorted(tables)})")
    names = cfg.objects or tuple(n for n in sorted(tables) if n not in cfg.split.heldout_objects)
    if not names:
        raise ConfigError(
            f"no training objects left after holding out {list(cfg.split.heldout_objects)}"
        )
    return tuple(names)


@dataclass(frozen=True)
class PreparedData:
    """The training states of a run, with their split and normalisation."""

    states: StateSet
    train_idx: NDArray[np.int64]
    heldout_idx: NDArray[np.int64]
    normalisation: Normalisation
    observations: NDArray[np.float32]


def prepare(cfg: TrainConfig, tables: Mapping[str, ObjectTable]) -> PreparedData:
    grid = cfg.grid
    objects = training_objects(cfg, tables)
    states = build_states(tables, cfg.alpha, cfg.allow_same_view, objects)
    if states.n_actions != grid.n_actions:
        raise ConfigError(
            f"the tables have {states.n_actions} actions, the grid n_yaw={cfg.n_yaw} x "
            f"n_pitch={cfg.n_pitch} has {grid.n_actions}"
        )
    split = split_views(states, cfg.split)
    norm = fit_normalisation(states.subset(split.train), cfg.observation)
    obs = encode_states(states, grid, cfg.observation, norm)
    return PreparedData(states, split.train, split.heldout_views, norm, obs)


class TrainingLoop:
    """Tensors, network, optimiser and RNG of one training run; :meth:`cycle` runs one
    train/test cycle (used by :func:`train` and by bench/train_bench.py)."""

    def __init__(self, cfg: TrainConfig, data: PreparedData) -> None:
        self.cfg = cfg
        s = data.states
        scale = data.normalisation.reward_scale
        self.scale = scale
        self.x = torch.from_numpy(data.observations)
        self.m = torch.from_numpy(s.mask)
        self.r = torch.from_numpy(np.where(s.mask, s.rewards / scale, 0.0).astype(np.float32))
        self.oracle = torch.from_numpy((s.oracle_rewards() / scale).astype(np.float32))
        self.random = torch.from_numpy((s.random_rewards() / scale).astype(np.float32))
        self.train_idx = torch.from_numpy(data.train_idx.astype(np.int64))
        use_heldout = cfg.test_on == "heldout_views" and data.heldout_idx.size > 0
        self.test_source = "heldout_views" if use_heldout else "train"
        self.test_idx = torch.from_numpy(
            (data.heldout_idx if use_heldout else data.train_idx).astype(np.int64)
        )
        with torch.random.fork_rng():
            torch.manual_seed(cfg.seed)
            self.net = PolicyNetwork(self.x.shape[1], s.n_actions, cfg.network)
        self.opt = torch.optim.Adam(
            self.net.parameters(),
            lr=cfg.learning_rate,
            weight_decay=cfg.weight_decay,
            fused=True,
        )
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.step = 0
        self.total_steps = cfg.cycles * cfg.train_batches

    # --------------------------------------------------------------- one cycle
    def cycle(self, number: int) -> CycleRecord:
        """One cycle: ``train_batches`` optimiser steps, then the test batches."""
        cfg, g, net = self.cfg, self.gen, self.net
        t0 = time.perf_counter()
        T, B = cfg.train_batches, cfg.batch_size
        idx = self.train_idx[torch.randint(self.train_idx.numel(), (T, B), generator=g)]
        drop = net.sample_dropout_masks((T, B), g)
        # per-batch views made once (cheaper than indexing in the loop)
        drop_b: list[list[Tensor] | None] = (
            [None] * T if drop is None else [list(d) for d in zip(*(m.unbind(0) for m in drop),
                                                                  strict=True)]
        )
        rs, ms = self.r[idx], self.m[idx]
        net.train()
        if cfg.mode == "online":
            loss_t, chosen, eps = self._train_online(self.x[idx], rs, ms, drop_b)
        else:
            loss_t, chosen = self._train_paper(self.x[idx], rs, ms, drop_b)
            eps = 0.0
        train_reward = float(rs.gather(2, chosen.unsqueeze(2)).mean()) * self.scale
        test_reward, test_oracle, test_random = self.test(cfg.test_batches * B)
        return CycleRecord(
            cycle=number,
            train_loss=float(loss_t.mean()),
            train_reward=train_reward,
            test_reward=test_reward,
            test_oracle_reward=test_oracle,
            test_random_reward=test_random,
            epsilon=float(eps),
            seconds=time.perf_counter() - t0,
        )

    def _step(self, loss: Tensor) -> None:
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.step += 1

    def _train_paper(
        self, xs: Tensor, rs: Tensor, ms: Tensor, drop_b: list[list[Tensor] | None]
    ) -> tuple[Tensor, Tensor]:
        """Masked MSE on the rewards of every allowed action; returns the losses and
        the greedy action of every training sample (from the training forward pass)."""
        ws = ms.float()
        ws /= ws.sum(dim=(1, 2), keepdim=True).clamp_min(1.0)  # mean over allowed entries
        # sum_i w_i (p_i - r_i)^2 as one fused op: mse(sqrt(w) p, sqrt(w) r)
        sws = ws.sqrt_()
        swrs = rs * sws
        losses: list[Tensor] = []
        outputs: list[Tensor] = []
        for xb, swr, sw, db in zip(xs.unbind(0), swrs.unbind(0), sws.unbind(0), drop_b,
                                   strict=True):
            p = self.net(xb, db)
            loss = functional.mse_loss(p * sw, swr, reduction="sum")
            self._step(loss)
            losses.append(loss.detach())
            outputs.append(p.detach())
        chosen = masked_argmax(torch.stack(outputs), ms)
        return torch.stack(losses), chosen

    def _train_online(
        self, xs: Tensor, rs: Tensor, ms: Tensor, drop_b: list[list[Tensor] | None]
    ) -> tuple[Tensor, Tensor, float]:
        """Epsilon-greedy bandit: only the chosen action's reward is used."""
        cfg, g = self.cfg, self.gen
        T, B, n_actions = rs.shape
        explore_u = torch.rand((T, B), generator=g)
        random_a = torch.multinomial(ms.reshape(-1, n_actions).float(), 1, generator=g)
        random_a = random_a.view(T, B)
        losses: list[Tensor] = []
        chosen: list[Tensor] = []
        eps = 0.0
        for b, (xb, rb, mb, db) in enumerate(
            zip(xs.unbind(0), rs.unbind(0), ms.unbind(0), drop_b, strict=True)
        ):
            eps = cfg.epsilon.value(self.step, self.total_steps)
            p = self.net(xb, db)
            with torch.no_grad():
                greedy = masked_argmax(p, mb)
            a = torch.where(explore_u[b] < eps, random_a[b], greedy)
            a1 = a.unsqueeze(1)
            loss = (p.gather(1, a1) - rb.gather(1, a1)).square().mean()
            self._step(loss)
            losses.append(loss.detach())
            chosen.append(a)
        return torch.stack(losses), torch.stack(chosen), eps

    def test(self, n: int) -> tuple[float, float, float]:
        """Greedy (epsilon = 0) rewards of ``n`` random test states, in reward units."""
        if n == 0:
            return float("nan"), float("nan"), float("nan")
        ti = self.test_idx[torch.randint(self.test_idx.numel(), (n,), generator=self.gen)]
        self.net.eval()
        total = 0.0
        with torch.inference_mode():
            for start in range(0, n, EVAL_CHUNK):
                c = ti[start : start + EVAL_CHUNK]
                a = masked_argmax(self.net(self.x[c]), self.m[c])
                total += float(self.r[c].gather(1, a[:, None]).sum())
            oracle = float(self.oracle[ti].mean())
            random = float(self.random[ti].mean())
        return total / n * self.scale, oracle * self.scale, random * self.scale


def _checkpoint(
    loop: TrainingLoop, cfg: TrainConfig, data: PreparedData, history: list[CycleRecord],
    done: int, *, view_voxel_m: float | None,
) -> Checkpoint:
    s = data.states
    train_s = s.subset(data.train_idx)
    with np.errstate(invalid="ignore"):
        counts = train_s.mask.sum(axis=0)
        sums = np.where(train_s.mask, train_s.rewards, 0.0).sum(axis=0)
        mean_r = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return Checkpoint(
        config=cfg,
        model_state={k: v.detach().clone() for k, v in loop.net.state_dict().items()},
        normalisation=data.normalisation,
        radii_m=s.radii_m,
        feature_names=cfg.observation.feature_names(s.radii_m),
        n_actions=s.n_actions,
        training_objects=s.object_names,
        train_states=train_s.keys(),
        heldout_view_states=s.subset(data.heldout_idx).keys(),
        train_action_mean_reward=[float(v) for v in mean_r],
        view_voxel_m=view_voxel_m,
        cycles_done=done,
        steps_done=loop.step,
        history=list(history),
        optimizer_state=copy.deepcopy(loop.opt.state_dict()),
        generator_state=loop.gen.get_state(),
    )


def _restore(
    loop: TrainingLoop, cfg: TrainConfig, data: PreparedData
) -> tuple[list[CycleRecord], int]:
    ck = Checkpoint.load(cfg.out)
    diffs = cfg.differences(ck.config)
    if diffs:
        raise ConfigError(
            f"cannot resume {cfg.out}: the configuration differs from the checkpoint's in "
            f"{diffs}"
        )
    keys = data.states.subset(data.train_idx).keys()
    if ck.training_objects != data.states.object_names or ck.train_states != keys:
        raise DataError(
            f"cannot resume {cfg.out}: the tables at {cfg.db} give other training states "
            f"than the checkpoint's (objects {list(ck.training_objects)})"
        )
    if ck.optimizer_state is None or ck.generator_state is None:
        raise DataError(f"cannot resume {cfg.out}: it has no optimiser or RNG state")
    loop.net.load_state_dict(ck.model_state)
    loop.opt.load_state_dict(ck.optimizer_state)
    loop.gen.set_state(ck.generator_state)
    loop.step = ck.steps_done
    return list(ck.history), ck.cycles_done


def train(
    cfg: TrainConfig, tables: Mapping[str, ObjectTable], view_voxel_m: float | None = None
) -> TrainResult:
    """Train the policy on ``tables`` as ``cfg`` says; the checkpoint goes to ``cfg.out``.

    ``view_voxel_m``: the voxel filter the tables' views went through (saved in the
    checkpoint so that prediction filters an initial view the same way).
    """
    if cfg.out.exists() and not (cfg.resume or cfg.overwrite):
        raise ConfigError(f"{cfg.out} exists: resume it (--resume) or replace it (--overwrite)")
    if cfg.resume and not cfg.out.exists():
        raise ConfigError(f"nothing to resume: {cfg.out} does not exist")
    t_start = time.perf_counter()
    threads_before = torch.get_num_threads()
    torch.set_num_threads(cfg.num_threads)
    try:
        data = prepare(cfg, tables)
        loop = TrainingLoop(cfg, data)
        history: list[CycleRecord] = []
        done = 0
        if cfg.resume:
            history, done = _restore(loop, cfg, data)
        log.info(
            "training %s mode on %d states of %s (%d held-out views), test on %s",
            cfg.mode, data.train_idx.size, list(data.states.object_names),
            data.heldout_idx.size, loop.test_source,
        )
        bar = tqdm(
            range(done, cfg.cycles),
            initial=done,
            total=cfg.cycles,
            desc=f"train ({cfg.mode})",
            unit="cycle",
            disable=None if cfg.show_progress else True,
        )
        saved = done
        snapshot: Checkpoint | None = None  # the state at the last cycle boundary
        try:
            for c in bar:
                rec = loop.cycle(c + 1)
                history.append(rec)
                done = c + 1
                bar.set_postfix(loss=f"{rec.train_loss:.3f}", test=f"{rec.test_reward:.2f}")
                snapshot = _checkpoint(loop, cfg, data, history, done, view_voxel_m=view_voxel_m)
                if done % cfg.checkpoint_every == 0 or done == cfg.cycles:
                    snapshot.save(cfg.out)
                    saved = done
        except KeyboardInterrupt:
            if snapshot is not None and snapshot.cycles_done > saved:
                snapshot.save(cfg.out)
                log.warning("interrupted: saved %s at cycle %d (continue with --resume)",
                            cfg.out, snapshot.cycles_done)
            raise
        finally:
            bar.close()
        if saved != done or not cfg.out.exists():
            _checkpoint(loop, cfg, data, history, done, view_voxel_m=view_voxel_m).save(cfg.out)
    finally:
        torch.set_num_threads(threads_before)
    return TrainResult(
        checkpoint=cfg.out,
        mode=cfg.mode,
        cycles_done=done,
        history=tuple(history),
        n_train_states=int(data.train_idx.size),
        n_test_states=int(loop.test_idx.numel()),
        test_states_source=loop.test_source,
        training_objects=data.states.object_names,
        seconds=time.perf_counter() - t_start,
    )


def greedy_values(net: PolicyNetwork, x: Tensor) -> Tensor:
    """Eval-mode values of many observations, in chunks."""
    net.eval()
    with torch.inference_mode():
        return torch.cat([net(x[i : i + EVAL_CHUNK]) for i in range(0, x.shape[0], EVAL_CHUNK)])
