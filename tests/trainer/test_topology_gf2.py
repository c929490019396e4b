"""The GF(2) rank of the engine's leftover rows, against a dense elimination."""

from __future__ import annotations

import numpy as np
import pytest

from trainer.topology.gf2 import gf2_rank_rows3


def _dense_rank(rows: np.ndarray, n_cols: int) -> int:
    m = np.zeros((rows.shape[0], n_cols), dtype=bool)
    for r, row in enumerate(rows):
        m[r, row] = True
    rank = 0
    for c in range(n_cols):
        hit = np.flatnonzero(m[rank:, c])
        if hit.size == 0:
            continue
        p = rank + hit[0]
        m[[rank, p]] = m[[p, rank]]
        below = np.flatnonzero(m[:, c])
        below = below[below != rank]
        m[below] ^= m[rank]
        rank += 1
        if rank == m.shape[0]:
            break
    return rank


def _rows(rng: np.random.Generator, n_rows: int, n_cols: int) -> np.ndarray:
    return np.stack([rng.choice(n_cols, 3, replace=False) for _ in range(n_rows)]).astype(np.int32)


@pytest.mark.parametrize("seed", range(6))
def test_rank_agrees_with_a_dense_elimination(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n_cols = int(rng.integers(4, 40))
    rows = _rows(rng, int(rng.integers(1, 60)), n_cols)
    assert gf2_rank_rows3(rows, rows.shape[0]) == _dense_rank(rows, n_cols)


def test_repeated_and_permuted_rows_add_nothing() -> None:
    # the engine's leftovers repeat a few rows many times, in any column order
    rng = np.random.default_rng(7)
    base = _rows(rng, 12, 30)
    rank = gf2_rank_rows3(base, base.shape[0])
    assert rank == _dense_rank(base, 30)
    copies = np.concatenate([rng.permuted(base, axis=1) for _ in range(50)])
    rng.shuffle(copies)
    assert gf2_rank_rows3(copies, copies.shape[0]) == rank
    assert gf2_rank_rows3(copies, 0) == 0  # only the first n_rows count
