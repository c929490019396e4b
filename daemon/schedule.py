"""The pose schedule: which (yaw, pitch) goal the capture loop visits at each index.

A schedule is a pure function of ``(seed, index)``: no generator state is carried from
one pose to the next, so a resumed session visits exactly the poses an uninterrupted
run would have visited, whatever index it restarts at.

The random draws come from a counter-based generator: ``blake2b(seed, stream, index,
draw)`` gives 128 uniform bits per draw, reduced to an integer range by a modulo whose
bias is below 2**-100. This is independent of numpy's bit-generator and sampling
algorithms, so the schedule stays the same across library versions.

Two schedules:

* ``uniform``: yaw uniform over its motor range (0..4095), pitch uniform over its
  configured limits (1024..3072 by default), like the original release.
* ``stratified``: indices come in blocks of ``n_yaw * n_pitch`` (20 x 10 = 200); within
  a block every bucket is visited exactly once, in a seeded random order, at a pose
  drawn uniformly inside that bucket. After the first 200 captures every bucket has one,
  and the marginal distribution is still uniform over the ranges (up to the integer
  bucket edges).

Buckets are defined by angle, as the trainer's action grid does: yaw buckets split the
full turn into ``n_yaw`` equal arcs starting at the yaw minimum, pitch buckets split the
pitch limits into ``n_pitch`` equal intervals.
"""

from __future__ import annotations

import enum
import hashlib
import struct
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from functools import lru_cache

from daemon.errors import ConfigError
from recordings.poses import BucketGrid
from recordings.rig import RigGeometry

GENERATOR_NAME = "blake2b-counter-v1"

#: Largest planned pose count. A schedule is lazy (a pose is computed from its index), but a
#: session keeps a set of its completed indices and the recording numbers captures with
#: uint32 indices; a million poses is already 11 days of the rig at its fastest (~1 s per
#: pose) and 200x the paper's 5000. A larger count is an input error, not a plan.
MAX_POSES = 1_000_000
#: Seeds are 64-bit (the generator's key holds 8 bytes); a larger one would silently alias
#: a smaller seed's poses.
MAX_SEED = 2**64 - 1


def check_pose_count(poses: object, what: str = "--poses") -> int:
    """``poses`` as a planned pose count in 1..MAX_POSES, else a ConfigError naming ``what``
    and the value (the CLI turns it into exit 2)."""
    if isinstance(poses, bool) or not isinstance(poses, int):
        raise ConfigError(f"{what} must be an integer number of poses, got {poses!r}")
    if not 1 <= poses <= MAX_POSES:
        raise ConfigError(f"{what} = {poses} is outside 1..{MAX_POSES:,}: a schedule of more "
                          f"than {MAX_POSES:,} poses is not supported (at ~1 s per pose that is "
                          "already 11 days of capture)")
    return poses


def remaining_indices(planned: int, done: Collection[int]) -> Iterator[int]:
    """The indices ``0..planned-1`` not in ``done``, in order, lazily (no list of every
    index is built, whatever ``planned`` is; ``planned`` is checked by check_pose_count)."""
    check_pose_count(planned)
    return (i for i in range(planned) if i not in done)

# Independent streams of the counter-based generator.
_STREAM_YAW = 1
_STREAM_PITCH = 2
_STREAM_PERMUTATION = 3


class ScheduleKind(enum.Enum):
    UNIFORM = "uniform"
    STRATIFIED = "stratified"


@dataclass(frozen=True)
class Pose:
    """A goal pose of the manipulator, in encoder ticks."""

    yaw_ticks: int
    pitch_ticks: int


