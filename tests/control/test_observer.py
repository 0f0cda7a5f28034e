"""The Luenberger observer designs for the plant it is given, any order (duality)."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from cadel.control.observer import luenberger_observer, observer_poles
from cadel.errors import ConfigError, DesignError
from cadel.model.linear import LinearPlant, motor_plant


def _generic4() -> LinearPlant:
    # a flexible joint: motor (theta, omega) and link (q, w), not a motor plant at all
    k, c, jm, jl = 40.0, 0.3, 0.02, 0.05
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-k / jm, -c / jm, k / jm, c / jm],
            [0.0, 0.0, 0.0, 1.0],
            [k / jl, c / jl, -k / jl, -c / jl],
        ]
    )
    B = np.array([[0.0], [1.0 / jm], [0.0], [0.0]])
    E = np.array([[0.0], [0.0], [0.0], [-1.0 / jl]])
    C = np.array([[0.0, 0.0, 1.0, 0.0]])  # the link angle is measured
    return LinearPlant(A=A, B=B, E=E, C=C, state_names=("x_m", "v_m", "x_l", "v_l"))


#: Exact conjugate pairs (scipy's place, inside ct.place, insists on them).
OBSERVER_POLES = {
    2: np.array([-100 + 100j, -100 - 100j]),
    3: np.array([-80 + 120j, -80 - 120j, -150 + 0j]),
    4: np.array([-60 + 90j, -60 - 90j, -140 + 40j, -140 - 40j]),
}

PLANTS = {
    "motor": lambda: motor_plant(0.532, 0.0086),
    "motor+driver": lambda: motor_plant(
        0.532, 0.0086, driver_time_constant_s=0.002, inertia_kg_m2=0.004
    ),
    "flexible joint": _generic4,
}


@pytest.mark.parametrize("name", PLANTS)
def test_observer_places_the_poles_of_the_plant_given(name):
    plant = PLANTS[name]()
    n = plant.n_states
    poles = OBSERVER_POLES[n]
    ob = luenberger_observer(plant, poles)
    # the plant is used as given, not replaced by a two-state model
    assert ob.A.shape == (n, n) and ob.G.shape == (n, 1)
    np.testing.assert_array_equal(ob.A, plant.A)
    np.testing.assert_array_equal(ob.C, plant.C)
    np.testing.assert_array_equal(ob.E, plant.E)
    assert ob.state_names == plant.state_names
    # duality: G' = place(A', C') (python-control, two algorithms)
    np.testing.assert_allclose(
        ob.G[:, 0], np.ravel(ct.place(plant.A.T, plant.C.T, poles)), rtol=1e-6
    )
    np.testing.assert_allclose(
        ob.G[:, 0], np.ravel(ct.acker(plant.A.T, plant.C.T, poles)), rtol=1e-6
    )
    got = np.sort_complex(np.linalg.eigvals(plant.A - ob.G @ plant.C))
    np.testing.assert_allclose(got, np.sort_complex(poles), rtol=1e-7)
    np.testing.assert_allclose(np.sort_complex(ob.poles), np.sort_complex(poles), rtol=1e-7)


def test_observer_of_the_driver_plant_estimates_the_driver_state():
    # the estimation error e = x - xhat obeys e' = (A - G C) e: from any start it decays
    # at the slowest observer pole (Butterworth radius 150 rad/s, slowest Re = -57.4)
    plant = PLANTS["motor+driver"]()
    ob = luenberger_observer(plant, observer_poles(150.0, order=3))
    e0 = np.array([0.01, -0.5, 2.0])
    t = 0.2
    from scipy.linalg import expm

    e = expm((plant.A - ob.G @ plant.C) * t) @ e0
    slowest = max(p.real for p in ob.poles)
    assert abs(e[2]) < 1e-3 * abs(e0[2])
    assert np.linalg.norm(e) < 50 * np.linalg.norm(e0) * np.exp(slowest * t)


def test_wrong_number_of_poles_and_unobservable_plants_are_refused():
    plant = PLANTS["motor+driver"]()
    with pytest.raises(ConfigError, match=r"observer poles must hold 3 values .*got 2"):
        luenberger_observer(plant, observer_poles(150.0))
    # measuring the speed only: the angle is not observable
    speed = LinearPlant(
        A=plant.A,
        B=plant.B,
        E=plant.E,
        C=np.array([[0.0, 1.0, 0.0]]),
        state_names=plant.state_names,
    )
    with pytest.raises(
        DesignError, match=r"not observable from its output C = \[\[0.0, 1.0, 0.0\]\]"
    ):
        luenberger_observer(speed, observer_poles(150.0, order=3))
    with pytest.raises(ConfigError, match="observer order must be an integer >= 1, got 0"):
        observer_poles(10.0, order=0)


# -- the servo's observer along the reference motion (issue 10) --------------------------

from test_feedforward import HEAVY_ARM, _exact_inverse, _setup  # noqa: E402  (hand model)


@pytest.mark.parametrize("driver", ["ideal", "default"])
def test_the_servo_observer_tracks_a_perfect_plant_without_bias(driver):
    # The heavy arm, the servo's Luenberger observer alone, fed what a perfect plant
    # gives it along the reference: theta_meas = theta_ref and the voltage of the exact
    # inverse (by hand, tests/control/test_feedforward.py).  Its model is the two-state
    # plant.reduced() (the driver residualised, u_drv = u), so the voltage fed is the
    # driver's output u_a/k_drv (with the ideal driver that is the command itself).
    # Started on the reference, the estimate must stay on it: omega_hat = theta_ref'.
    # With E * load_torque_ref as the disturbance input the arm's inertia, damping and
    # gravity slope, already in the observer's A, are counted twice: a bias.
    import scipy.linalg

    from cadel.control.base import N_W, W_INDEX
    from cadel.control.factory import design_controller

    extra = ("device.driver.time_constant_s=0.0",) if driver == "ideal" else ()
    sc, model, _, _ = _setup(*HEAVY_ARM, *extra)
    from cadel.trajectory.plan import plan_trajectory

    traj = plan_trajectory(sc, model)
    spec = {
        "name": "obs",
        "method": "servo-poles-spec",
        "exosystem_frequency_rad_s": 0.12566,
        "observer": "luenberger",
    }
    ctrl = design_controller(
        spec, model.linearise(), dt_s=1e-3, u_max_v=model.supply_voltage_v
    ).controller
    o = [ctrl.state_names.index("theta_hat"), ctrl.state_names.index("omega_hat")]
    rest = [i for i in range(ctrl.n_states) if i not in o]
    # x' = A x + B w + L (u - v), v = C x + D w: the observer rows read w and u only
    Ao_all = ctrl.A - ctrl.L @ ctrl.C
    Bo = (ctrl.B - ctrl.L @ ctrl.D)[o]
    Lo = ctrl.L[o, 0]
    np.testing.assert_allclose(Ao_all[np.ix_(o, rest)], 0.0, atol=1e-12)
    Ao = Ao_all[np.ix_(o, o)]
    drv = model.driver
    m = model.motor

    # along the reference, a perfect plant gives (vectorised over the samples)
    T, h = 12.0, 1e-4  # the first flexion and its pause
    t = np.arange(int(round(T / h)) + 1) * h
    r = traj.motor_reference(model, t)
    _, C = _exact_inverse(model, t, r, r.elbow)  # the hand model's load torque
    ua = (
        m.resistance_ohm
        / m.torque_constant_nm_per_a
        * (m.inertia_kg_m2 * r.ddtheta + m.friction_nm_s_per_rad * r.dtheta + C)
        + m.back_emf_v_s_per_rad * r.dtheta
    )
    u = ua / drv.gain
    cols = {
        "theta_meas": r.theta,
        "omega_meas": r.dtheta,
        "theta_ref": r.theta,
        "dtheta_ref": r.dtheta,
        "ddtheta_ref": r.ddtheta,
        "dddtheta_ref": r.dddtheta,
        "load_torque_ref": C,
        "dload_torque_ref": getattr(r, "dload_torque", np.zeros_like(t)),
    }
    w = np.zeros((t.size, N_W))
    for name, i in W_INDEX.items():
        w[:, i] = cols[name]
    # the estimate error e = xhat - x_ref obeys e' = Ao e + g(t), with the forcing
    # g = Ao x_ref + Bo w + Lo u - x_ref' (zero when the observer's model holds along
    # the motion); integrated exactly for g linear over each 0.1 ms step (first-order hold)
    x_ref = np.stack([r.theta, r.dtheta], axis=1)
    dx_ref = np.stack([r.dtheta, r.ddtheta], axis=1)
    g = x_ref @ Ao.T + w @ Bo.T + np.outer(u, Lo) - dx_ref
    M = np.zeros((6, 6))
    M[:2, :2], M[:2, 2:4], M[2:4, 4:6] = Ao * h, np.eye(2) * h, np.eye(2) * h
    E = scipy.linalg.expm(M)
    phi, g0, g1 = E[:2, :2], E[:2, 2:4], E[:2, 4:6] / h
    e = np.zeros((t.size, 2))
    for k in range(t.size - 1):
        e[k + 1] = phi @ e[k] + g0 @ g[k] + g1 @ (g[k + 1] - g[k])
    assert np.max(np.abs(r.dtheta)) > 0.5  # a real motion [rad/s of motor speed]
    # omega_hat - theta_ref' and theta_hat - theta_ref
    assert np.max(np.abs(e[:, 1])) < 1e-6
    assert np.max(np.abs(e[:, 0])) < 1e-8
