"""What a model file says about itself (``nbv-train info``): portable ``.npz`` models and
the paper network's ``.pt`` checkpoints."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

from trainer.errors import DataError

ModelKind = Literal["trees", "paper-network"]


@dataclass(frozen=True)
class ModelInfo:
    """A model file's description: a JSON-able document and its readable lines."""

    path: Path
    kind: ModelKind
    size_bytes: int
    document: dict[str, Any]
    lines: tuple[str, ...]

    def to_json(self) -> str:
        return json.dumps({"path": str(self.path), "kind": self.kind,
                           "size_bytes": self.size_bytes, **self.document}, indent=1)


def is_portable(path: Path) -> bool:
    """Whether ``path`` is (meant to be) a portable model: a ``.npz`` name, or an archive
    with a ``format`` entry whatever its name."""
    from trainer.pretrained.format import SUFFIX, is_model_file

    return Path(path).suffix == SUFFIX or is_model_file(path)


def _f(v: float | None, digits: int = 3) -> str:
    return "n/a" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"


def trees_info(path: Path) -> ModelInfo:
    from trainer.pretrained.format import read_model

    model = read_model(path)
    m = model.metadata
    t, f, p, v = m.training, m.features, m.provenance, m.validation
    size = path.stat().st_size
    lines = [
        f"{path}: portable tree model ({_mb(size)}), benchmark candidate {m.candidate}",
        f"  policy: {m.description}",
        "  members: " + "; ".join(f"{c.label} ({c.n_trees} trees, {c.n_nodes} nodes)"
                                  for c in m.members),
        f"  grid: {t.n_yaw} x {t.n_pitch} ({t.n_yaw * t.n_pitch} actions); alpha {t.alpha}",
        f"  data: bench size {t.bench_size or 'unknown'}, split v{t.split_version}, "
        f"{len(t.training_objects)} training objects of {len(t.training_families)} families "
        f"({', '.join(t.training_families)})",
        f"  training objects: {', '.join(t.training_objects)}",
        f"  features: version {f.features_version}, {len(f.feature_names)} columns; Betti "
        f"radii {list(f.radii_m)} m; view voxel {f.view_voxel_m} m; normals radius "
        f"{f.normal_radius_m} m, {f.normal_neighbours} neighbours",
    ]
    if v is None:
        lines.append("  validation: none recorded (exported without results.json)")
    else:
        lines.append(f"  validation (pooled over the folds; chosen: {v.chosen}):")
        for c in v.candidates:
            mark = "  <- chosen" if c.label == v.chosen else ""
            folds = ", ".join(_f(x) for x in c.per_fold)
            lines.append(f"    {c.label:<22} {_f(c.validation_score)}  per fold [{folds}]"
                         f"{mark}")
        if v.test_score is not None:
            lines.append(f"  test families ({v.test_states} states of "
                         f"{len(v.test_objects)} objects): normalised score "
                         f"{v.test_score.text()}")
        lines.append(f"  figures from: {v.results_file}")
    dirty = " (uncommitted changes)" if p.git_dirty else ""
    lines += [
        f"  created {p.created_utc}, git {p.git_commit or 'unknown'}{dirty}, "
        f"sklearn {p.sklearn_version}, topo-nbv {p.topo_nbv_version}",
        f"  from bundle {p.source_bundle} (sha256 {p.source_bundle_sha256[:16]}...)",
    ]
    problems = model.problems()
    if problems:
        lines.append("  NOT USABLE with this code: " + "; ".join(problems))
    doc = {**m.to_dict(), "usable": not problems, "problems": problems}
    return ModelInfo(path, "trees", size, doc, tuple(lines))


def checkpoint_info(path: Path) -> ModelInfo:
    from trainer.policy.checkpoint import Checkpoint

    ck = Checkpoint.load(path)
    cfg = ck.config
    size = path.stat().st_size
    last = ck.history[-1] if ck.history else None
    lines = [
        f"{path}: paper-network checkpoint ({_mb(size)}), {cfg.mode} mode",
        f"  network: hidden {list(cfg.network.hidden_sizes)}, dropout {cfg.network.dropout}; "
        f"{len(ck.feature_names)} inputs, {ck.n_actions} actions",
        f"  grid: {cfg.n_yaw} x {cfg.n_pitch}; alpha {cfg.alpha}; Betti radii "
        f"{list(ck.radii_m)} m; view voxel {ck.view_voxel_m} m",
        f"  data: {cfg.db}; {len(ck.training_objects)} training objects: "
        f"{', '.join(ck.training_objects)}; {len(ck.train_states)} training states, "
        f"{len(ck.heldout_view_states)} held-out view states",
        f"  training: {ck.cycles_done} of {cfg.cycles} cycles, {ck.steps_done} steps, "
        f"lr {cfg.learning_rate:g}, batch {cfg.batch_size}, seed {cfg.seed}",
    ]
    if last is not None:
        lines.append(f"  last cycle: loss {last.train_loss:.4f}, test reward "
                     f"{_f(last.test_reward)} (oracle {_f(last.test_oracle_reward)}, random "
                     f"{_f(last.test_random_reward)})")
    doc = {"config": json.loads(cfg.to_json()), "radii_m": list(ck.radii_m),
           "view_voxel_m": ck.view_voxel_m, "n_actions": ck.n_actions,
           "feature_names": list(ck.feature_names),
           "training_objects": list(ck.training_objects),
           "n_train_states": len(ck.train_states),
           "n_heldout_view_states": len(ck.heldout_view_states),
           "cycles_done": ck.cycles_done, "steps_done": ck.steps_done,
           "last_cycle": None if last is None else _finite(asdict(last))}
    return ModelInfo(path, "paper-network", size, doc, tuple(lines))


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in d.items()}


def model_info(path: Path) -> ModelInfo:
    """The description of the model file at ``path`` (either kind)."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"no model file at {path}")
    return trees_info(path) if is_portable(path) else checkpoint_info(path)
