import math

import control as ct
import numpy as np
import pytest
from controlhelpers import simulate
from hypothesis import given, settings
from hypothesis import strategies as st

from cadel.control._linalg import frequency_response
from cadel.control.analysis import closed_loop
from cadel.control.base import Measurement, Reference
from cadel.control.pid import (
    THESIS_PID,
    DerivativeFilter,
    PidGains,
    default_anti_windup_gain,
    design_pid_frequency,
    design_pid_polynomial,
    pid_polynomial_poles,
)
from cadel.control.realize import pid_controller
from cadel.control.specs import Specs
from cadel.errors import DesignError
from cadel.model.linear import motor_plant

SPEC = Specs(0.15, 0.05).second_order()


def _loop_via_python_control(gains: PidGains, plant, w: float) -> complex:
    loop = gains.transfer_function() * ct.ss2tf(plant.to_ss())
    return complex(loop(1j * w))


@pytest.mark.parametrize("kind", ["thesis", "exact"])
@pytest.mark.parametrize("filtered", [False, True])
@pytest.mark.parametrize("which", ["plant", "plant3"])
def test_frequency_design_meets_crossover_and_phase_margin(kind, filtered, which, request):
    plant = request.getfixturevalue(which)
    w = SPEC.crossover(kind)
    filt = DerivativeFilter(10 * w) if filtered else None
    d = design_pid_frequency(plant, w, SPEC.phase_margin_rad, derivative_filter=filt)
    g = d.gains
    for loop in (
        g.response(w) * frequency_response(plant, w),
        _loop_via_python_control(g, plant, w),
    ):
        assert abs(loop) == pytest.approx(1.0, abs=1e-6)
        assert math.pi + np.angle(loop) == pytest.approx(SPEC.phase_margin_rad, abs=1e-6)
    assert g.integral_time_s / g.derivative_time_s == pytest.approx(4.0, rel=1e-9)
    # python-control's margins agree on the linear loop
    loop_tf = g.transfer_function() * ct.ss2tf(plant.to_ss())
    if filtered:
        _gm, pm, _sm, _wpc, wgc, _wms = ct.stability_margins(loop_tf)
        assert wgc == pytest.approx(w, rel=1e-5)
        assert pm == pytest.approx(math.degrees(SPEC.phase_margin_rad), abs=1e-4)


def test_unfiltered_gains_follow_the_corrected_closed_form(plant):
    # errata 10 without filter: K_p = dK cos dphi, K_d w - K_i/w = dK sin dphi
    w = SPEC.crossover_thesis_rad_s
    d = design_pid_frequency(plant, w, SPEC.phase_margin_rad)
    g = d.gains
    assert g.kp == pytest.approx(d.delta_gain * math.cos(d.delta_phase_rad), rel=1e-12)
    assert g.kd * w - g.ki / w == pytest.approx(
        d.delta_gain * math.sin(d.delta_phase_rad), rel=1e-9
    )


@settings(max_examples=25, deadline=None)
@given(st.floats(2.0, 200.0), st.floats(0.3, 1.3), st.floats(1.0, 10.0))
def test_any_feasible_crossover_gives_the_loop_it_asked_for(w, pm, alpha):
    plant = motor_plant(0.532, 0.0086)
    d = design_pid_frequency(plant, w, pm, alpha=alpha)
    loop = d.gains.response(w) * frequency_response(plant, w)
    assert abs(loop) == pytest.approx(1.0, rel=1e-9)
    assert math.pi + np.angle(loop) == pytest.approx(pm, abs=1e-9)
    assert min(d.gains.kp, d.gains.ki, d.gains.kd) > 0


def test_thesis_gains_have_ti_over_td_4():
    g = THESIS_PID
    assert g.integral_time_s / g.derivative_time_s == pytest.approx(4.0, abs=1e-3)


def test_pi_and_pd_structures_check_the_phase_sign(plant):
    w = SPEC.crossover_thesis_rad_s
    d = design_pid_frequency(plant, w, SPEC.phase_margin_rad)
    assert d.delta_phase_rad < 0  # this plant needs lag at w_gc: a PI is natural
    pi = design_pid_frequency(plant, w, SPEC.phase_margin_rad, structure="pi").gains
    loop = pi.response(w) * frequency_response(plant, w)
    assert abs(loop) == pytest.approx(1.0, rel=1e-9) and pi.kd == 0
    with pytest.raises(DesignError, match="PD only adds phase lead"):
        design_pid_frequency(plant, w, SPEC.phase_margin_rad, structure="pd")
    # lead needed (large margin at a high crossover): PD works, PI refuses
    pd = design_pid_frequency(plant, 300.0, math.radians(80), structure="pd").gains
    assert abs(pd.response(300.0) * frequency_response(plant, 300.0)) == pytest.approx(
        1.0, rel=1e-9
    )
    with pytest.raises(DesignError, match="PI only adds phase lag"):
        design_pid_frequency(plant, 300.0, math.radians(80), structure="pi")


