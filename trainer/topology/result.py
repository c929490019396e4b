"""The typed result of a Betti-number evaluation."""

from __future__ import annotations

from dataclasses import dataclass

from trainer.errors import DataError


@dataclass(frozen=True)
class BettiNumbers:
    """beta0 and beta1 of the Vietoris-Rips complex of one cloud at each radius.

    Convention: an edge is in the complex at radius r when its length is <= r (lengths in
    float64, :func:`trainer.topology.edges.edge_lengths`); a persistence bar [birth, death)
    counts at r when birth <= r < death, i.e. ``beta_k[i]`` is the k-th Betti number of
    the complex at ``radii_m[i]``.
    """

    radii_m: tuple[float, ...]
    beta0: tuple[int, ...]
    beta1: tuple[int, ...]
    n_points: int

    def __post_init__(self) -> None:
        if not (len(self.radii_m) == len(self.beta0) == len(self.beta1)):
            raise DataError(
                f"BettiNumbers: {len(self.radii_m)} radii but {len(self.beta0)} beta0 and "
                f"{len(self.beta1)} beta1 values"
            )

    @property
    def n_radii(self) -> int:
        return len(self.radii_m)
