"""Bucket representatives: nearest to the centre by angle, yaw wrap, K per bucket, coverage."""

from __future__ import annotations

import math

import numpy as np
import pytest

from trainer.actions import ActionGrid
from trainer.errors import ConfigError
from trainer.views.buckets import (
    Coverage,
    distance_to_centre_rad,
    select_representatives,
    wrap_angle_rad,
)


def test_wrap_angle() -> None:
    assert wrap_angle_rad(0.0) == 0.0
    assert wrap_angle_rad(2 * math.pi - 0.1) == pytest.approx(-0.1)
    assert wrap_angle_rad(-2 * math.pi + 0.1) == pytest.approx(0.1)
    assert -math.pi <= wrap_angle_rad(math.pi) < math.pi


def test_distance_wraps_around_yaw() -> None:
    g = ActionGrid()
    # yaw bucket 0 spans ticks [0, 204.8); its centre is at 102.4 ticks. Tick 4095 is in
    # bucket 19, and tick 4096 (== 0) is 102.4 ticks from bucket 0's centre, not 3993.6.
    tick = 2 * math.pi / 4096
    _, pc = g.centre_ticks(g.index(0, 3))
    assert distance_to_centre_rad(g, g.index(0, 3), 4096, pc) == pytest.approx(
        102.4 * tick, abs=1e-3
    )
    y19, _ = g.centre_ticks(g.index(19, 3))
    # bucket 19's centre (~3993.6) is 2 * 102.4 ticks from tick 0 across the wrap
    assert distance_to_centre_rad(g, g.index(19, 3), 0, pc) == pytest.approx(
        (4096 - y19) * tick, abs=1e-3
    )


def test_yaw_wrap_buckets_0_and_4096_together() -> None:
    g = ActionGrid()
    pitch = 2048
    sel = select_representatives(g, [0, 4096, 4095, 5], [pitch] * 4, views_per_bucket=3)
    a0 = g.bucket_of(0, pitch)
    a19 = g.bucket_of(4095, pitch)
    assert a0 is not None and a19 is not None and a0 != a19
    assert sel.coverage.counts[a0] == 3  # 0, 4096 and 5 all counted in bucket 0
    # tick 5 is nearest to the centre (102.4); 0 and 4096 are the same angle and tie,
    # broken by input order
    assert sel.members[a0] == (3, 0, 1)
    assert sel.distances_rad[a0][1] == pytest.approx(sel.distances_rad[a0][2], abs=1e-12)
    assert sel.members[a19] == (2,)


def test_bucket_edges_assign_by_angle() -> None:
    g = ActionGrid()
    width = 4096 / 20
    yaw = [width - 0.01, width + 0.01]
    sel = select_representatives(g, yaw, [2048, 2048])
    assert [g.split(a)[0] for a in sel.actions] == [0, 1]
    # pitch limits are inclusive; outside them the capture is counted, not kept
    sel = select_representatives(g, [100, 100, 100, 100], [1024, 3072, 1023, 3073])
    assert [g.split(a)[1] for a in sel.actions] == [0, 9]
    assert sel.coverage.out_of_range == 2


def test_representative_is_nearest_to_centre_and_k_per_bucket() -> None:
    g = ActionGrid()
    a = g.index(7, 4)
    cy, cp = g.centre_ticks(a)
    yaw = [cy + 60, cy - 5, cy + 20, cy, cy - 40]
    pitch = [cp, cp + 3, cp - 20, cp + 1, cp]
    sel = select_representatives(g, yaw, pitch, views_per_bucket=3)
    assert sel.members[a] == (3, 1, 2)
    assert list(sel.distances_rad[a]) == sorted(sel.distances_rad[a])
    assert sel.representative(a) == 3
    assert sel.selected_positions() == [3, 1, 2]
    one = select_representatives(g, yaw, pitch)
    assert one.members[a] == (3,)
    with pytest.raises(ConfigError, match="views_per_bucket"):
        select_representatives(g, yaw, pitch, views_per_bucket=0)
    with pytest.raises(ConfigError, match="differ in length"):
        select_representatives(g, yaw, pitch[:2])


def test_empty_buckets_reported_and_masked_never_filled() -> None:
    g = ActionGrid(n_yaw=4, n_pitch=2)
    rng = np.random.default_rng(0)
    # only yaw buckets 0 and 1 are sampled
    yaw = rng.uniform(0, 2047, 300)
    pitch = rng.uniform(1024, 3072, 300)
    sel = select_representatives(g, yaw, pitch)
    cov = sel.coverage
    assert cov.n_filled == 4
    assert cov.empty_actions == (4, 5, 6, 7)
    assert cov.fraction == pytest.approx(0.5)
    assert cov.valid.tolist() == [True] * 4 + [False] * 4
    assert set(sel.members) == {0, 1, 2, 3}
    assert sel.representative(5) is None
    assert "4/8 buckets filled" in cov.summary() and "empty: 4, 5, 6, 7" in cov.summary()
    assert Coverage.from_dict(cov.to_dict()) == cov
    assert sum(cov.counts) == 300


def test_uniform_poses_fill_the_default_grid() -> None:
    g = ActionGrid()
    rng = np.random.default_rng(1)
    yaw = rng.integers(0, 4096, 3000)
    pitch = rng.integers(1024, 3073, 3000)
    sel = select_representatives(g, yaw, pitch, views_per_bucket=2)
    assert sel.coverage.n_filled == 200
    buckets = [g.bucket_of(int(y), int(p)) for y, p in zip(yaw, pitch, strict=True)]
    dist = [
        distance_to_centre_rad(g, b, int(y), int(p)) if b is not None else np.inf
        for b, y, p in zip(buckets, yaw, pitch, strict=True)
    ]
    for a in sel.actions:
        assert all(buckets[pos] == a for pos in sel.members[a])
        # the representative beats every other member of its bucket
        others = [d for d, b in zip(dist, buckets, strict=True) if b == a]
        assert sel.distances_rad[a][0] == pytest.approx(min(others))
        assert len(sel.members[a]) == min(2, len(others))
