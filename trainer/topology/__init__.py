"""Topology of point clouds: exact Betti numbers of Vietoris-Rips complexes at a few radii,
the topological value V and the reward R (paper, eq. 3)."""

from trainer.topology.edges import DEFAULT_RADII_M, InvalidCloudError
from trainer.topology.engine import compute_beta0, compute_betti
from trainer.topology.result import BettiNumbers
from trainer.topology.value import DEFAULT_ALPHA, reward, topological_value

__all__ = [
    "DEFAULT_ALPHA",
    "DEFAULT_RADII_M",
    "BettiNumbers",
    "InvalidCloudError",
    "compute_beta0",
    "compute_betti",
    "reward",
    "topological_value",
]
