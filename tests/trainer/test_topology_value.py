"""The topological value V and the reward R."""

from __future__ import annotations

import pytest

from trainer.errors import ConfigError
from trainer.topology import BettiNumbers, reward, topological_value

R3 = (0.002, 0.003, 0.004)


def test_value_by_hand() -> None:
    b = BettiNumbers(R3, beta0=(5, 2, 1), beta1=(40, 10, 2), n_points=100)
    assert topological_value(b) == pytest.approx(0.15 * 52 - 0.85 * 8)
    assert topological_value(b, alpha=1.0) == 52.0
    assert topological_value(b, alpha=0.0) == -8.0


def test_reward_is_value_difference() -> None:
    prev = BettiNumbers(R3, (3, 1, 1), (4, 1, 0), 10)
    union = BettiNumbers(R3, (2, 1, 1), (9, 2, 1), 20)
    assert reward(prev, union, 0.3) == pytest.approx(
        topological_value(union, 0.3) - topological_value(prev, 0.3)
    )
    assert reward(prev, prev) == 0.0


def test_bad_alpha_and_mismatched_radii() -> None:
    b = BettiNumbers(R3, (1, 1, 1), (0, 0, 0), 1)
    with pytest.raises(ConfigError, match="alpha"):
        topological_value(b, 1.5)
    other = BettiNumbers((0.002,), (1,), (0,), 1)
    with pytest.raises(ConfigError, match="radii"):
        reward(b, other)
