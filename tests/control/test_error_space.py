import math

import control as ct
import numpy as np
import pytest

from cadel.control.analysis import closed_loop
from cadel.control.error_space import (
    constant_exosystem,
    constant_plus_sine_exosystem,
    error_space_system,
    invariant_zeros,
    polynomial_exosystem,
    ramp_exosystem,
    sine_exosystem,
)
from cadel.control.poles import THESIS_EIGENVALUES, poles_from_specs, standard_polynomial_poles
from cadel.control.realize import servo_controller
from cadel.control.specs import Specs
from cadel.control.statefeedback import (
    THESIS_LQR,
    LqrWeights,
    acker,
    bryson_weights,
    design_lqr,
    design_servo_lqr,
    design_servo_poles,
    place_poles,
)
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant

SPEC = Specs(0.15, 0.05).second_order()
W0 = 2 * math.pi / 6


def _sorted(p):
    p = np.asarray(p, dtype=complex)
    return p[np.lexsort((p.imag, p.real))]


def _assert_same_poles(got, want, rtol=1e-6):
    got, want = _sorted(got), _sorted(want)
    assert np.all(np.abs(got - want) <= rtol * np.abs(want)), (got, want)


POLE_SETS = {
    "thesis": THESIS_EIGENVALUES,
    "spec": poles_from_specs(SPEC, 5),
    "bessel": standard_polynomial_poles("bessel", 5, 30.0),
    "butterworth": standard_polynomial_poles("butterworth", 5, 30.0),
    "mixed": np.array([-5.0, -12.0 + 3j, -12.0 - 3j, -40.0, -90.0]),
}


@pytest.mark.parametrize("name", sorted(POLE_SETS))
def test_placement_puts_the_5x5_servo_eigenvalues_where_requested(plant, name):
    poles = POLE_SETS[name]
    d = design_servo_poles(plant, constant_plus_sine_exosystem(W0), poles)
    es = d.error_space
    assert es.A.shape == (5, 5)
    _assert_same_poles(np.linalg.eigvals(es.A - es.B @ d.K_z), poles)
    # the realisation in original coordinates (eq. 3.55, u = -K_xi x + H(s) e) has the same poles
    ctrl = servo_controller("s", d, plant, dt_s=1e-3, u_max_v=12.0, velocity_source="measured")
    _assert_same_poles(closed_loop(ctrl, plant).poles, poles)


@pytest.mark.parametrize("name", ["spec", "bessel", "butterworth", "mixed"])
def test_acker_and_place_agree(plant, name):
    es = error_space_system(plant, constant_plus_sine_exosystem(W0))
    k1 = acker(es.A, es.B, POLE_SETS[name])
    k2 = np.asarray(ct.place(es.A, es.B, POLE_SETS[name]))
    np.testing.assert_allclose(k1, k2, rtol=1e-6)
    pl = place_poles(es.A, es.B, POLE_SETS[name])
    assert pl.relative_disagreement < 1e-6 and pl.K_place is not None


def test_repeated_binomial_poles_use_acker_only(plant):
    p = standard_polynomial_poles("binomial", 5, 30.0)
    d = design_servo_poles(plant, constant_plus_sine_exosystem(W0), p)
    assert d.placement.K_place is None
    es = d.error_space
    want = np.poly(p)
    got = np.poly(es.A - es.B @ d.K_z)
    np.testing.assert_allclose(
        got / 30.0 ** np.arange(6), want / 30.0 ** np.arange(6), rtol=0, atol=1e-8
    )


def test_error_space_structure_eq_351(plant):
    exo = constant_plus_sine_exosystem(2.0)
    es = error_space_system(plant, exo)
    np.testing.assert_array_equal(es.A[:2, :3], [[0, 1, 0], [0, 0, 1]])
    np.testing.assert_allclose(es.A[2, :3], [0, -4.0, 0])
    np.testing.assert_array_equal(es.A[2, 3:], plant.C[0])
    np.testing.assert_array_equal(es.A[3:, 3:], plant.A)
    np.testing.assert_array_equal(es.B[:3], 0)
    assert es.state_names == ("e", "e'", "e''", "xi_theta", "xi_omega")


@pytest.mark.parametrize(
    "exo",
    [
        constant_exosystem(),
        ramp_exosystem(),
        sine_exosystem(3.0),
        constant_plus_sine_exosystem(1.0),
        polynomial_exosystem(4),
    ],
)
def test_every_exosystem_tracks_its_signal_and_places_poles(plant, exo):
    n = exo.order + 2
    poles = -np.linspace(10.0, 40.0, n)
    d = design_servo_poles(plant, exo, poles)
    _assert_same_poles(d.poles, poles)
    # H(s) = -(k_{q-1} s^{q-1} + ... + k_0)/p(s) (eq. 3.54, errata 12)
    num, den = d.internal_model.transfer_function_coefficients()
    np.testing.assert_allclose(den, exo.coefficients)
    np.testing.assert_allclose(num, -d.k[::-1])
    # closed loop from r to e has zeros at the exosystem roots: |T_re(root)| = 0
    ctrl = servo_controller("s", d, plant, dt_s=1e-3, u_max_v=12.0)
    cl = closed_loop(ctrl, plant)
    for root in exo.roots:
        x = np.linalg.solve(root * np.eye(cl.A.shape[0]) - cl.A, cl.B[:, 0])
        assert abs(cl.C[0] @ x - 1.0) < 1e-8