def test_impossible_phase_names_the_cause():
    # with a slow driver lag the plant phase at high frequency approaches -270 deg
    plant = motor_plant(0.532, 0.0086, driver_time_constant_s=0.05)
    with pytest.raises(DesignError, match=r"outside \(-90, 90\) deg"):
        design_pid_frequency(plant, 2000.0, math.radians(60))


@settings(max_examples=25, deadline=None)
@given(st.floats(5.0, 60.0), st.floats(0.4, 0.95), st.floats(4.0, 20.0))
def test_polynomial_matching_places_the_three_poles(wn, d, factor):
    plant = motor_plant(0.532, 0.0086, load_stiffness_nm_per_rad=-0.05, inertia_kg_m2=0.02)
    wd = wn * math.sqrt(1 - d * d)
    poles = np.array([complex(-d * wn, wd), complex(-d * wn, -wd), -factor * d * wn - 120.0])
    g = design_pid_polynomial(
        plant, poles
    ).gains  # unfiltered: derivative from the measured velocity
    cl = closed_loop(pid_controller("pid", g, plant, dt_s=1e-3, u_max_v=12.0), plant)
    got = np.sort_complex(cl.poles)
    assert np.allclose(got, np.sort_complex(poles), rtol=1e-6)


def test_polynomial_matching_refuses_negative_gains(plant):
    with pytest.raises(DesignError, match=r"kd = .* < 0"):
        design_pid_polynomial(plant, [-1.0, -2.0, -3.0])
    p = pid_polynomial_poles(SPEC, 5.0)
    assert p.size == 3 and p[2].real == pytest.approx(-5 * SPEC.decay_rate_rad_s)


def test_default_anti_windup_gain_is_astrom_hagglund():
    g = PidGains(10.0, 100.0, 0.5)
    assert default_anti_windup_gain(g) == pytest.approx(1 / math.sqrt(0.1 * 0.05))
    assert default_anti_windup_gain(PidGains(10.0, 100.0)) == pytest.approx(10.0)
    assert default_anti_windup_gain(PidGains(10.0, 0.0, 1.0)) == 0.0


def test_anti_windup_reduces_overshoot_after_saturation(plant):
    w = SPEC.crossover_thesis_rad_s
    g = design_pid_frequency(
        plant, w, SPEC.phase_margin_rad, derivative_filter=DerivativeFilter(10 * w)
    ).gains
    t = np.arange(0, 3.0, 0.001)
    step = 2.0  # rad: K_p * 2 rad >> 12 V, the command saturates for a long time
    ref = (np.full(t.size, step), np.zeros(t.size), np.zeros(t.size), np.zeros(t.size))
    peaks = {}
    for aw in (0.0, None):
        gg = PidGains(g.kp, g.ki, g.kd, g.derivative_filter, aw)
        ctrl = pid_controller("pid", gg, plant, dt_s=0.001, u_max_v=12.0)
        th, u = simulate(ctrl, plant, t, ref)
        assert np.max(np.abs(u)) == pytest.approx(12.0)  # the scenario saturates
        peaks[aw] = th.max() / step - 1
    assert peaks[None] < 0.5 * peaks[0.0]


def test_pure_p_controller_has_no_state(plant):
    ctrl = pid_controller("p", PidGains(3.0), plant, dt_s=0.01, u_max_v=12.0)
    assert ctrl.n_states == 0
    ctrl.reset(3)
    u = ctrl.step(
        Measurement(np.array([0.0, 1.0, 10.0])), Reference.constant(np.array([1.0, 1.0, 1.0]))
    )
    np.testing.assert_allclose(u, [3.0, 0.0, -12.0])


# -- design on the plant with the driver lag (include_driver) -----------------------------
def _hand_plant_tf(model, driver: bool) -> ct.TransferFunction:
    """``P(s)`` of one motor with its share of the arm at alpha_0, written out by hand.

    Corrected eq. 3.34 (errata 2): ``I = I_m + I_e/(n J^2)``, ``F = F_m + b/(n J^2)``,
    ``D = F + k_t k_e/R_a``, ``k_m = k_drv k_t/(R_a D)``, ``T_m = I/D``; the gravity load on
    one motor of the thesis geometry is ``m g l_c l R/(n L M)`` (errata 5), so its slope
    is ``K_l = -m g l_c R^2/(n L M)`` (``dl/dtheta = -R``); the driver ``1/(T_drv s + 1)``.
    """
    m, drv, ld, g = model.motor, model.driver, model.load, model.geometry
    n, a0 = model.n_motors, g.zero_elbow_angle_rad
    L, M, R = g.anchor_distance_m, g.exit_point_m[1], g.pulley_radius_m
    l0 = math.sqrt(L * L + M * M - 2 * L * M * math.sin(a0))
    J = L * M * math.cos(a0) / (l0 * R)
    inertia = m.inertia_kg_m2 + ld.mass_kg * ld.gyration_radius_m**2 / (n * J * J)
    damping = (
        m.friction_nm_s_per_rad
        + ld.joint_damping_nm_s_per_rad / (n * J * J)
        + m.torque_constant_nm_per_a * m.back_emf_v_s_per_rad / m.resistance_ohm
    )
    km = drv.gain * m.torque_constant_nm_per_a / (m.resistance_ohm * damping)
    tm = inertia / damping
    grav = float(ld.gravity_torque(0.0)) / ld.mass_kg / ld.com_distance_m
    kl = -ld.mass_kg * grav * ld.com_distance_m * R * R / (n * L * M)
    den = np.array([1.0, 1.0 / tm, kl / inertia])
    if driver:
        den = np.polymul(den, [drv.time_constant_s, 1.0])
    return ct.tf([km / tm], den)


