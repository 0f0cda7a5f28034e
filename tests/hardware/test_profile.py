"""The profile generator against the fact sheet's formulas (pure, no emulator)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cadel.hardware import profile as prof
from cadel.hardware.xl430 import MovingStatusBit


def _expected_ms(dpos: float, v: int, a: int) -> float:
    """Fact sheet section 3: t1 = 64 V/A, t2 = 64 dPos/V, t3 = t1 + t2 (trapezoid);
    a triangle peaks at V_tri = sqrt(A dPos), i.e. lasts 2 * 64 V_tri / A."""
    v_tri = math.sqrt(a * dpos)
    if v_tri <= v:
        return 2 * 64 * v_tri / a
    return 64 * v / a + 64 * dpos / v


@given(st.integers(1, 20000), st.integers(1, 1000), st.integers(1, 2000), st.booleans())
def test_velocity_based_duration_and_end(dpos, v, a, neg):
    goal = -dpos if neg else dpos
    vm, am = prof.limits_from_registers(v, a, dpos, time_based=False)
    pr = prof.plan(0.0, 0.0, 0.0, goal, vm, am)
    assert pr.end_ms == pytest.approx(_expected_ms(dpos, v, a), rel=1e-9)
    assert pr.at(pr.end_ms + 1) == (goal, 0.0, 0.0)
    p_end, v_end, _ = pr.segments[-1].at(pr.segments[-1].end_ms)
    assert p_end == pytest.approx(goal, abs=1e-6) and v_end == pytest.approx(0, abs=1e-9)
    tri = math.sqrt(a * dpos) <= v
    assert pr.kind == (
        MovingStatusBit.PROFILE_TRIANGULAR if tri else MovingStatusBit.PROFILE_TRAPEZOIDAL
    )


@given(st.integers(1, 20000), st.integers(2, 5000), st.integers(0, 5000))
def test_time_based_lasts_profile_velocity_ms(dpos, t3, t1):
    vm, am = prof.limits_from_registers(t3, t1, dpos, time_based=True)
    pr = prof.plan(0.0, 0.0, 0.0, dpos, vm, am)
    assert pr.end_ms == pytest.approx(t3, rel=1e-9)


@given(st.floats(-3, 3), st.floats(-5000, 5000))
def test_replanning_keeps_velocity_continuous(v0, goal):
    pr = prof.plan(10.0, 100.0, v0, goal, 2.0, 0.01)
    p, v, _ = pr.at(10.0)
    assert p == pytest.approx(100.0) and v == pytest.approx(v0)
    assert pr.at(pr.end_ms) == (goal, 0.0, 0.0)


def test_step_and_rectangular():
    assert prof.plan(0, 0, 0, 100, math.inf, math.inf).kind == 0
    pr = prof.plan(0, 0, 0, 100, *prof.limits_from_registers(64, 0, 100, False))
    assert pr.kind == MovingStatusBit.PROFILE_RECTANGULAR and pr.end_ms == pytest.approx(100.0)
