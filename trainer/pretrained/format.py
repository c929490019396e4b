"""The portable model file: the benchmark's default policy without pickle.

FORMAT (version 1)
==================

A NumPy ``.npz`` archive (``numpy.savez_compressed``) read with ``allow_pickle=False``:
only numeric arrays and unicode strings, no object arrays, nothing executed on load.

=====================  ==========  ==================================================
entry                  dtype       content
=====================  ==========  ==================================================
``format``             unicode     ``"topo-nbv-trees"`` (anything else: a foreign file)
``format_version``     int64 ()    ``1``; a reader refuses a newer version
``metadata``           unicode     a JSON document, :class:`~.metadata.ModelMetadata`
``m{i}.baseline``      float64 ()  member ``i``'s baseline prediction
``m{i}.tree_offsets``  int64 (T+1)  first node of each of its T trees, then the node count
``m{i}.feature``       int32 (N)   split feature: a column of the feature rows
``m{i}.threshold``     float64 (N) go left when the value is ``<=`` it
``m{i}.left``          int32 (N)   left child (index into the member's N nodes)
``m{i}.right``         int32 (N)   right child
``m{i}.missing_left``  bool (N)    where a NaN value goes
``m{i}.is_leaf``       bool (N)
``m{i}.value``         float64 (N) leaf value (0 at internal nodes)
``m{i}.pose_sums``     float64 (A, A)  only when the member uses the lookup prior: the
``m{i}.pose_counts``   float64 (A, A)  pose table's sums and counts by (initial bucket,
                                   action), summed over the training objects
=====================  ==========  ==================================================

Members ``i = 0 .. len(metadata.members) - 1``; A = ``n_yaw * n_pitch`` actions. The
metadata has the grid (``training.n_yaw``, ``n_pitch`` and the rig geometry ``rig``), each
member's configuration (:class:`~trainer.benchmark.methods.FeaturePolicy` fields), the
feature settings (``FEATURES_VERSION``, the column names, Betti radii, the views' voxel
size, the normal and area constants of :mod:`trainer.benchmark.features`), the training
data (objects, families, bench size), the validation figures of the bench run and the
provenance (date, git commit, source bundle and its SHA-256). Trees: see
:mod:`.trees`. A model whose feature settings differ from the code's is read (``info``
shows it) but refused for scoring.

A single policy's scores are its trees' predictions (plus the prior when ``residual``);
an ensemble's are the mean of its members' scores standardised within each state, as
:class:`~trainer.benchmark.methods.EnsemblePolicy` computes them.
"""

from __future__ import annotations

import json
import os
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from trainer.errors import DataError
from trainer.pretrained.metadata import ModelMetadata
from trainer.pretrained.trees import TreeEnsemble

if TYPE_CHECKING:
    from trainer.actions import ActionGrid
    from trainer.benchmark.methods import FeaturePolicy, Policy

FORMAT_NAME = "topo-nbv-trees"
FORMAT_VERSION = 1
SUFFIX = ".npz"

_TREE_ARRAYS: dict[str, Any] = {
    "tree_offsets": np.int64, "feature": np.int32, "threshold": np.float64,
    "left": np.int32, "right": np.int32, "missing_left": np.bool_, "is_leaf": np.bool_,
    "value": np.float64,
}


@dataclass(frozen=True, eq=False)
class PortableMember:
    """One tree model of the file; trees' node indices are local to the member."""

    trees: TreeEnsemble
    pose_sums: NDArray[np.float64] | None  # (A, A); None: the member uses no prior
    pose_counts: NDArray[np.float64] | None


