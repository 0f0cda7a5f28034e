"""The servo firmware's position loop (cadel.model.servo) against hand calculations,
and the proof that the emulated servo and the replay of a log run this one function.

The hand values follow the e-manual's position controller (xl430-protocol2.md, section
3): ``PWM = KPP e + KPI sum(e) + KPD (e - e_prev)`` in PWM counts per tick of error,
limited to the PWM limit, the integrator clamped so that its own term stays inside it.
"""

from __future__ import annotations

import numpy as np
import pytest

import cadel.hardware.emulated_servo as emulated_servo
from cadel.hardware import xl430
from cadel.hardware.emulated_servo import EmulatedServo
from cadel.model.servo import clamp_integral, integral_limit, position_loop


def test_p_only_is_kpp_times_the_error():
    # KPP(TBL) = 640 -> 5 counts per tick (e-manual /128); 10 ticks -> 50 counts
    pwm, integ = position_loop(10.0, 10.0, 0.0, 640 / 128, 0.0, 0.0, 885.0)
    assert (pwm, integ) == (50.0, 0.0)
    # BAM's XL330 divisor /256: the same table value is half the gain
    assert position_loop(10.0, 10.0, 0.0, 640 / 256, 0.0, 0.0, 885.0)[0] == 25.0


def test_the_d_term_acts_on_the_change_of_error_per_tick():
    # KPD(TBL) = 4000 -> 250; error 12 after 10: 5*12 + 250*2 = 560
    assert position_loop(12.0, 10.0, 0.0, 5.0, 0.0, 250.0, 885.0)[0] == 560.0


def test_the_output_is_limited_to_the_pwm_limit_both_ways():
    assert position_loop(1000.0, 1000.0, 0.0, 5.0, 0.0, 0.0, 300.0)[0] == 300.0
    assert position_loop(-1000.0, -1000.0, 0.0, 5.0, 0.0, 0.0, 300.0)[0] == -300.0


def test_the_integrator_sums_ticks_and_is_clamped_to_its_share_of_the_limit():
    ki = 3000 / 65536  # KPI(TBL) = 3000
    pwm, integ = position_loop(4.0, 4.0, 10.0, 0.0, ki, 0.0, 885.0)
    assert integ == 14.0 and pwm == pytest.approx(ki * 14.0)
    # anti-windup: |KPI I| <= 885 -> |I| <= 885 / KPI = 19333.1 ticks
    lim = 885.0 / ki
    pwm, integ = position_loop(500.0, 500.0, lim - 100.0, 0.0, ki, 0.0, 885.0)
    assert integ == pytest.approx(lim) and pwm == pytest.approx(885.0)
    # no I term: the integrator stays at 0 whatever the error
    assert position_loop(500.0, 500.0, 123.0, 5.0, 0.0, 0.0, 885.0)[1] == 0.0
    assert integral_limit(0.0, 885.0) == 0.0 and clamp_integral(50.0, 0.0, 885.0) == 0.0


def test_a_nan_error_stays_nan_in_both_paths():
    """As np.clip does: min/max alone would saturate a NaN to the limit."""
    scalar = position_loop(float("nan"), 0.0, 0.0, 5.0, 0.0, 0.0, 885.0)[0]
    array = position_loop(np.array([np.nan]), np.zeros(1), np.zeros(1), 5.0, 0.0, 0.0, 885.0)[0]
    assert np.isnan(scalar) and np.isnan(array[0])


def test_feed_forward_adds_before_the_limit():
    assert position_loop(0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 885.0, feedforward=40.0)[0] == 40.0
    assert position_loop(0.0, 0.0, 0.0, 5.0, 0.0, 0.0, 30.0, feedforward=40.0)[0] == 30.0


def test_arrays_give_each_element_the_scalar_law():
    rng = np.random.default_rng(3)
    e, e_prev = rng.normal(0, 200, (6, 2)), rng.normal(0, 200, (6, 2))
    integ = rng.normal(0, 5000, (6, 2))
    kpp = np.array([[5.0], [2.5], [0.0], [1.0], [8.0], [3.0]])
    kpi = np.array([[0.0], [0.05], [0.2], [0.0], [0.01], [0.1]])
    kpd = np.array([[0.0], [10.0], [250.0], [1.0], [0.0], [50.0]])
    cap = np.array([[885.0], [600.0], [300.0], [885.0], [100.0], [885.0]])
    pwm, out = position_loop(e, e_prev, integ, kpp, kpi, kpd, cap)
    for i in range(6):
        for j in range(2):
            p, q = position_loop(
                float(e[i, j]),
                float(e_prev[i, j]),
                float(integ[i, j]),
                float(kpp[i, 0]),
                float(kpi[i, 0]),
                float(kpd[i, 0]),
                float(cap[i, 0]),
            )
            assert pwm[i, j] == pytest.approx(p, rel=1e-12, abs=1e-12)
            assert out[i, j] == pytest.approx(q, rel=1e-12, abs=1e-12)


def test_the_emulated_servo_runs_this_function_every_tick(monkeypatch):
    """The emulator's firmware calls cadel.model.servo.position_loop (one implementation):
    its Present PWM is the function's output, and with D = 0 it is KPP e by hand."""
    calls = []

    def spy(*args, **kw):
        out = position_loop(*args, **kw)
        calls.append((args, out))
        return out

    monkeypatch.setattr(emulated_servo, "position_loop", spy)
    s = EmulatedServo(1)
    d_gain = xl430.ITEMS["position_d_gain"]
    assert s.write(d_gain.address, (0).to_bytes(d_gain.size, "little"), 0.0) == 0
    assert s.write(64, b"\x01", 0.0) == 0  # torque on (position mode, profile off)
    goal = xl430.ITEMS["goal_position"]
    start = int(s["present_position"])
    assert s.write(goal.address, (start + 40).to_bytes(4, "little", signed=True), 0.0) == 0
    for k in range(3):
        s.control(k * 1e-3)
    assert len(calls) == 3
    args, (pwm, _) = calls[0]
    assert args[0] == 40.0  # the error in ticks at the first tick
    assert pwm == pytest.approx(40 * 640 / 128)  # KPP(TBL) 640 / 128 = 5 counts per tick
    assert s["present_pwm"] == round(calls[-1][1][0])
