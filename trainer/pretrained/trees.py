"""Regression trees as flat numpy arrays, and their vectorised evaluation.

A :class:`TreeEnsemble` is what a fitted squared-error
``sklearn.ensemble.HistGradientBoostingRegressor`` computes: a baseline plus the sum of
the leaf values its trees route a feature row to. A node is either a leaf (its
``value``) or a numeric split: the row goes to ``left`` when its feature value is
``<= threshold``, to ``right`` when it is greater, and to the side ``missing_left``
says when the value is NaN (sklearn's missing-value routing; it also sends +-inf
through the comparison).

Nodes of every tree are concatenated; ``tree_offsets[t]`` is the root of tree ``t`` and
``left`` / ``right`` are indices into the concatenation. Every child has a larger index
than its parent and lies in its parent's tree (checked by :meth:`TreeEnsemble.validate`),
so a walk from a root ends at a leaf within ``max_depth`` steps.

:func:`from_sklearn` reads a fitted regressor's predictors (``_predictors``: sklearn has
no public accessor for the histogram trees' nodes; the attributes used are named there)
and refuses what this evaluator does not implement (categorical splits, several trees
per iteration, a link other than the identity).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import NDArray

from trainer.errors import ConfigError, DataError

#: Rows x trees evaluated at once (bounds the evaluator's memory: ~100 MB of int64s).
CHUNK_CELLS = 4_000_000


@dataclass(frozen=True, eq=False)
class TreeEnsemble:
    """``baseline + sum_t tree_t(x)`` over ``n_features``-wide rows (see the module)."""

    baseline: float
    n_features: int
    tree_offsets: NDArray[np.int64]  # (T + 1,) first node of each tree, then the node count
    feature: NDArray[np.int32]  # (N,) split feature (unused at leaves)
    threshold: NDArray[np.float64]  # (N,) go left when x[feature] <= threshold
    left: NDArray[np.int32]  # (N,) global index of the left child (unused at leaves)
    right: NDArray[np.int32]  # (N,)
    missing_left: NDArray[np.bool_]  # (N,) where a NaN goes
    is_leaf: NDArray[np.bool_]  # (N,)
    value: NDArray[np.float64]  # (N,) leaf value (unused at internal nodes)

    @property
    def n_trees(self) -> int:
        return int(self.tree_offsets.shape[0]) - 1

    @property
    def n_nodes(self) -> int:
        return int(self.feature.shape[0])

    @cached_property
    def max_depth(self) -> int:
        """Edges on the longest root-to-leaf path of any tree (levels walked breadth first;
        needs :meth:`validate`'s guarantees to end)."""
        frontier = self.tree_offsets[:-1]
        depth = 0
        while frontier.size:
            inner = frontier[~self.is_leaf[frontier]]
            if not inner.size:
                break
            frontier = np.concatenate([self.left[inner], self.right[inner]]).astype(np.int64)
            depth += 1
        return depth

    def validate(self, where: str = "tree ensemble") -> None:
        """Raise :class:`DataError` (naming ``where``) unless the arrays form trees."""
        n = self.n_nodes
        arrays: dict[str, NDArray[np.generic]] = {
            "threshold": self.threshold, "left": self.left, "right": self.right,
            "missing_left": self.missing_left, "is_leaf": self.is_leaf, "value": self.value}
        for name, arr in arrays.items():
            if arr.shape != (n,):
                raise DataError(f"{where}: {name} has shape {arr.shape}, expected ({n},)")
        off = self.tree_offsets
        if off.ndim != 1 or off.shape[0] < 2 or off[0] != 0 or off[-1] != n \
                or np.any(np.diff(off) < 1):
            raise DataError(f"{where}: tree offsets do not partition the {n} nodes")
        if not np.isfinite(self.baseline):
            raise DataError(f"{where}: baseline {self.baseline} is not finite")
        if self.n_features < 1:
            raise DataError(f"{where}: n_features must be >= 1, got {self.n_features}")
        leaf_values = self.value[self.is_leaf]
        if not np.isfinite(leaf_values).all():
            raise DataError(f"{where}: a leaf value is not finite")
        internal = np.flatnonzero(~self.is_leaf)
        tree_of = np.repeat(np.arange(self.n_trees), np.diff(off))
        f = self.feature[internal]
        if f.size and (f.min() < 0 or f.max() >= self.n_features):
            raise DataError(f"{where}: a split feature is outside 0..{self.n_features - 1}")
        if np.isnan(self.threshold[internal]).any():
            raise DataError(f"{where}: a split threshold is NaN")
        for child in (self.left[internal], self.right[internal]):
            if child.size and (child.min() < 0 or child.max() >= n):
                raise DataError(f"{where}: a child index is outside 0..{n - 1}")
            if np.any(child <= internal) or np.any(tree_of[child] != tree_of[internal]):
                raise DataError(f"{where}: a child is not after its parent in the same tree")
        # every non-root node is the child of exactly one node: a forest of trees
        parents = np.zeros(n, dtype=np.int64)
        np.add.at(parents, self.left[internal], 1)
        np.add.at(parents, self.right[internal], 1)
        roots = np.zeros(n, dtype=bool)
        roots[off[:-1]] = True
        if np.any(parents[~roots] != 1) or np.any(parents[roots] != 0):
            raise DataError(f"{where}: the nodes do not form {self.n_trees} trees")

    def predict(self, x: NDArray[np.floating]) -> NDArray[np.float64]:
        """(n,) predictions of the (n, n_features) rows ``x`` (NaN: missing)."""
        rows = np.asarray(x, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != self.n_features:
            raise ConfigError(f"feature rows must be (n, {self.n_features}), got {rows.shape}")
        out = np.full(rows.shape[0], self.baseline, dtype=np.float64)
        if rows.shape[0] == 0:
            return out
        step = max(1, CHUNK_CELLS // max(self.n_trees, 1))
        depth = self.max_depth
        for start in range(0, rows.shape[0], step):
            part = rows[start:start + step]
            leaves = self._leaves(part, depth)  # (n, T)
            vals = self.value[leaves]
            acc = out[start:start + step]
            for t in range(self.n_trees):  # sklearn's order of summation: tree by tree
                acc += vals[:, t]
        return out

    def _leaves(self, rows: NDArray[np.float64], depth: int) -> NDArray[np.int64]:
        """(n, T) index of the leaf each row reaches in each tree."""
        n = rows.shape[0]
        node = np.broadcast_to(self.tree_offsets[:-1], (n, self.n_trees)).astype(np.int64)
        r = np.arange(n)[:, None]
        for _ in range(depth):
            leaf = self.is_leaf[node]
            if leaf.all():
                break
            v = rows[r, self.feature[node]]
            go_left = np.where(np.isnan(v), self.missing_left[node], v <= self.threshold[node])
            child = np.where(go_left, self.left[node], self.right[node])
            node = np.where(leaf, node, child)
        return node


def from_sklearn(model: object) -> TreeEnsemble:
    """The trees of a fitted ``HistGradientBoostingRegressor`` (squared error)."""
    name = type(model).__name__
    predictors = getattr(model, "_predictors", None)
    baseline = getattr(model, "_baseline_prediction", None)
    if predictors is None or baseline is None:
        raise ConfigError(f"{name} is not a fitted HistGradientBoostingRegressor")
    if getattr(model, "n_trees_per_iteration_", 1) != 1:
        raise ConfigError(f"{name}: {model.n_trees_per_iteration_} trees per iteration "  # type: ignore[attr-defined]
                          "(only single-output regression is supported)")
    if getattr(model, "_preprocessor", None) is not None:
        raise ConfigError(f"{name}: categorical features are not supported")
    link = getattr(getattr(model, "_loss", None), "link", None)
    if link is None or type(link).__name__ != "IdentityLink":
        raise ConfigError(f"{name}: link {type(link).__name__} is not the identity "
                          "(only the squared-error loss is supported)")
    base = np.asarray(baseline, dtype=np.float64).reshape(-1)
    if base.shape != (1,):
        raise ConfigError(f"{name}: baseline of shape {np.shape(baseline)}")
    nodes = [it[0].nodes for it in predictors]
    if not nodes:
        raise ConfigError(f"{name} has no trees")
    sizes = np.array([len(nd) for nd in nodes], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
    cat = np.concatenate([nd["is_categorical"] for nd in nodes]).astype(bool)
    leaf = np.concatenate([nd["is_leaf"] for nd in nodes]).astype(bool)
    if np.any(cat & ~leaf):
        raise ConfigError(f"{name}: categorical splits are not supported")
    shift = np.repeat(offsets[:-1], sizes)
    left = np.concatenate([nd["left"] for nd in nodes]).astype(np.int64) + shift
    right = np.concatenate([nd["right"] for nd in nodes]).astype(np.int64) + shift
    left = np.where(leaf, 0, left)
    right = np.where(leaf, 0, right)
    feat = np.where(leaf, 0, np.concatenate([nd["feature_idx"] for nd in nodes]))
    thr = np.where(leaf, 0.0, np.concatenate([nd["num_threshold"] for nd in nodes]))
    n_features = int(getattr(model, "n_features_in_", 0))
    ens = TreeEnsemble(
        baseline=float(base[0]), n_features=n_features, tree_offsets=offsets,
        feature=feat.astype(np.int32), threshold=thr.astype(np.float64),
        left=left.astype(np.int32), right=right.astype(np.int32),
        missing_left=np.concatenate([nd["missing_go_to_left"] for nd in nodes]).astype(bool)
        & ~leaf,
        is_leaf=leaf,
        value=np.where(leaf, np.concatenate([nd["value"] for nd in nodes]), 0.0)
        .astype(np.float64))
    ens.validate(f"{name}'s trees")
    return ens