@dataclass(frozen=True)
class PoseSpace:
    """The reachable goal ranges (inclusive) and the bucket grid over them."""

    yaw_min_ticks: int = 0
    yaw_max_ticks: int = 4095
    pitch_min_ticks: int = 1024
    pitch_max_ticks: int = 3072
    ticks_per_rev: int = 4096
    n_yaw: int = 20
    n_pitch: int = 10

    def __post_init__(self) -> None:
        if not 0 <= self.yaw_min_ticks <= self.yaw_max_ticks:
            raise ConfigError(
                f"yaw range {self.yaw_min_ticks}..{self.yaw_max_ticks} is empty or negative"
            )
        if not 0 <= self.pitch_min_ticks < self.pitch_max_ticks:
            raise ConfigError(
                f"pitch range {self.pitch_min_ticks}..{self.pitch_max_ticks} is empty or negative"
            )
        if self.n_yaw < 1 or self.n_pitch < 1:
            raise ConfigError(f"bucket counts must be >= 1, got {self.n_yaw} x {self.n_pitch}")
        if self.ticks_per_rev < 1:
            raise ConfigError(f"ticks_per_rev must be >= 1, got {self.ticks_per_rev}")

    @classmethod
    def from_rig(cls, rig: RigGeometry, n_yaw: int = 20, n_pitch: int = 10) -> PoseSpace:
        """The motor ranges recorded in the rig geometry (the configured limits)."""
        return cls(
            yaw_min_ticks=rig.yaw.min_ticks,
            yaw_max_ticks=rig.yaw.max_ticks,
            pitch_min_ticks=rig.pitch.min_ticks,
            pitch_max_ticks=rig.pitch.max_ticks,
            ticks_per_rev=rig.yaw.ticks_per_rev,
            n_yaw=n_yaw,
            n_pitch=n_pitch,
        )

    @property
    def n_buckets(self) -> int:
        return self.n_yaw * self.n_pitch

    # --------------------------------------------------------------- bucketing
    def buckets(self) -> BucketGrid:
        """The shared bucket arithmetic (recordings.poses.BucketGrid) over these ranges."""
        return BucketGrid(self.yaw_min_ticks, self.ticks_per_rev, self.pitch_min_ticks,
                          self.pitch_max_ticks, self.n_yaw, self.n_pitch)

    def yaw_bucket(self, yaw_ticks: int) -> int:
        """Yaw bucket by angle: equal arcs of the full turn, starting at the yaw minimum."""
        return self.buckets().yaw_bucket(yaw_ticks)

    def pitch_bucket(self, pitch_ticks: int) -> int | None:
        """Pitch bucket: equal intervals of the limits; None outside the limits."""
        return self.buckets().pitch_bucket(pitch_ticks)

    def bucket_of(self, yaw_ticks: int, pitch_ticks: int) -> int | None:
        """Yaw-major bucket index ``n_pitch * yaw_bucket + pitch_bucket`` (None: off limits)."""
        return self.buckets().bucket_of(yaw_ticks, pitch_ticks)

    def yaw_bucket_ticks(self, yi: int) -> tuple[int, int]:
        """Inclusive goal-tick range of yaw bucket ``yi`` inside the yaw motor range.

        Ticks are relative to the yaw minimum and wrap around the turn; a bucket whose
        arc lies partly beyond the motor range (when the range is not a full turn) is
        clipped to it. Returns (lo, hi) with lo <= hi, or raises when the bucket holds
        no reachable tick.
        """
        lo_rel = -(-yi * self.ticks_per_rev // self.n_yaw)  # ceil
        hi_rel = -(-(yi + 1) * self.ticks_per_rev // self.n_yaw) - 1
        span = self.yaw_max_ticks - self.yaw_min_ticks
        hi_rel = min(hi_rel, span)
        if lo_rel > hi_rel:
            raise ConfigError(f"yaw bucket {yi} holds no tick of the range "
                              f"{self.yaw_min_ticks}..{self.yaw_max_ticks}")
        return self.yaw_min_ticks + lo_rel, self.yaw_min_ticks + hi_rel

    def pitch_bucket_ticks(self, pj: int) -> tuple[int, int]:
        """Inclusive goal-tick range of pitch bucket ``pj``."""
        span = self.pitch_max_ticks - self.pitch_min_ticks
        lo = -(-pj * span // self.n_pitch)
        hi = self.pitch_max_ticks - self.pitch_min_ticks if pj == self.n_pitch - 1 else (
            -(-(pj + 1) * span // self.n_pitch) - 1
        )
        if lo > hi:
            raise ConfigError(f"pitch bucket {pj} holds no tick of the range "
                              f"{self.pitch_min_ticks}..{self.pitch_max_ticks}")
        return self.pitch_min_ticks + lo, self.pitch_min_ticks + hi


def _draw(seed: int, stream: int, index: int, k: int, n: int) -> int:
    """Uniform integer in [0, n) from the counter-based generator (pure)."""
    key = struct.pack("<QQQQ", seed & 0xFFFFFFFFFFFFFFFF, stream, index, k)
    value = int.from_bytes(hashlib.blake2b(key, digest_size=16).digest(), "little")
    return value % n


@dataclass(frozen=True)
class PoseSchedule:
    """Goal pose at each index, a pure function of ``(seed, index)``."""

    seed: int
    kind: ScheduleKind = ScheduleKind.UNIFORM
    space: PoseSpace = PoseSpace()

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ConfigError(f"seed must be an integer, got {self.seed!r}")
        if not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"seed = {self.seed} is outside 0..2**64-1 (a larger seed would "
                              "repeat a smaller seed's poses)")

    @property
    def name(self) -> str:
        return self.kind.value

    def pose(self, index: int) -> Pose:
        if index < 0:
            raise ValueError(f"pose index must be >= 0, got {index}")
        if self.kind is ScheduleKind.UNIFORM:
            return uniform_pose(self.seed, index, self.space)
        return stratified_pose(self.seed, index, self.space)

    def iter_poses(self, start: int, stop: int) -> Iterator[Pose]:
        """Poses ``start..stop-1``, computed one at a time (nothing is materialised)."""
        if start < 0 or stop < start:
            raise ValueError(f"pose range {start}..{stop} is empty or negative")
        return (self.pose(i) for i in range(start, stop))

    def poses(self, start: int, stop: int) -> list[Pose]:
        """Poses ``start..stop-1`` as a list (at most MAX_POSES of them: use
        :meth:`iter_poses` to walk a range lazily)."""
        if stop - start > MAX_POSES:
            raise ConfigError(f"{stop - start} poses requested as a list; at most "
                              f"{MAX_POSES:,} (use iter_poses)")
        return list(self.iter_poses(start, stop))

    def bucket(self, index: int) -> int | None:
        p = self.pose(index)
        return self.space.bucket_of(p.yaw_ticks, p.pitch_ticks)


def uniform_pose(seed: int, index: int, space: PoseSpace) -> Pose:
    """Yaw and pitch independently uniform over their inclusive tick ranges."""
    yaw = space.yaw_min_ticks + _draw(
        seed, _STREAM_YAW, index, 0, space.yaw_max_ticks - space.yaw_min_ticks + 1
    )
    pitch = space.pitch_min_ticks + _draw(
        seed, _STREAM_PITCH, index, 0, space.pitch_max_ticks - space.pitch_min_ticks + 1
    )
    return Pose(yaw, pitch)


@lru_cache(maxsize=8)
def _block_permutation(seed: int, block: int, n: int) -> tuple[int, ...]:
    """Seeded Fisher-Yates permutation of range(n) for one block (pure, cached)."""
    perm = list(range(n))
    for i in range(n - 1, 0, -1):
        j = _draw(seed, _STREAM_PERMUTATION, block, i, i + 1)
        perm[i], perm[j] = perm[j], perm[i]
    return tuple(perm)


def stratified_pose(seed: int, index: int, space: PoseSpace) -> Pose:
    """Each block of ``n_buckets`` indices visits every bucket once, in seeded order."""
    block, slot = divmod(index, space.n_buckets)
    bucket = _block_permutation(seed, block, space.n_buckets)[slot]
    yi, pj = divmod(bucket, space.n_pitch)
    ylo, yhi = space.yaw_bucket_ticks(yi)
    plo, phi = space.pitch_bucket_ticks(pj)
    yaw = ylo + _draw(seed, _STREAM_YAW, index, 0, yhi - ylo + 1)
    pitch = plo + _draw(seed, _STREAM_PITCH, index, 0, phi - plo + 1)
    return Pose(yaw, pitch)

