"""Motion profiles: invariants, and agreement with a numerical integration of the same plan."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.motors.control_table import load_control_table
from daemon.sim.dxl_profile import (
    Profile,
    ProfileKind,
    plan_time_profile,
    plan_velocity_profile,
)

V_MAX = 390.8  # ticks/s: Profile Velocity 25 on an XL430
A_MAX = 6103.5  # ticks/s^2: Profile Acceleration 25


def check_invariants(p: Profile, x1: float, v_max: float, a_max: float) -> None:
    """End at x1 at rest, continuous position and velocity, |v| and |a| within limits."""
    assert p.state(p.t_end + 1.0) == (x1, 0.0)
    prev = None
    for seg in p.segments:
        assert abs(seg.a) <= a_max * (1 + 1e-9) or math.isinf(a_max)
        if prev is not None:
            x_end, v_end = prev.state(prev.t_end)
            assert seg.t0 == pytest.approx(prev.t_end, abs=1e-12)
            assert seg.x0 == pytest.approx(x_end, abs=1e-6)
            if not math.isinf(a_max):
                assert seg.v0 == pytest.approx(v_end, abs=1e-6)
        prev = seg
    if p.segments:
        x_end, v_end = p.segments[-1].state(p.t_end)
        assert x_end == pytest.approx(x1, abs=1e-6)
        assert v_end == pytest.approx(0.0, abs=1e-6)
    n = 400
    for i in range(n + 1):
        t = p.t_start + p.duration * i / n
        _, v = p.state(t)
        assert abs(v) <= max(v_max, abs(p.segments[0].v0) if p.segments else 0) * (1 + 1e-9)


def integrated_displacement(p: Profile, n: int = 2000) -> tuple[float, float]:
    """Second implementation: trapezoid-rule integral of the sampled velocity over the move.

    Returns (displacement, error bound): the rule is exact on linear pieces, each of the at
    most 4 kinks of v(t) between samples costs at most a_max * h^2.
    """
    h = p.duration / n
    vs = [p.state(p.t_start + i * h)[1] for i in range(n + 1)]
    total = h * (sum(vs) - 0.5 * (vs[0] + vs[-1]))
    a_max = max(abs(s.a) for s in p.segments)
    return total, 4 * a_max * h * h + 1e-6


def test_full_yaw_sweep_takes_the_expected_time() -> None:
    p = plan_velocity_profile(0.0, 0.0, 0.0, 4095.0, v_max=V_MAX, a_max=A_MAX)
    assert p.kind is ProfileKind.TRAPEZOIDAL
    # accelerate + decelerate cover v^2/a, the rest is cruise at v_max
    expected = V_MAX / A_MAX + 4095.0 / V_MAX
    assert p.duration == pytest.approx(expected, rel=1e-9)
    check_invariants(p, 4095.0, V_MAX, A_MAX)


def test_short_move_is_triangular() -> None:
    p = plan_velocity_profile(1.0, 2048.0, 0.0, 2040.0, v_max=V_MAX, a_max=A_MAX)
    assert p.kind is ProfileKind.TRIANGULAR
    assert p.duration == pytest.approx(2 * math.sqrt(8.0 / A_MAX), rel=1e-9)
    check_invariants(p, 2040.0, V_MAX, A_MAX)


def test_units_of_the_control_table() -> None:
    table = load_control_table("XL430-W250")
    # 1 unit of Profile Velocity = 0.229 rev/min; 1 unit of acceleration = 214.577 rev/min^2
    assert table.velocity_ticks_per_s(25) == pytest.approx(25 * 0.229 * 4096 / 60)
    assert table.acceleration_ticks_per_s2(25) == pytest.approx(25 * 214.577 * 4096 / 3600)


def test_rectangular_profile_without_acceleration_limit() -> None:
    p = plan_velocity_profile(0.0, 100.0, 0.0, 500.0, v_max=200.0, a_max=math.inf)
    assert p.kind is ProfileKind.RECTANGULAR
    assert p.duration == pytest.approx(2.0)
    assert p.state(1.0) == pytest.approx((300.0, 200.0))


def test_time_based_profile_hits_its_times() -> None:
    p = plan_time_profile(0.0, 0.0, 1000.0, t_acc=0.2, t_total=1.0)
    assert p.duration == pytest.approx(1.0)
    assert p.state(0.5)[1] == pytest.approx(1000.0 / 0.8)
    check_invariants(p, 1000.0, 1000.0 / 0.8, (1000.0 / 0.8) / 0.2)
    capped = plan_time_profile(0.0, 0.0, 100.0, t_acc=0.9, t_total=1.0)
    assert capped.segments[0].duration == pytest.approx(0.5)


@settings(max_examples=150, deadline=None)
@given(
    x0=st.floats(-5000, 5000),
    v0=st.floats(-2000, 2000),
    x1=st.floats(-5000, 5000),
    v_max=st.floats(10, 1500),
    a_max=st.floats(100, 50000),
)
def test_velocity_profile_invariants_and_integration(
    x0: float, v0: float, x1: float, v_max: float, a_max: float
) -> None:
    p = plan_velocity_profile(0.0, x0, v0, x1, v_max=v_max, a_max=a_max)
    check_invariants(p, x1, v_max, a_max)
    if p.segments and p.duration > 0:
        displacement, tol = integrated_displacement(p)
        assert displacement == pytest.approx(x1 - x0, abs=tol)


@settings(max_examples=60, deadline=None)
@given(x0=st.floats(0, 4095), x1=st.floats(0, 4095), v_max=st.floats(10, 1500))
def test_rest_to_rest_is_no_slower_than_needed(x0: float, x1: float, v_max: float) -> None:
    """Time-optimal: a rest-to-rest move takes max(triangle, trapezoid) lower bound."""
    a = 6000.0
    p = plan_velocity_profile(0.0, x0, 0.0, x1, v_max=v_max, a_max=a)
    d = abs(x1 - x0)
    bound = 2 * math.sqrt(d / a) if d < v_max * v_max / a else d / v_max + v_max / a
    assert p.duration == pytest.approx(bound, rel=1e-9, abs=1e-12)