def test_unreachable_plant_raises_naming_the_cause():
    bad = LinearPlant(
        A=np.array([[-1.0, 0.0], [0.0, -2.0]]),
        B=np.array([[1.0], [0.0]]),
        E=np.zeros((2, 1)),
        C=np.array([[1.0, 1.0]]),
        state_names=("theta", "omega"),
    )
    with pytest.raises(DesignError, match=r"\(A, B\) is not reachable.*-2"):
        design_servo_poles(bad, constant_exosystem(), [-1, -2, -3])


def test_plant_zero_at_an_exosystem_root_raises_naming_the_zero(plant):
    # measuring the speed puts a zero at s = 0, the root of every exosystem with a constant
    speed = LinearPlant(
        A=plant.A, B=plant.B, E=plant.E, C=np.array([[0.0, 1.0]]), state_names=plant.state_names
    )
    np.testing.assert_allclose(invariant_zeros(speed.A, speed.B, speed.C), [0.0], atol=1e-9)
    with pytest.raises(DesignError, match=r"zero at s = .*coincides with the exosystem root"):
        design_servo_poles(speed, constant_plus_sine_exosystem(W0), -np.arange(1.0, 6.0))
    # a sine-only exosystem has no root at 0: reachable
    design_servo_poles(speed, sine_exosystem(W0), -np.arange(1.0, 5.0))


def test_invariant_zero_of_a_combined_output(plant):
    p = LinearPlant(
        A=plant.A, B=plant.B, E=plant.E, C=np.array([[3.0, 1.0]]), state_names=plant.state_names
    )
    np.testing.assert_allclose(invariant_zeros(p.A, p.B, p.C), [-3.0], rtol=1e-9)


@pytest.mark.parametrize(
    "weights",
    [
        THESIS_LQR,
        bryson_weights([0.01, 0.3, 9, 300, 9000], 12.0),
        LqrWeights(np.diag([1.0, 0, 0, 0, 0]) + 0.0, 1.0),
    ],
)
def test_lqr_equals_python_control_and_solves_the_riccati_equation(plant, weights):
    d = design_servo_lqr(plant, constant_plus_sine_exosystem(W0), weights)
    es = d.error_space
    k_ref, p_ref, e_ref = ct.lqr(es.A, es.B, weights.Q, weights.R)
    np.testing.assert_allclose(d.K_z, k_ref, rtol=1e-7)
    np.testing.assert_allclose(d.lqr.P, p_ref, rtol=1e-6, atol=1e-9 * np.abs(p_ref).max())
    assert d.lqr.riccati_residual < 1e-9
    _assert_same_poles(d.poles, e_ref, rtol=1e-6)
    assert np.all(d.poles.real < 0)


def test_bryson_with_a_12_volt_limit_gives_r_1_over_144():
    w = bryson_weights([0.1, 2.0], 12.0)
    assert pytest.approx(1 / 144) == w.R
    np.testing.assert_allclose(np.diag(w.Q), [100.0, 0.25])
    # errata 14: the thesis's R = 0.003 corresponds to an 18.3 V limit
    assert 1 / math.sqrt(THESIS_LQR.R) == pytest.approx(18.3, abs=0.05)


@pytest.mark.parametrize(
    "q,r,msg",
    [
        (np.eye(2), 0.0, "R must be"),
        (np.diag([1.0, -1.0]), 1.0, "semi-definite"),
        (np.array([[1.0, 2.0], [0.0, 1.0]]), 1.0, "symmetric"),
    ],
)
def test_lqr_weights_are_validated(q, r, msg):
    with pytest.raises(ConfigError, match=msg):
        LqrWeights(q, r)


def test_lqr_needs_detectability(plant):
    es = error_space_system(plant, constant_exosystem())
    with pytest.raises(DesignError, match="not detectable"):
        design_lqr(es.A, es.B, LqrWeights(np.diag([0.0, 1.0, 1.0]), 1.0))


def test_thesis_eigenvalues_preset():
    np.testing.assert_allclose(
        THESIS_EIGENVALUES, [-10000, -5.301, -0.387 + 0.8392j, -0.387 - 0.8392j, -0.7888]
    )


def test_poles_from_specs_and_polynomials():
    p = poles_from_specs(SPEC, 5, real_pole_factor=4.0, real_pole_spread=0.0)
    np.testing.assert_allclose(p[:2], SPEC.dominant_poles)
    np.testing.assert_allclose(p[2:], -4 * SPEC.decay_rate_rad_s)
    for kind in ("butterworth", "bessel"):
        q = standard_polynomial_poles(kind, 4, 10.0)
        h = np.prod(-q) / np.prod(10j - q)  # |H(j w_0)| = 1/sqrt 2 for both normalisations
        assert abs(h) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    with pytest.raises(ConfigError, match="polynomial must be one of"):
        standard_polynomial_poles("chebyshev", 3, 1.0)
