"""The action grid: bucket edges, yaw wrap-around, index layout."""

from __future__ import annotations

import pytest

from trainer.actions import ActionGrid
from trainer.errors import ConfigError


def test_layout_is_yaw_major() -> None:
    g = ActionGrid()
    assert g.n_actions == 200
    assert g.index(3, 7) == 37
    assert g.split(37) == (3, 7)
    with pytest.raises(ConfigError, match="200"):
        g.split(200)


def test_yaw_wraps_by_angle() -> None:
    g = ActionGrid()
    # 4096 ticks is the same angle as 0: same bucket (the original grid's defect avoided).
    assert g.yaw_bucket(0) == g.yaw_bucket(4096) == 0
    assert g.yaw_bucket(4095) == 19
    assert g.yaw_bucket(-1) == 19


def test_bucket_edges() -> None:
    g = ActionGrid()
    width = 4096 / 20
    assert g.yaw_bucket(width - 0.01) == 0
    assert g.yaw_bucket(width + 0.01) == 1
    assert g.pitch_bucket(1024) == 0
    assert g.pitch_bucket(3072) == 9
    assert g.pitch_bucket(1023) is None
    assert g.pitch_bucket(3073) is None
    assert g.bucket_of(100, 1000) is None


def test_centres_round_trip() -> None:
    g = ActionGrid()
    for a in range(g.n_actions):
        assert g.bucket_of(*g.centre_ticks(a)) == a


def test_bucket_counts_from_config() -> None:
    g = ActionGrid(n_yaw=8, n_pitch=4)
    assert g.n_actions == 32
    assert all(g.bucket_of(*g.centre_ticks(a)) == a for a in range(32))
    with pytest.raises(ConfigError, match="n_yaw=0"):
        ActionGrid(n_yaw=0)


def test_angular_difference() -> None:
    g = ActionGrid()
    assert g.angular_difference_deg(55, 55) == pytest.approx(0.0, abs=1e-6)
    # Opposite yaw at pitch bucket 4 (centre -9 degrees): the two optical axes are
    # mirrored through the yaw axis, 180 - 2 * 9 = 162 degrees apart.
    a, b = g.index(0, 4), g.index(10, 4)
    assert g.angular_difference_deg(a, b) == pytest.approx(162.0, abs=0.1)
    assert g.angular_difference_deg(a, b) == pytest.approx(g.angular_difference_deg(b, a))
