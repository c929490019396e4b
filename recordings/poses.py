"""The yaw x pitch bucket grid of sampled poses, computed from the rig's limits.

Buckets are by angle: yaw covers the full turn starting at the angle of
``rig.yaw.min_ticks`` (so ticks 0 and 4096, the same angle, share a bucket), pitch
covers ``rig.pitch.min_ticks .. max_ticks``. This is the action grid's definition
(20 x 10 by default); it is recomputed here because recordings never import the trainer.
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

    def yaw_bucket(self, yaw_ticks: float) -> int:
        rel = (self.rig.yaw.angle_rad(yaw_ticks) - self.yaw_start_rad()) % TWO_PI
        return min(int(rel / TWO_PI * self.n_yaw), self.n_yaw - 1)

    def pitch_bucket(self, pitch_ticks: float) -> int | None:
        lo, hi = self.pitch_limits_rad()
        a = self.rig.pitch.angle_rad(pitch_ticks)
        if a < lo or a > hi:
            return None
        return min(int((a - lo) / (hi - lo) * self.n_pitch), self.n_pitch - 1)

    def count(self, poses: Iterable[tuple[int, int]]) -> BucketCounts:
        """Per-bucket counts of (yaw_ticks, pitch_ticks) poses."""
        counts = np.zeros((self.n_yaw, self.n_pitch), dtype=np.int64)
        out = 0
        for yaw, pitch in poses:
            pj = self.pitch_bucket(pitch)
            if pj is None:
                out += 1
                continue
            counts[self.yaw_bucket(yaw), pj] += 1
        return BucketCounts(counts, out)