def _errata10_gains(
    p_jw: complex, w: float, pm: float, alpha: float = 4.0
) -> tuple[float, float, float]:
    """Thesis eqs 3.11-3.13 corrected by errata 9-10 (no derivative filter)."""
    dk = 1.0 / abs(p_jw)
    dphi = -math.pi + pm - float(np.angle(p_jw))
    t = math.tan(dphi)
    td = (t + math.sqrt(t * t + 4.0 / alpha)) / (2.0 * w)
    kp = dk * math.cos(dphi)
    return kp, kp / (alpha * td), kp * td


@pytest.mark.parametrize("include_driver", [False, True])
def test_include_driver_matches_an_independent_design_on_the_hand_plant(model, include_driver):
    # the default scenario's pid-spec specification (t_s 0.15 s, Mp 5 %: w_gc = w_n, eq. 3.7's
    # phase margin), designed without the filter's phase so the closed form of errata 10 holds
    from cadel.control.factory import design_controller

    spec = {
        "name": "pid-spec",
        "method": "pid-frequency",
        "include_filter_phase": False,
        "include_driver": include_driver,
    }
    d = design_controller(spec, model.linearise(), dt_s=1e-3, u_max_v=12.0)
    w, pm = SPEC.crossover_thesis_rad_s, SPEC.phase_margin_rad
    p = complex(_hand_plant_tf(model, include_driver)(1j * w))
    kp, ki, kd = _errata10_gains(p, w, pm)
    g = d.pid_gains
    np.testing.assert_allclose([g.kp, g.ki, g.kd], [kp, ki, kd], rtol=1e-9)
    assert d.design_plant.n_states == (3 if include_driver else 2)


def test_include_driver_meets_the_phase_margin_on_the_plant_with_the_driver(model):
    # cadel's default pid-spec (filtered, filter phase included): only the design with the
    # driver meets w_gc and phi_m on the loop that has the driver; the thesis's design
    # loses the driver's phase atan(w_gc T_drv) = 0.83 deg of margin there
    from cadel.control.factory import design_controller

    full = model.linearise()
    w, pm = SPEC.crossover_thesis_rad_s, SPEC.phase_margin_rad
    hand = _hand_plant_tf(model, True)
    margin = {}
    for inc in (False, True):
        d = design_controller(
            {"name": "p", "method": "pid-frequency", "include_driver": inc},
            full,
            dt_s=1e-3,
            u_max_v=12.0,
        )
        loop = d.pid_gains.transfer_function() * hand
        _gm, pm_deg, _sm, _wpc, wgc, _wms = ct.stability_margins(loop)
        margin[inc] = (pm_deg, wgc)
    assert margin[True][1] == pytest.approx(w, rel=1e-6)
    assert margin[True][0] == pytest.approx(math.degrees(pm), abs=1e-5)
    lag = math.degrees(math.atan(w * model.driver.time_constant_s))
    assert math.degrees(pm) - margin[False][0] == pytest.approx(lag, rel=0.05)


def test_include_driver_is_off_by_default_and_only_for_the_frequency_design(model):
    from cadel.control.factory import design_controller, validate_controller_spec
    from cadel.errors import ConfigError

    assert (
        validate_controller_spec({"name": "p", "method": "pid-frequency"}).include_driver is False
    )
    full = model.linearise()
    old = design_controller({"name": "p", "method": "pid-frequency"}, full, dt_s=1e-3, u_max_v=12.0)
    w = SPEC.crossover_thesis_rad_s
    red = design_pid_frequency(
        full.reduced(), w, SPEC.phase_margin_rad, derivative_filter=DerivativeFilter(10 * w)
    )
    assert (old.pid_gains.kp, old.pid_gains.ki, old.pid_gains.kd) == (
        red.gains.kp,
        red.gains.ki,
        red.gains.kd,
    )
    with pytest.raises(
        ConfigError, match=r"controllers.include_driver is not a key of method 'pid-polynomial'"
    ):
        validate_controller_spec(
            {"name": "p", "method": "pid-polynomial", "include_driver": True}, "controllers"
        )
