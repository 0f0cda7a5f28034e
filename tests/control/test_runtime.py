"""LinearController (base), feed-forward, observer: the runtime behaviour."""

import math

import numpy as np
import pytest
from controlhelpers import quintic, simulate

from cadel.control.analysis import closed_loop
from cadel.control.base import Controller, LinearController, Measurement, Reference
from cadel.control.error_space import constant_plus_sine_exosystem
from cadel.control.factory import design_controller
from cadel.control.observer import luenberger_observer, observer_poles
from cadel.control.poles import poles_from_specs
from cadel.control.realize import servo_controller
from cadel.control.specs import Specs
from cadel.control.statefeedback import design_servo_poles
from cadel.errors import ConfigError
from cadel.model.linear import motor_plant

SPEC = Specs(0.15, 0.05).second_order()


def _servo(plant, **kw):
    return design_controller(
        {"name": "s", "method": "servo-poles-spec", **kw}, plant, dt_s=1e-3, u_max_v=12.0
    )


@pytest.mark.parametrize("method", ["pid-frequency", "servo-poles-spec", "servo-lqr-thesis"])
def test_batch_of_identical_rows_equals_single_runs(plant, method):
    d = design_controller(
        {"name": "c", "method": method, "feedforward": True}, plant, dt_s=1e-3, u_max_v=12.0
    )
    t = np.arange(0, 0.5, 1e-3)
    ref = quintic(t, 0.3, 1.5)  # saturates at the start
    th1, u1 = simulate(d.controller, plant, t, ref, batch=1)
    th4, u4 = simulate(d.controller, plant, t, ref, batch=4)
    assert np.max(np.abs(u1)) == pytest.approx(12.0)
    for k in range(4):
        np.testing.assert_array_equal(th4[:, k], th1[:, 0])
        np.testing.assert_array_equal(u4[:, k], u1[:, 0])


def test_batch_rows_are_independent(plant):
    d = _servo(plant)
    t = np.arange(0, 0.3, 1e-3)
    ends = np.array([0.2, -0.5, 1.0])
    refs = [quintic(t, 0.2, e) for e in ends]
    batched = tuple(np.stack([r[i] for r in refs], axis=1) for i in range(4))
    thb, _ = simulate(d.controller, plant, t, batched, batch=3)
    for k, r in enumerate(refs):
        th, _ = simulate(d.controller, plant, t, r)
        np.testing.assert_allclose(thb[:, k], th[:, 0], rtol=0, atol=1e-12)


def test_zoh_maps_the_internal_model_poles_exactly(plant):
    w0, dt = 1.3, 0.004
    d = _servo(plant, exosystem_frequency_rad_s=w0)
    ctrl = LinearController(
        "x",
        d.controller.A,
        d.controller.B,
        d.controller.C,
        d.controller.D,
        d.controller.L,
        dt_s=dt,
        u_max_v=12.0,
    )
    ev = np.linalg.eigvals(ctrl.Ad)
    for root in (0.0, 1j * w0, -1j * w0):
        assert np.min(np.abs(ev - np.exp(root * dt))) < 1e-12
    # the exact discretisation of the integrator is not the same as Tustin's on other poles
    tus = LinearController(
        "x", ctrl.A, ctrl.B, ctrl.C, ctrl.D, ctrl.L, dt_s=dt, u_max_v=12.0, discretization="tustin"
    )
    i = np.eye(ctrl.n_states)
    np.testing.assert_allclose(tus.Ad, np.linalg.solve(i - ctrl.A * dt / 2, i + ctrl.A * dt / 2))


def test_controller_protocol_and_state(plant):
    d = _servo(plant)
    c = d.controller
    assert isinstance(c, Controller)
    c.reset(2)
    assert c.state.shape == (2, c.n_states) and not c.state.any()
    with pytest.raises(ConfigError, match="batch"):
        c.reset(0)


def test_velocity_is_required_only_when_used(plant):
    meas = Measurement(np.zeros(1))
    ref = Reference.constant(np.ones(1))
    m = _servo(plant, observer="measured").controller
    assert m.uses_velocity
    m.reset()
    with pytest.raises(ConfigError, match=r"measurement\.omega"):
        m.step(meas, ref)
    lu = _servo(plant, observer="luenberger").controller
    assert not lu.uses_velocity
    lu.reset()
    assert np.isfinite(lu.step(meas, ref)).all()


@pytest.mark.parametrize("which", ["plant", "plant3"])
@pytest.mark.parametrize(
    "spec",
    [
        {"method": "pid-frequency"},
        {"method": "pid-polynomial"},
        {"method": "pd-gravity"},
        {"method": "servo-poles-spec"},
        {"method": "servo-poles-thesis"},
        {"method": "servo-lqr-bryson"},
    ],
)
def test_feedforward_cuts_the_peak_tracking_error_tenfold(which, spec, request):
    plant = request.getfixturevalue(which)
    t = np.arange(0, 4.0, 1e-3)
    ref = quintic(t, 3.0, math.radians(60.0))
    peaks = {}
    for ff in (False, True):
        d = design_controller(
            {"name": "c", **spec, "feedforward": ff}, plant, dt_s=1e-3, u_max_v=12.0
        )
        th, _ = simulate(d.controller, plant, t, ref)
        peaks[ff] = np.max(np.abs(th[:, 0] - ref[0]))
    assert peaks[True] * 10 <= peaks[False], peaks


def test_gravity_compensation_removes_the_static_error_of_a_pd():
    k_m, t_m, inertia = 0.532, 0.0086, 0.01
    # consistent gravity gain: holding d at rest needs u = d T_m/(k_m I)
    plant = motor_plant(k_m, t_m, inertia_kg_m2=inertia, volts_per_nm=t_m / (k_m * inertia))
    t = np.arange(0, 1.0, 1e-3)
    ref = tuple(np.zeros(t.size) for _ in range(4))
    err = {}
    for g in (False, True):
        d = design_controller(
            {"name": "pd", "method": "pd-gravity", "gravity_compensation": g},
            plant,
            dt_s=1e-3,
            u_max_v=12.0,
        )
        th, _ = simulate(d.controller, plant, t, ref, load_torque=0.3)
        err[g] = abs(th[-1, 0])
    assert err[False] > 1e-3
    assert err[True] < 1e-9


def test_luenberger_observer_keeps_the_servo_poles_and_adds_its_own(plant):
    exo = constant_plus_sine_exosystem(1.0)
    poles = poles_from_specs(SPEC, 5)
    d = design_servo_poles(plant, exo, poles)
    obs_poles = observer_poles(150.0)
    ob = luenberger_observer(plant, obs_poles)
    np.testing.assert_allclose(np.sort_complex(ob.poles), np.sort_complex(obs_poles), rtol=1e-9)
    ctrl = servo_controller(
        "s", d, plant, dt_s=1e-3, u_max_v=12.0, velocity_source="luenberger", observer=ob
    )
    got = np.sort_complex(closed_loop(ctrl, plant).poles)
    want = np.sort_complex(np.concatenate([poles, obs_poles]))
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_derivative_estimator_servo_is_stable(plant):
    for order in (1, 2):
        d = _servo(plant, observer="derivative", derivative_order=order)
        assert closed_loop(d.controller, plant).stable
