"""The yaw x pitch bucket grid of sampled poses, computed from the rig's limits.

Buckets are by angle: yaw covers the full turn starting at the angle of
``rig.yaw.min_ticks`` (so ticks 0 and 4096, the same angle, share a bucket), pitch
covers ``rig.pitch.min_ticks .. max_ticks``; index = ``n_pitch * yaw_bucket +
pitch_bucket`` (yaw-major). :class:`BucketGrid` is the one implementation of this
arithmetic: the trainer's action grid (``trainer.actions.ActionGrid``), the daemon's
pose space (``daemon.schedule.PoseSpace``) and :class:`PoseGrid` all delegate to it.

The angle is a linear function of the ticks (``rig.AxisConvention.angle_rad``), so the
buckets are computed from tick offsets: exactly, in integers, for integer ticks (a pose
on a bucket edge falls in the upper bucket, with no float rounding), and in floats for
fractional ticks.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from recordings.rig import RigGeometry

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class BucketCounts:
    counts: NDArray[np.int64]  # (n_yaw, n_pitch)
    out_of_range: int  # poses whose pitch lies outside the limits

    @property
    def empty_buckets(self) -> int:
        return int((self.counts == 0).sum())


@dataclass(frozen=True, slots=True)
class BucketGrid:
    """``n_yaw`` x ``n_pitch`` buckets over tick ranges; no validation (callers do it).

    Yaw: ``n_yaw`` equal arcs of the full turn (``ticks_per_rev``) starting at
    ``yaw_min_ticks``, wrapping around. Pitch: ``n_pitch`` equal intervals of
    ``pitch_min_ticks .. pitch_max_ticks`` (inclusive), None outside them.
    """

    yaw_min_ticks: int
    ticks_per_rev: int
    pitch_min_ticks: int
    pitch_max_ticks: int
    n_yaw: int
    n_pitch: int

    @classmethod
    def from_rig(cls, rig: RigGeometry, n_yaw: int, n_pitch: int) -> BucketGrid:
        return cls(rig.yaw.min_ticks, rig.yaw.ticks_per_rev, rig.pitch.min_ticks,
                   rig.pitch.max_ticks, n_yaw, n_pitch)

    def yaw_bucket(self, yaw_ticks: float) -> int:
        """Yaw bucket by angle (wraps around the full turn)."""
        rel = (yaw_ticks - self.yaw_min_ticks) % self.ticks_per_rev
        if isinstance(rel, (int, np.integer)):
            b = int(rel) * self.n_yaw // self.ticks_per_rev
        else:
            b = int(rel * self.n_yaw / self.ticks_per_rev)
        return min(b, self.n_yaw - 1)

    def pitch_bucket(self, pitch_ticks: float) -> int | None:
        """Pitch bucket within the limits; None outside them."""
        if pitch_ticks < self.pitch_min_ticks or pitch_ticks > self.pitch_max_ticks:
            return None  # (NaN is not out of range: int(NaN) below raises ValueError)
        rel = pitch_ticks - self.pitch_min_ticks
        span = self.pitch_max_ticks - self.pitch_min_ticks
        if isinstance(rel, (int, np.integer)):
            b = int(rel) * self.n_pitch // span
        else:
            b = int(rel * self.n_pitch / span)
        return min(b, self.n_pitch - 1)

    def index(self, yaw_bucket: int, pitch_bucket: int) -> int:
        """Yaw-major bucket index."""
        return self.n_pitch * yaw_bucket + pitch_bucket

    def bucket_of(self, yaw_ticks: float, pitch_ticks: float) -> int | None:
        """Bucket index of a pose, or None when the pitch is outside its limits."""
        pj = self.pitch_bucket(pitch_ticks)
        if pj is None:
            return None
        return self.index(self.yaw_bucket(yaw_ticks), pj)


@dataclass(frozen=True)
class PoseGrid:
    rig: RigGeometry = field(default_factory=RigGeometry)
    n_yaw: int = 20
    n_pitch: int = 10

    def yaw_start_rad(self) -> float:
        return self.rig.yaw.angle_rad(self.rig.yaw.min_ticks)

    def pitch_limits_rad(self) -> tuple[float, float]:
        p = self.rig.pitch
        return p.angle_rad(p.min_ticks), p.angle_rad(p.max_ticks)

    def yaw_edges_rad(self) -> NDArray[np.float64]:
        return self.yaw_start_rad() + np.arange(self.n_yaw + 1) * TWO_PI / self.n_yaw

    def pitch_edges_rad(self) -> NDArray[np.float64]:
        lo, hi = self.pitch_limits_rad()
        return np.linspace(lo, hi, self.n_pitch + 1)

    def yaw_rad_unwrapped(self, yaw_ticks: float) -> float:
        """Yaw angle mapped into [yaw_start, yaw_start + 2 pi)."""
        start = self.yaw_start_rad()
        return start + (self.rig.yaw.angle_rad(yaw_ticks) - start) % TWO_PI

    def buckets(self) -> BucketGrid:
        """The bucket arithmetic of this grid."""
        return BucketGrid.from_rig(self.rig, self.n_yaw, self.n_pitch)

    def yaw_bucket(self, yaw_ticks: float) -> int:
        return self.buckets().yaw_bucket(yaw_ticks)

    def pitch_bucket(self, pitch_ticks: float) -> int | None:
        return self.buckets().pitch_bucket(pitch_ticks)

    def count(self, poses: Iterable[tuple[int, int]]) -> BucketCounts:
        """Per-bucket counts of (yaw_ticks, pitch_ticks) poses."""
        grid = self.buckets()
        counts = np.zeros((self.n_yaw, self.n_pitch), dtype=np.int64)
        out = 0
        for yaw, pitch in poses:
            pj = grid.pitch_bucket(pitch)
            if pj is None:
                out += 1
                continue
            counts[grid.yaw_bucket(yaw), pj] += 1
        return BucketCounts(counts, out)