@dataclass(frozen=True, eq=False)
class PortableModel:
    """A model file's content."""

    metadata: ModelMetadata
    members: tuple[PortableMember, ...]
    path: Path | None = None

    @property
    def grid(self) -> ActionGrid:
        from recordings.rig import RigGeometry
        from trainer.actions import ActionGrid

        t = self.metadata.training
        return ActionGrid(t.n_yaw, t.n_pitch, rig=RigGeometry.from_dict(self.metadata.rig))

    @property
    def radii_m(self) -> tuple[float, ...]:
        return self.metadata.features.radii_m

    @property
    def view_voxel_m(self) -> float | None:
        return self.metadata.features.view_voxel_m

    def _where(self) -> str:
        return str(self.path) if self.path is not None else "the model"

    def problems(self) -> list[str]:
        """Why this code cannot score with the model (empty: it can)."""
        from trainer.benchmark.methods import feature_names

        f = self.metadata.features
        from trainer.benchmark.data import FEATURES_VERSION

        out = []
        if f.features_version != FEATURES_VERSION:
            out.append(f"it was made with features version {f.features_version}, this code "
                       f"computes version {FEATURES_VERSION}")
        out += f.code_mismatches()
        for m in self.metadata.members:
            want = feature_names(m.feature_set, len(f.radii_m))  # type: ignore[arg-type]
            if tuple(want) != f.feature_names:
                out.append(f"member {m.label}: its feature columns are not the code's "
                           f"({len(f.feature_names)} in the model, {len(want)} in the code)")
        return out

    def policy(self) -> Policy:
        """The benchmark's policy object, its sklearn models replaced by the trees here
        (the scores then come from the same code path as in the benchmark)."""
        from trainer.benchmark.methods import EnsemblePolicy

        bad = self.problems()
        if bad:
            raise DataError(f"{self._where()} cannot be used with this code: "
                            + "; ".join(bad) + " (export it again from a bench run of this "
                            "version)")
        grid = self.grid
        members = tuple(self._member_policy(i, grid) for i in range(len(self.members)))
        if self.metadata.ensemble:
            return EnsemblePolicy(members)
        if len(members) != 1:
            raise DataError(f"{self._where()}: a single policy with {len(members)} members")
        return members[0]

    def _member_policy(self, i: int, grid: ActionGrid) -> FeaturePolicy:
        from trainer.benchmark.methods import FeaturePolicy, PoseTable

        cfg, mem = self.metadata.members[i], self.members[i]
        A = grid.n_actions
        if mem.pose_sums is not None and mem.pose_counts is not None:
            # summed over objects already: lookup() without leave-out is the same table
            pose = PoseTable(mem.pose_sums[None], mem.pose_counts[None], ("(all)",))
        else:  # the prior is computed but never a column (view_only, not residual)
            pose = PoseTable(np.zeros((1, A, A)), np.zeros((1, A, A)), ("(none)",))
        return FeaturePolicy(
            grid, cfg.feature_set, residual=cfg.residual,  # type: ignore[arg-type]
            weighting=cfg.weighting, target=cfg.target,  # type: ignore[arg-type]
            max_iter=cfg.max_iter, learning_rate=cfg.learning_rate,
            max_leaf_nodes=cfg.max_leaf_nodes, l2=cfg.l2, seed=cfg.seed,
            model=mem.trees, pose=pose)


# ---------------------------------------------------------------------------- write
def write_model(path: Path, model: PortableModel) -> Path:
    """Write ``model`` to ``path`` atomically (a temporary file renamed over it)."""
    path = Path(path)
    if path.suffix != SUFFIX:
        raise DataError(f"{path}: a model file must end in {SUFFIX}")
    if len(model.members) != len(model.metadata.members):
        raise DataError(f"{len(model.members)} members, metadata for "
                        f"{len(model.metadata.members)}")
    arrays: dict[str, NDArray[Any]] = {
        "format": np.array(FORMAT_NAME),
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "metadata": np.array(json.dumps(model.metadata.to_dict(), indent=1, sort_keys=True)),
    }
    for i, m in enumerate(model.members):
        t = m.trees
        arrays[f"m{i}.baseline"] = np.array(t.baseline, dtype=np.float64)
        arrays[f"m{i}.tree_offsets"] = t.tree_offsets
        arrays[f"m{i}.feature"] = t.feature
        arrays[f"m{i}.threshold"] = t.threshold
        arrays[f"m{i}.left"] = t.left
        arrays[f"m{i}.right"] = t.right
        arrays[f"m{i}.missing_left"] = t.missing_left
        arrays[f"m{i}.is_leaf"] = t.is_leaf
        arrays[f"m{i}.value"] = t.value
        if m.pose_sums is not None and m.pose_counts is not None:
            arrays[f"m{i}.pose_sums"] = m.pose_sums
            arrays[f"m{i}.pose_counts"] = m.pose_counts
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    with tmp.open("wb") as fh:
        np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)
    return path


# ---------------------------------------------------------------------------- read
_READ_ERRORS = (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error)


