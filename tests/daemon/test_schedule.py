"""The pose schedule: purity, ranges, uniformity, stratification, bucket agreement."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from daemon.errors import ConfigError
from daemon.schedule import (
    Pose,
    PoseSchedule,
    PoseSpace,
    ScheduleKind,
    stratified_pose,
    uniform_pose,
)
from recordings.rig import AxisConvention, RigGeometry
from trainer.actions import ActionGrid

SPACE = PoseSpace()


def test_pose_is_pure_function_of_seed_and_index() -> None:
    for kind in ScheduleKind:
        a = PoseSchedule(7, kind)
        forward = a.poses(0, 300)
        backward = [PoseSchedule(7, kind).pose(i) for i in reversed(range(300))][::-1]
        assert forward == backward
        # resuming at any index gives the same tail
        assert PoseSchedule(7, kind).poses(123, 300) == forward[123:]


def test_pinned_values_guard_against_accidental_changes() -> None:
    # The schedule must not change across versions (resume relies on it): pinned values.
    assert [uniform_pose(0, i, SPACE) for i in range(3)] == PINNED_UNIFORM_SEED0
    assert [stratified_pose(0, i, SPACE) for i in range(3)] == PINNED_STRATIFIED_SEED0


PINNED_UNIFORM_SEED0 = [Pose(3101, 1399), Pose(1178, 2643), Pose(2507, 1813)]
PINNED_STRATIFIED_SEED0 = [Pose(1695, 1658), Pose(3926, 1459), Pose(1915, 2312)]


def test_seeds_give_different_schedules() -> None:
    assert PoseSchedule(1).poses(0, 50) != PoseSchedule(2).poses(0, 50)
    assert (PoseSchedule(1, ScheduleKind.STRATIFIED).poses(0, 50)
            != PoseSchedule(2, ScheduleKind.STRATIFIED).poses(0, 50))


@pytest.mark.parametrize("kind", list(ScheduleKind))
def test_poses_stay_inside_the_configured_limits(kind: ScheduleKind) -> None:
    rig = RigGeometry(pitch=AxisConvention("pitch", 1, "x", +1, min_ticks=1500, max_ticks=2600))
    space = PoseSpace.from_rig(rig)
    poses = PoseSchedule(3, kind, space).poses(0, 4000)
    yaw = np.array([p.yaw_ticks for p in poses])
    pitch = np.array([p.pitch_ticks for p in poses])
    assert yaw.min() >= 0 and yaw.max() <= 4095
    assert pitch.min() >= 1500 and pitch.max() <= 2600
    # the whole range is used, not a sub-range
    assert yaw.min() < 50 and yaw.max() > 4045
    assert pitch.min() < 1520 and pitch.max() > 2580


def test_uniform_reaches_both_inclusive_endpoints() -> None:
    space = PoseSpace(yaw_min_ticks=0, yaw_max_ticks=3, pitch_min_ticks=10, pitch_max_ticks=12,
                      ticks_per_rev=4, n_yaw=2, n_pitch=1)
    poses = {uniform_pose(5, i, space) for i in range(400)}
    assert {p.yaw_ticks for p in poses} == {0, 1, 2, 3}
    assert {p.pitch_ticks for p in poses} == {10, 11, 12}


@pytest.mark.parametrize("kind", list(ScheduleKind))
def test_marginals_are_uniform(kind: ScheduleKind) -> None:
    poses = PoseSchedule(11, kind).poses(0, 8000)
    yaw = np.array([p.yaw_ticks for p in poses])
    pitch = np.array([p.pitch_ticks for p in poses])
    # Kolmogorov-Smirnov against the continuous uniform over the tick range
    assert stats.kstest((yaw + 0.5) / 4096, "uniform").pvalue > 1e-3
    assert stats.kstest((pitch - 1024 + 0.5) / 2049, "uniform").pvalue > 1e-3


def test_uniform_bucket_counts_pass_chi_square() -> None:
    sched = PoseSchedule(4)
    buckets = [sched.bucket(i) for i in range(20000)]
    assert None not in buckets
    counts = np.bincount([b for b in buckets if b is not None], minlength=200)
    # expected count per bucket is proportional to its tick count
    space = SPACE
    widths = np.array([
        (space.yaw_bucket_ticks(b // 10)[1] - space.yaw_bucket_ticks(b // 10)[0] + 1)
        * (space.pitch_bucket_ticks(b % 10)[1] - space.pitch_bucket_ticks(b % 10)[0] + 1)
        for b in range(200)
    ], dtype=float)
    expected = widths / widths.sum() * counts.sum()
    assert stats.chisquare(counts, expected).pvalue > 1e-3


def test_stratified_covers_every_bucket_once_per_block() -> None:
    sched = PoseSchedule(9, ScheduleKind.STRATIFIED)
    for block in range(3):
        buckets = [sched.bucket(i) for i in range(200 * block, 200 * (block + 1))]
        assert sorted(buckets) == list(range(200))  # type: ignore[type-var]
    # the order differs between blocks and is not the identity
    b0 = [sched.bucket(i) for i in range(200)]
    b1 = [sched.bucket(i) for i in range(200, 400)]
    assert b0 != b1 and b0 != list(range(200))


def test_uniform_leaves_buckets_empty_early_where_stratified_does_not() -> None:
    uniform = {PoseSchedule(9).bucket(i) for i in range(200)}
    assert len(uniform) < 200  # ~126 expected: the reason for the stratified mode
    strat = {PoseSchedule(9, ScheduleKind.STRATIFIED).bucket(i) for i in range(200)}
    assert len(strat) == 200


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 4095), st.integers(1024, 3072))
def test_buckets_agree_with_the_trainer_action_grid(yaw: int, pitch: int) -> None:
    grid = ActionGrid()
    assert SPACE.bucket_of(yaw, pitch) == grid.bucket_of(yaw, pitch)


def test_bucket_tick_ranges_partition_the_motor_ranges() -> None:
    yaw_ticks = [t for yi in range(20) for t in range(SPACE.yaw_bucket_ticks(yi)[0],
                                                        SPACE.yaw_bucket_ticks(yi)[1] + 1)]
    assert yaw_ticks == list(range(4096))
    assert all(SPACE.yaw_bucket(t) == yi for yi in range(20)
               for t in range(SPACE.yaw_bucket_ticks(yi)[0], SPACE.yaw_bucket_ticks(yi)[1] + 1))
    pitch_ticks = [t for pj in range(10) for t in range(SPACE.pitch_bucket_ticks(pj)[0],
                                                         SPACE.pitch_bucket_ticks(pj)[1] + 1)]
    assert pitch_ticks == list(range(1024, 3073))
    assert SPACE.pitch_bucket(1023) is None and SPACE.pitch_bucket(3073) is None


def test_invalid_inputs_are_rejected_with_the_value() -> None:
    with pytest.raises(ConfigError, match="-1"):
        PoseSchedule(-1)
    with pytest.raises(ConfigError, match=r"3000\.\.2000"):
        PoseSpace(pitch_min_ticks=3000, pitch_max_ticks=2000)
    with pytest.raises(ValueError, match="-3"):
        PoseSchedule(0).pose(-3)
    assert isinstance(PoseSchedule(0).pose(0), Pose)


# ------------------------------------------------------------------ huge counts (issue 19.6)
def test_a_huge_pose_count_is_refused_with_a_message_naming_the_option() -> None:
    from daemon.schedule import MAX_POSES, check_pose_count

    assert check_pose_count(5000) == 5000 and check_pose_count(MAX_POSES) == MAX_POSES
    for bad in (1_000_000_000, MAX_POSES + 1, 0, -3):
        with pytest.raises(ConfigError, match=rf"--poses = {bad} is outside 1\.\.1,000,000"):
            check_pose_count(bad)
    with pytest.raises(ConfigError, match="integer"):
        check_pose_count(2.5)
    with pytest.raises(ConfigError, match="integer"):
        check_pose_count(True)


def test_remaining_indices_and_iter_poses_are_lazy() -> None:
    import tracemalloc

    from daemon.schedule import MAX_POSES, remaining_indices

    tracemalloc.start()
    todo = remaining_indices(MAX_POSES, {0, 1, 5})
    first = [next(todo) for _ in range(4)]
    poses = PoseSchedule(3).iter_poses(0, 10**12)  # a range no list could hold
    head = [next(poses) for _ in range(3)]
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert first == [2, 3, 4, 6]
    assert head == PoseSchedule(3).poses(0, 3)
    assert peak < 1_000_000  # bytes: nothing proportional to the count was built
    with pytest.raises(ConfigError, match="--poses"):
        remaining_indices(10**9, set())
    with pytest.raises(ConfigError, match="iter_poses"):
        PoseSchedule(3).poses(0, 10**9)


def test_seeds_beyond_64_bits_are_refused_not_aliased() -> None:
    assert PoseSchedule(2**64 - 1).pose(0) != PoseSchedule(0).pose(0)
    for bad in (2**64, 2**64 + 5, -1):
        with pytest.raises(ConfigError, match="seed"):
            PoseSchedule(bad)
