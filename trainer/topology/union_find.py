"""Union-find kernels: connected components per radius (beta0), and the class forest of
the edge elimination (see :mod:`trainer.topology.engine`)."""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray


@numba.njit(cache=True, inline="always")
def find(parent: NDArray[np.int32], x: int) -> int:
    """Root of ``x``, halving the path on the way."""
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True, inline="always")
def find_or_zero(
    parent: NDArray[np.int32], known_zero: NDArray[np.uint8], x: int, zero: int
) -> int:
    """Root of ``x`` in the class forest of the edge elimination, ``zero`` when the class
    is zero; bit 0 of ``known_zero[x]`` (a byte per edge, set once an edge is known to be
    zero: zero is absorbing) answers without walking the forest. (The kernel keeps other
    flags in the byte's higher bits.)"""
    if known_zero[x] & 1:
        return zero
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


@numba.njit(cache=True, nogil=True)
def components_per_level(
    n: int, lo: NDArray[np.int32], hi: NDArray[np.int32], level_end: NDArray[np.int64]
) -> NDArray[np.int64]:
    """Number of connected components after the edges ``[0, level_end[l])``, per level."""
    parent = np.arange(n).astype(np.int32)
    count = n
    out = np.empty(level_end.shape[0], np.int64)
    e = 0
    for lv in range(level_end.shape[0]):
        while e < level_end[lv]:
            ra = find(parent, lo[e])
            rb = find(parent, hi[e])
            if ra != rb:
                parent[ra] = rb
                count -= 1
            e += 1
        out[lv] = count
    return out
