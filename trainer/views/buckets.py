"""Bucket representatives: which captures stand for each action of the grid.

The grid itself is :class:`trainer.actions.ActionGrid` (buckets by angle, yaw wraps).
Here each capture is assigned to its bucket and the buckets' members are ranked by
their angular distance to the bucket centre:

``d = hypot(wrap(yaw - yaw_centre), pitch - pitch_centre)`` in radians of the axis
angles, with the yaw difference wrapped into [-pi, pi) so that a capture at tick 4095
is 1 tick (not 4095) from a centre at tick 0.

The representative of a bucket is its nearest capture (the paper's choice: one view per
bucket, 200 per object); ``views_per_bucket = K`` keeps the K nearest. Ties are broken
by input order, so a selection is reproducible. Empty buckets are reported in
:class:`Coverage` and masked (``valid``), never filled with a neighbour's view.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from trainer.actions import ActionGrid
from trainer.errors import ConfigError


def wrap_angle_rad(angle_rad: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def distance_to_centre_rad(
    grid: ActionGrid, action: int, yaw_ticks: float, pitch_ticks: float
) -> float:
    """Angular distance of a pose to the centre of bucket ``action`` (yaw wraps)."""
    yaw_c, pitch_c = grid.centre_angles_rad(action)
    d_yaw = wrap_angle_rad(grid.yaw_axis.angle_rad(yaw_ticks) - yaw_c)
    d_pitch = grid.pitch_axis.angle_rad(pitch_ticks) - pitch_c
    return math.hypot(d_yaw, d_pitch)


@dataclass(frozen=True)
class Coverage:
    """How the captures of one object fill the grid."""

    n_actions: int
    counts: tuple[int, ...]  # captures per action (all of them, not only the kept ones)
    out_of_range: int = 0  # captures whose pitch lies outside the grid's limits

    @property
    def empty_actions(self) -> tuple[int, ...]:
        return tuple(a for a, c in enumerate(self.counts) if c == 0)

    @property
    def n_filled(self) -> int:
        return sum(1 for c in self.counts if c > 0)

    @property
    def fraction(self) -> float:
        """Fraction of actions with at least one capture."""
        return self.n_filled / self.n_actions if self.n_actions else 0.0

    @property
    def valid(self) -> NDArray[np.bool_]:
        """Action mask: True where the bucket has a view."""
        return np.asarray(self.counts, dtype=np.int64) > 0

    def summary(self) -> str:
        empty = self.empty_actions
        shown = ", ".join(str(a) for a in empty[:12]) + (" ..." if len(empty) > 12 else "")
        text = f"{self.n_filled}/{self.n_actions} buckets filled ({100 * self.fraction:.1f}%)"
        if empty:
            text += f"; empty: {shown}"
        if self.out_of_range:
            text += f"; {self.out_of_range} captures outside the pitch limits"
        return text

    def to_dict(self) -> dict[str, Any]:
        return {
            "n_actions": self.n_actions,
            "counts": list(self.counts),
            "out_of_range": self.out_of_range,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Coverage:
        return cls(
            n_actions=int(data["n_actions"]),
            counts=tuple(int(c) for c in data["counts"]),
            out_of_range=int(data.get("out_of_range", 0)),
        )


@dataclass(frozen=True)
class BucketSelection:
    """The kept captures of every bucket, nearest to the centre first."""

    grid: ActionGrid
    views_per_bucket: int
    members: dict[int, tuple[int, ...]]  # action -> positions in the input, nearest first
    distances_rad: dict[int, tuple[float, ...]]  # same layout: distance to the centre
    coverage: Coverage

    def representative(self, action: int) -> int | None:
        """Input position of the bucket's representative, None if the bucket is empty."""
        kept = self.members.get(action, ())
        return kept[0] if kept else None

    @property
    def actions(self) -> tuple[int, ...]:
        """Non-empty actions, ascending."""
        return tuple(sorted(self.members))

    def selected_positions(self) -> list[int]:
        """Every kept input position (representatives and extras), by action then rank."""
        return [p for a in self.actions for p in self.members[a]]


def select_representatives(
    grid: ActionGrid,
    yaw_ticks: Sequence[float] | NDArray[np.floating] | NDArray[np.integer],
    pitch_ticks: Sequence[float] | NDArray[np.floating] | NDArray[np.integer],
    views_per_bucket: int = 1,
) -> BucketSelection:
    """Bucket the poses (read-back ticks) and keep the ``views_per_bucket`` nearest
    to each bucket's centre."""
    if views_per_bucket < 1:
        raise ConfigError(f"views_per_bucket must be >= 1, got {views_per_bucket}")
    if len(yaw_ticks) != len(pitch_ticks):
        raise ConfigError(
            f"yaw and pitch lists differ in length: {len(yaw_ticks)} vs {len(pitch_ticks)}"
        )
    per_bucket: dict[int, list[tuple[float, int]]] = {}
    counts = [0] * grid.n_actions
    out_of_range = 0
    for pos, (y, p) in enumerate(zip(yaw_ticks, pitch_ticks, strict=True)):
        action = grid.bucket_of(float(y), float(p))
        if action is None:
            out_of_range += 1
            continue
        counts[action] += 1
        d = distance_to_centre_rad(grid, action, float(y), float(p))
        per_bucket.setdefault(action, []).append((d, pos))
    members: dict[int, tuple[int, ...]] = {}
    distances: dict[int, tuple[float, ...]] = {}
    for action, entries in per_bucket.items():
        entries.sort()  # by distance, then input position (deterministic ties)
        kept = entries[:views_per_bucket]
        members[action] = tuple(pos for _, pos in kept)
        distances[action] = tuple(d for d, _ in kept)
    return BucketSelection(
        grid=grid,
        views_per_bucket=views_per_bucket,
        members=members,
        distances_rad=distances,
        coverage=Coverage(grid.n_actions, tuple(counts), out_of_range),
    )
