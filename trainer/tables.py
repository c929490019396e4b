"""In-memory Betti tables per object: what the policy trains and is evaluated on.

The persistent hash table (SQLite, :mod:`trainer.hashtable`) loads into these. A table
holds, for every unordered pair of actions (a, b) of one object, the Betti numbers of
the union of the two bucket views (a == b: the single view).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.errors import DataError


@dataclass(frozen=True)
class ObjectTable:
    """Betti numbers of all single views and pairwise unions of one object.

    ``betti[a, b, r, k]``: beta_k (k = 0, 1) at radius ``radii_m[r]`` of the union of the
    views of buckets a and b; symmetric in (a, b); ``-1`` where unknown. ``valid[a]`` is
    False for buckets with no view (masked actions). ``grid`` is the action grid the
    views were bucketed on (with the recording's rig geometry), when known.
    """

    object_name: str
    radii_m: tuple[float, ...]
    betti: NDArray[np.int32]  # (A, A, R, 2)
    valid: NDArray[np.bool_]  # (A,)
    grid: ActionGrid | None = None

    def __post_init__(self) -> None:
        A = self.valid.shape[0]
        if self.betti.shape != (A, A, len(self.radii_m), 2):
            raise DataError(
                f"table {self.object_name!r}: betti shape {self.betti.shape} does not match "
                f"({A}, {A}, {len(self.radii_m)}, 2)"
            )
        if self.grid is not None and self.grid.n_actions != A:
            raise DataError(
                f"table {self.object_name!r}: {A} actions but its grid "
                f"{self.grid.n_yaw} x {self.grid.n_pitch} has {self.grid.n_actions}"
            )

    @property
    def n_actions(self) -> int:
        return int(self.valid.shape[0])

    def values(self, alpha: float) -> NDArray[np.float64]:
        """V[a, b] = alpha * sum_r beta1 - (1 - alpha) * sum_r beta0; NaN where unknown."""
        b = self.betti.astype(np.float64)
        v = alpha * b[..., 1].sum(axis=-1) - (1.0 - alpha) * b[..., 0].sum(axis=-1)
        known = (self.betti >= 0).all(axis=(-1, -2))
        return np.where(known, v, np.nan)

    def rewards(self, alpha: float) -> NDArray[np.float64]:
        """R[s, a] = V(s U a) - V(s); NaN where unknown or either bucket is invalid."""
        v = self.values(alpha)
        r = v - np.diag(v)[:, None]
        mask = self.valid[:, None] & self.valid[None, :]
        return np.where(mask, r, np.nan)

    def observation_betti(self, state: int) -> NDArray[np.int32]:
        """(R, 2) Betti pairs of the single view of ``state``."""
        return np.asarray(self.betti[state, state])
