"""The topological value of a cloud and the reward of adding a view (paper eq. 3)."""

from __future__ import annotations

from trainer.errors import ConfigError
from trainer.topology.result import BettiNumbers

DEFAULT_ALPHA = 0.15


def _check_alpha(alpha: float) -> None:
    if not 0.0 <= alpha <= 1.0:
        raise ConfigError(f"alpha must be within [0, 1], got {alpha!r}")


def topological_value(b: BettiNumbers, alpha: float = DEFAULT_ALPHA) -> float:
    """``V = alpha * sum_r beta1(r) - (1 - alpha) * sum_r beta0(r)``."""
    _check_alpha(alpha)
    return alpha * float(sum(b.beta1)) - (1.0 - alpha) * float(sum(b.beta0))


def reward(prev: BettiNumbers, union: BettiNumbers, alpha: float = DEFAULT_ALPHA) -> float:
    """``R = V(prev U new) - V(prev)``: ``union`` is the Betti numbers of the union cloud.

    Both must be evaluated at the same radii (a :class:`ConfigError` otherwise).
    """
    if prev.radii_m != union.radii_m:
        raise ConfigError(
            f"reward: radii differ between prev {prev.radii_m} and union {union.radii_m}"
        )
    return topological_value(union, alpha) - topological_value(prev, alpha)
