"""One bucket arithmetic (recordings.poses.BucketGrid) behind the three grids.

trainer.actions.ActionGrid, daemon.schedule.PoseSpace and recordings.poses.PoseGrid must
put every tick in the same bucket. The expected values are computed independently here:
by angle, in exact rational arithmetic (fractions), from the rig's angle convention.
"""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from daemon.schedule import PoseSpace
from recordings.poses import BucketGrid, PoseGrid
from recordings.rig import AxisConvention, RigGeometry
from trainer.actions import ActionGrid

YAW_TICKS = [*range(-1, 4097), -4097, 8191, 8192]
PITCH_TICKS = [*range(1000, 3100), -1, 0, 4095, 4096]


def _exact_yaw(rig: RigGeometry, n_yaw: int, t: int) -> int:
    a = rig.yaw
    turn = Fraction(a.ticks_per_rev)
    rel = (Fraction(t - a.zero_ticks) - Fraction(a.min_ticks - a.zero_ticks)) % turn
    return min(int(rel / turn * n_yaw), n_yaw - 1)


def _exact_pitch(rig: RigGeometry, n_pitch: int, t: int) -> int | None:
    a = rig.pitch
    if not a.min_ticks <= t <= a.max_ticks:
        return None
    return min(int(Fraction(t - a.min_ticks, a.max_ticks - a.min_ticks) * n_pitch), n_pitch - 1)


def test_default_grids_agree_exhaustively() -> None:
    rig, trainer, daemon, rec = RigGeometry(), ActionGrid(), PoseSpace(), PoseGrid()
    for t in YAW_TICKS:
        expected = _exact_yaw(rig, 20, t)
        assert trainer.yaw_bucket(t) == daemon.yaw_bucket(t) == rec.yaw_bucket(t) == expected, t
    for p in PITCH_TICKS:
        expected_p = _exact_pitch(rig, 10, p)
        assert trainer.pitch_bucket(p) == daemon.pitch_bucket(p) == rec.pitch_bucket(p) \
            == expected_p, p
    for t in YAW_TICKS[::13]:
        for p in PITCH_TICKS[::11]:
            b = trainer.bucket_of(t, p)
            assert b == daemon.bucket_of(t, p)
            pj = _exact_pitch(rig, 10, p)
            assert b == (None if pj is None else 10 * _exact_yaw(rig, 20, t) + pj)
    assert trainer.yaw_bucket(0) == trainer.yaw_bucket(4096) == 0
    assert trainer.yaw_bucket(-1) == daemon.yaw_bucket(-1) == 19
    assert trainer.pitch_bucket(1023) is daemon.pitch_bucket(3073) is None


@pytest.mark.parametrize(("n_yaw", "n_pitch", "yaw_min", "pitch_lo", "pitch_hi"), [
    (4, 2, 1, 1024, 3072), (16, 16, 0, 1024, 3072), (8, 15, 100, 1000, 3000),
    (3, 7, 2048, 0, 4095), (12, 20, 7, 1500, 2600),
])
def test_other_grids_agree_on_bucket_edges(n_yaw: int, n_pitch: int, yaw_min: int,
                                           pitch_lo: int, pitch_hi: int) -> None:
    """Non-default grids, including ticks exactly on a bucket edge (float angles misround
    some of these; the shared arithmetic is exact on integer ticks)."""
    rig = RigGeometry(
        yaw=AxisConvention("yaw", 2, "y", -1, min_ticks=yaw_min, max_ticks=4095),
        pitch=AxisConvention("pitch", 1, "x", +1, min_ticks=pitch_lo, max_ticks=pitch_hi),
    )
    trainer, daemon = ActionGrid(n_yaw, n_pitch, rig), PoseSpace.from_rig(rig, n_yaw, n_pitch)
    rec = PoseGrid(rig, n_yaw, n_pitch)
    for t in range(-1, 4097):
        assert trainer.yaw_bucket(t) == daemon.yaw_bucket(t) == rec.yaw_bucket(t) \
            == _exact_yaw(rig, n_yaw, t), t
    for p in range(pitch_lo - 2, pitch_hi + 3):
        assert trainer.pitch_bucket(p) == daemon.pitch_bucket(p) == rec.pitch_bucket(p) \
            == _exact_pitch(rig, n_pitch, p), p


def test_numpy_and_fractional_ticks() -> None:
    g = BucketGrid.from_rig(RigGeometry(), 20, 10)
    assert g.yaw_bucket(np.int64(1024)) == g.yaw_bucket(1024) == 5
    assert g.pitch_bucket(np.int32(2048)) == g.pitch_bucket(2048) == 5
    assert g.yaw_bucket(204.79) == 0 and g.yaw_bucket(204.81) == 1
    assert g.pitch_bucket(1023.5) is None and g.pitch_bucket(3072.0) == 9
    with pytest.raises(ValueError):
        g.pitch_bucket(float("nan"))
    with pytest.raises(ValueError):
        g.yaw_bucket(float("nan"))