def read_model(path: Path) -> PortableModel:
    """The model in ``path``; :class:`DataError` naming the file when it is missing, not
    a model file (foreign, truncated, damaged) or of a newer format."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"no model file at {path}")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return _read(path, npz)
    except DataError:
        raise
    except _READ_ERRORS as exc:
        raise DataError(f"{path} is not a readable topo-nbv model file "
                        f"({type(exc).__name__}: {exc})") from exc


def _read(path: Path, npz: Any) -> PortableModel:
    if not hasattr(npz, "files"):  # np.load of a bare .npy returns an array
        raise DataError(f"{path} is not a topo-nbv model file (a single array, not an archive)")
    keys = set(npz.files)
    if "format" not in keys:
        raise DataError(f"{path} is not a topo-nbv model file (no 'format' entry; it has "
                        f"{sorted(keys)[:6]})")
    fmt = str(npz["format"])
    if fmt != FORMAT_NAME:
        raise DataError(f"{path} is not a topo-nbv model file (format {fmt!r})")
    version = int(npz["format_version"])
    if version > FORMAT_VERSION:
        raise DataError(f"{path}: model format version {version} is newer than this code "
                        f"reads ({FORMAT_VERSION}): update topo-nbv")
    if version < 1:
        raise DataError(f"{path}: bad model format version {version}")
    try:
        doc = json.loads(str(npz["metadata"]))
    except json.JSONDecodeError as exc:
        raise DataError(f"{path}: the metadata is not JSON ({exc})") from exc
    meta = ModelMetadata.from_dict(doc, f"{path}: metadata")
    if not meta.members:
        raise DataError(f"{path}: the model has no members")
    A = meta.training.n_yaw * meta.training.n_pitch
    if meta.training.n_yaw < 1 or meta.training.n_pitch < 1:
        raise DataError(f"{path}: bad grid {meta.training.n_yaw} x {meta.training.n_pitch}")
    members = []
    for i, cfg in enumerate(meta.members):
        need = [f"m{i}.{k}" for k in ("baseline", *_TREE_ARRAYS)]
        missing = [k for k in need if k not in keys]
        if missing:
            raise DataError(f"{path}: member {i} ({cfg.label}) lacks {missing}")
        arr = {k: np.asarray(npz[f"m{i}.{k}"]) for k in _TREE_ARRAYS}
        for k, dtype in _TREE_ARRAYS.items():
            if arr[k].ndim != 1 or not np.can_cast(arr[k].dtype, dtype, casting="same_kind"):
                raise DataError(f"{path}: m{i}.{k} has dtype {arr[k].dtype} and shape "
                                f"{arr[k].shape}, expected a 1-D {np.dtype(dtype).name} array")
        trees = TreeEnsemble(
            baseline=float(np.asarray(npz[f"m{i}.baseline"], dtype=np.float64).reshape(())),
            n_features=len(meta.features.feature_names),
            tree_offsets=arr["tree_offsets"].astype(np.int64),
            feature=arr["feature"].astype(np.int32), threshold=arr["threshold"].astype(np.float64),
            left=arr["left"].astype(np.int32), right=arr["right"].astype(np.int32),
            missing_left=arr["missing_left"].astype(bool), is_leaf=arr["is_leaf"].astype(bool),
            value=arr["value"].astype(np.float64))
        trees.validate(f"{path}: member {i} ({cfg.label})")
        if trees.n_trees != cfg.n_trees:
            raise DataError(f"{path}: member {i} has {trees.n_trees} trees, its metadata "
                            f"says {cfg.n_trees}")
        sums = counts = None
        if cfg.has_prior:
            if f"m{i}.pose_sums" not in keys or f"m{i}.pose_counts" not in keys:
                raise DataError(f"{path}: member {i} ({cfg.label}) uses the prior but has no "
                                "pose table")
            sums = np.asarray(npz[f"m{i}.pose_sums"], dtype=np.float64)
            counts = np.asarray(npz[f"m{i}.pose_counts"], dtype=np.float64)
            if sums.shape != (A, A) or counts.shape != (A, A):
                raise DataError(f"{path}: member {i}'s pose table is {sums.shape}, expected "
                                f"({A}, {A})")
        members.append(PortableMember(trees, sums, counts))
    if not meta.ensemble and len(members) != 1:
        raise DataError(f"{path}: a single policy with {len(members)} members")
    return PortableModel(meta, tuple(members), path)


def is_model_file(path: Path) -> bool:
    """Whether ``path`` looks like a portable model file (a zip archive), not a torch
    checkpoint; by its first bytes, not its name."""
    try:
        with Path(path).open("rb") as fh:
            head = fh.read(4)
    except OSError:
        return False
    return head == b"PK\x03\x04" and zipfile.is_zipfile(path) and _has_format_entry(path)


def _has_format_entry(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as zf:
            return "format.npy" in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False
