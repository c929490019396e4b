"""Rank over GF(2) of a small set of sparse rows (the leftover relations of the engine)."""

from __future__ import annotations

import numba
import numpy as np
from numba import types
from numba.typed import Dict, List
from numpy.typing import NDArray


@numba.njit(cache=True, nogil=True)
def _sym_diff(a: NDArray[np.int64], b: NDArray[np.int64]) -> NDArray[np.int64]:
    out = np.empty(a.shape[0] + b.shape[0], np.int64)
    i = 0
    j = 0
    k = 0
    while i < a.shape[0] and j < b.shape[0]:
        if a[i] < b[j]:
            out[k] = a[i]
            i += 1
            k += 1
        elif a[i] > b[j]:
            out[k] = b[j]
            j += 1
            k += 1
        else:
            i += 1
            j += 1
    while i < a.shape[0]:
        out[k] = a[i]
        i += 1
        k += 1
    while j < b.shape[0]:
        out[k] = b[j]
        j += 1
        k += 1
    return out[:k]


@numba.njit(cache=True, inline="always")
def sorted3(x: int, y: int, z: int) -> tuple[int, int, int]:
    """The three numbers in ascending order (a row of three classes as a key)."""
    if x > y:
        x, y = y, x
    if y > z:
        y, z = z, y
    if x > y:
        x, y = y, x
    return x, y, z


_ROW_KEY = types.UniTuple(types.int64, 3)  # a row as its sorted column ids


@numba.njit(cache=True, nogil=True)
def gf2_rank_rows3(rows: NDArray[np.int32], n_rows: int) -> int:
    """Rank over GF(2) of ``rows[:n_rows]``, each the set of its 3 distinct column ids.

    Gaussian elimination with the largest column of each row as its pivot.
    """
    pivot_of = Dict.empty(key_type=types.int64, value_type=types.int64)
    reduced = List()
    # the engine's leftovers repeat a few rows thousands of times (rows of the same three
    # surviving classes): a row seen before adds nothing to the rank
    seen = Dict.empty(key_type=_ROW_KEY, value_type=types.int64)
    for r in range(n_rows):
        x, y, z = sorted3(int(rows[r, 0]), int(rows[r, 1]), int(rows[r, 2]))
        if (x, y, z) in seen:
            continue
        seen[(x, y, z)] = r
        cur = np.empty(3, np.int64)
        cur[0] = x
        cur[1] = y
        cur[2] = z
        while cur.shape[0] > 0:
            low = cur[-1]
            if low not in pivot_of:
                pivot_of[low] = len(reduced)
                reduced.append(cur)
                break
            cur = _sym_diff(cur, reduced[pivot_of[low]])
    return len(reduced)
