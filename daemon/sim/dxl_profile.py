"""Motion profiles of the emulated X-series position controller.

A profile is a list of constant-acceleration segments in simulated time. Velocity-based
profiles (Drive Mode bit 2 clear) start from the present position and velocity and reach
the goal with |v| <= v_max and |a| <= a_max: trapezoidal, triangular when the peak stays
below v_max, rectangular without acceleration limit (velocity steps), with a stop-and-
reverse first when the present velocity points away from the goal or cannot stop in time.
Time-based profiles (bit 2 set) go from rest to rest in a given total and acceleration time.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class ProfileKind(enum.IntEnum):
    """Bits 4-5 of Moving Status."""

    STEP = 0
    RECTANGULAR = 1
    TRIANGULAR = 2
    TRAPEZOIDAL = 3


@dataclass(frozen=True)
class Segment:
    """Constant acceleration ``a`` from (``t0``, ``x0``, ``v0``) for ``duration`` seconds."""

    t0: float
    x0: float
    v0: float
    a: float
    duration: float

    @property
    def t_end(self) -> float:
        return self.t0 + self.duration

    def state(self, t: float) -> tuple[float, float]:
        dt = min(max(t - self.t0, 0.0), self.duration)
        return self.x0 + self.v0 * dt + 0.5 * self.a * dt * dt, self.v0 + self.a * dt


@dataclass(frozen=True)
class Profile:
    """A planned move: segments, then rest at ``x_end``."""

    t_start: float
    x_start: float
    x_end: float
    segments: tuple[Segment, ...]
    kind: ProfileKind

    @property
    def t_end(self) -> float:
        return self.segments[-1].t_end if self.segments else self.t_start

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start

    def ongoing(self, t: float) -> bool:
        return t < self.t_end

    def state(self, t: float) -> tuple[float, float]:
        """(position, velocity) at time ``t``."""
        if not self.segments or t <= self.t_start:
            if self.segments:
                return self.segments[0].x0, self.segments[0].v0
            return self.x_end, 0.0
        if t >= self.t_end:
            return self.x_end, 0.0
        for seg in self.segments:
            if t < seg.t_end:
                return seg.state(t)
        return self.x_end, 0.0  # pragma: no cover - guarded by t_end

    def time_at_fraction(self, fraction: float) -> float:
        """Time at which ``fraction`` (0..1) of the profile's duration has elapsed."""
        return self.t_start + min(max(fraction, 0.0), 1.0) * self.duration


def _append(
    segs: list[Segment], t: float, x: float, v: float, *, a: float, d: float
) -> tuple[float, float, float]:
    """Append a segment (acceleration ``a``, duration ``d``); the state at its end."""
    if d <= 0:
        return t, x, v
    seg = Segment(t, x, v, a, d)
    segs.append(seg)
    x1, v1 = seg.state(seg.t_end)
    return seg.t_end, x1, v1


def plan_velocity_profile(
    t0: float, x0: float, v0: float, x1: float, *, v_max: float, a_max: float
) -> Profile:
    """Time-optimal move from (x0, v0) to rest at x1 with |v| <= v_max, |a| <= a_max.

    ``a_max = math.inf`` gives a rectangular profile (velocity steps). ``v_max`` must be
    finite and positive (the caller substitutes Velocity Limit for "0 = unlimited").
    """
    if v_max <= 0 or not math.isfinite(v_max):
        raise ValueError(f"v_max must be finite and > 0, got {v_max}")
    segs: list[Segment] = []
    t, x, v = t0, x0, v0
    if math.isinf(a_max):
        d = x1 - x
        if d != 0:
            t, x, v = _append(segs, t, x, math.copysign(v_max, d), a=0.0, d=abs(d) / v_max)
        return Profile(t0, x0, x1, tuple(segs), ProfileKind.RECTANGULAR)
    a = a_max
    d = x1 - x
    # Stop first when moving away from the goal or unable to stop before it.
    if v != 0:
        stop_dist = v * abs(v) / (2 * a)
        if d == 0 or math.copysign(1.0, v) != math.copysign(1.0, d) or abs(stop_dist) > abs(d):
            t, x, v = _append(segs, t, x, v, a=-math.copysign(a, v), d=abs(v) / a)
            v = 0.0
            d = x1 - x
    if d == 0:
        return Profile(t0, x0, x1, tuple(segs), ProfileKind.TRIANGULAR)
    direction = math.copysign(1.0, d)
    dist = abs(d)
    u0 = abs(v)  # speed towards the goal
    kind = ProfileKind.TRAPEZOIDAL
    if u0 > v_max:
        t, x, _ = _append(segs, t, x, direction * u0, a=-direction * a, d=(u0 - v_max) / a)
        dist = abs(x1 - x)
        u0 = v_max
        peak = v_max
    else:
        peak = min(v_max, math.sqrt(a * dist + u0 * u0 / 2.0))
        if peak < v_max:
            kind = ProfileKind.TRIANGULAR
        t, x, _ = _append(segs, t, x, direction * u0, a=direction * a, d=(peak - u0) / a)
    cruise = abs(x1 - x) - peak * peak / (2 * a)
    if cruise > 0:
        t, x, _ = _append(segs, t, x, direction * peak, a=0.0, d=cruise / peak)
    _append(segs, t, x, direction * peak, a=-direction * a, d=peak / a)
    return Profile(t0, x0, x1, tuple(segs), kind)


def plan_time_profile(
    t0: float, x0: float, x1: float, *, t_acc: float, t_total: float
) -> Profile:
    """Rest-to-rest move in ``t_total`` seconds with ``t_acc`` of acceleration (capped at
    half of ``t_total``, as the X-series does)."""
    if t_total <= 0:
        raise ValueError(f"t_total must be > 0, got {t_total}")
    t_acc = min(max(t_acc, 0.0), t_total / 2.0)
    d = x1 - x0
    segs: list[Segment] = []
    if d == 0:
        return Profile(t0, x0, x1, (), ProfileKind.TRAPEZOIDAL)
    if t_acc == 0:
        _append(segs, t0, x0, d / t_total, a=0.0, d=t_total)
        return Profile(t0, x0, x1, tuple(segs), ProfileKind.RECTANGULAR)
    peak = d / (t_total - t_acc)
    a = peak / t_acc
    t, x, _ = _append(segs, t0, x0, 0.0, a=a, d=t_acc)
    t, x, _ = _append(segs, t, x, peak, a=0.0, d=t_total - 2 * t_acc)
    _append(segs, t, x, peak, a=-a, d=t_acc)
    kind = ProfileKind.TRIANGULAR if t_acc * 2 >= t_total else ProfileKind.TRAPEZOIDAL
    return Profile(t0, x0, x1, tuple(segs), kind)
