"""Feed-forward by model inversion + gravity compensation against the exact model inverse.

The exact inverse is written out here by hand from the model's parameters, not from
cadel's feed-forward: the voltage that makes the device follow the reference exactly is
(thesis eqs 2.12-2.18 corrected by errata 1-3, L_a = 0; the arm through the cable by
virtual work, errata 5)::

    u_a = (R_a/k_t) (I_m theta'' + F_m theta' + C) + k_e theta'      (armature voltage)
    u   = (u_a + T_drv u_a') / k_drv                                 (driver lag, eq. 2.12)
    C   = (I_e alpha'' + b alpha' + m g l_c cos alpha) / (n J),   J = dtheta/dalpha

with the thesis geometry written out by hand: ``l^2 = L^2 + M^2 - 2 L M sin(alpha)``,
``theta = (l(alpha_0) - l)/R``, ``J = L M cos(alpha)/(l R)``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cadel.config import load_scenario
from cadel.control.base import N_W, W_INDEX
from cadel.control.factory import design_controller
from cadel.control.feedforward import Feedforward, feedforward_row, gravity_compensation_row
from cadel.errors import DesignError
from cadel.model.linear import LinearPlant, motor_plant
from cadel.model.plant import DeviceModel
from cadel.trajectory.plan import plan_trajectory

#: A heavy, stiff arm: 0.3 m radius of gyration (I_e = 0.144 kg*m^2) and 2 N*m*s/rad of
#: joint damping, where double-counting the arm's inertia and damping costs 0.11 V.
HEAVY_ARM = ("patient.gyration_radius_m=0.3", "patient.joint_damping_nm_s_per_rad=2.0")


def _hand_geometry(
    model: DeviceModel, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(theta, J, dJ/dalpha)`` of the thesis geometry (A = (0, M), no anchor offset), by hand."""
    g = model.geometry
    assert g.exit_point_m[0] == 0.0 and g.anchor_offset_m == 0.0  # the thesis geometry
    L, M, R = g.anchor_distance_m, g.exit_point_m[1], g.pulley_radius_m
    a0 = g.zero_elbow_angle_rad

    def length(a: np.ndarray) -> np.ndarray:
        return np.sqrt(L * L + M * M - 2 * L * M * np.sin(a))

    l = length(alpha)
    dl = -L * M * np.cos(alpha) / l
    J = L * M * np.cos(alpha) / (l * R)
    dJ = L * M / R * (-np.sin(alpha) * l - np.cos(alpha) * dl) / (l * l)
    return (length(a0) - l) / R, J, dJ


def _exact_inverse(model: DeviceModel, t: np.ndarray, ref, elbow) -> tuple[np.ndarray, np.ndarray]:
    """The voltage that follows the reference exactly, and the load torque C, by hand."""
    m, drv, ld = model.motor, model.driver, model.load
    kt, ke, ra, fm, im = (
        m.torque_constant_nm_per_a,
        m.back_emf_v_s_per_rad,
        m.resistance_ohm,
        m.friction_nm_s_per_rad,
        m.inertia_kg_m2,
    )
    n = model.n_motors
    mass, lc, b = ld.mass_kg, ld.com_distance_m, ld.joint_damping_nm_s_per_rad
    ie = mass * ld.gyration_radius_m**2
    g = float(ld.gravity_torque(0.0)) / (mass * lc)  # the model's (local) gravity
    a, a1, a2, a3 = elbow.alpha, elbow.dalpha, elbow.ddalpha, elbow.dddalpha
    _, J, dJ = _hand_geometry(model, a)
    tau = ie * a2 + b * a1 + mass * g * lc * np.cos(a)
    dtau = ie * a3 + b * a2 - mass * g * lc * np.sin(a) * a1
    C = tau / (n * J)
    dC = dtau / (n * J) - tau * dJ * a1 / (n * J * J)
    th1, th2, th3 = ref.dtheta, ref.ddtheta, ref.dddtheta
    ua = ra / kt * (im * th2 + fm * th1 + C) + ke * th1
    dua = ra / kt * (im * th3 + fm * th2 + dC) + ke * th2
    return (ua + drv.time_constant_s * dua) / drv.gain, C


def _design_plant(model: DeviceModel) -> LinearPlant:
    """The design plant of ``cadel simulate``, with the arm's share it records checked by hand."""
    _, J0, _ = _hand_geometry(model, np.array(model.geometry.zero_elbow_angle_rad))
    ld, share = model.load, model.n_motors * float(J0) ** 2
    plant = model.linearise()
    assert plant.load_inertia_kg_m2 == pytest.approx(
        ld.mass_kg * ld.gyration_radius_m**2 / share, rel=1e-12
    )
    assert plant.load_damping_nm_s_per_rad == pytest.approx(
        ld.joint_damping_nm_s_per_rad / share, rel=1e-12
    )
    return plant


def _setup(*overrides: str):
    sc = load_scenario(None, list(overrides))
    model = DeviceModel.from_scenario(sc)
    traj = plan_trajectory(sc, model)
    t = np.linspace(0.0, traj.duration_s, 20001)
    ref = traj.motor_reference(model, t)
    return sc, model, t, ref


def _w(ref) -> np.ndarray:
    """The controller input w along the reference, tracking perfectly (meas = ref)."""
    w = np.zeros((ref.t_s.size, N_W))
    w[:, W_INDEX["theta_meas"]] = ref.theta
    w[:, W_INDEX["omega_meas"]] = ref.dtheta
    w[:, W_INDEX["theta_ref"]] = ref.theta
    w[:, W_INDEX["dtheta_ref"]] = ref.dtheta
    w[:, W_INDEX["ddtheta_ref"]] = ref.ddtheta
    w[:, W_INDEX["dddtheta_ref"]] = ref.dddtheta
    w[:, W_INDEX["load_torque_ref"]] = ref.load_torque
    w[:, W_INDEX["dload_torque_ref"]] = ref.dload_torque
    return w


def _ff_voltage(sc, model, ref, plant: LinearPlant) -> np.ndarray:
    """The command of pid-spec+ff while tracking perfectly: its D row times w (states at 0)."""
    spec = {
        "name": "pid-spec+ff",
        "method": "pid-frequency",
        "feedforward": True,
        "gravity_compensation": True,
    }
    d = design_controller(
        spec, plant, dt_s=1.0 / sc.simulation.controller_rate_hz, u_max_v=model.supply_voltage_v
    )
    return _w(ref) @ d.controller.D[0]


def test_the_hand_model_is_the_reference_the_controller_sees():
    # sanity of the hand formulas: the same motion and load torque as the planner's
    _, model, t, ref = _setup(*HEAVY_ARM)
    th, J, _ = _hand_geometry(model, ref.elbow.alpha)
    np.testing.assert_allclose(th, ref.theta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(J * ref.elbow.dalpha, ref.dtheta, rtol=1e-12, atol=1e-12)
    _, C = _exact_inverse(model, t, ref, ref.elbow)
    np.testing.assert_allclose(C, ref.load_torque, rtol=1e-12)


def test_feedforward_with_gravity_compensation_is_the_exact_inverse_with_an_ideal_driver():
    # no driver lag: nothing is approximated, so the row must invert the device exactly
    # (the inertia and damping of the arm counted once; before the fix: 0.11 V off)
    sc, model, t, ref = _setup(*HEAVY_ARM, "device.driver.time_constant_s=0.0")
    u_exact, _ = _exact_inverse(model, t, ref, ref.elbow)
    u_ff = _ff_voltage(sc, model, ref, _design_plant(model))
    assert np.max(np.abs(u_exact)) > 1.0  # a real motion, volts of command
    assert np.max(np.abs(u_ff - u_exact)) < 1e-5


def test_feedforward_with_the_driver_lag_is_the_exact_inverse():
    # with the 0.5 ms driver the exact inverse needs T_drv C' (the load torque's rate),
    # which w now carries (dload_torque_ref): the row must invert the device exactly,
    # driver lag included (the issue's bound: 1e-5 V; with C' linearised at the operating
    # point, before w carried the rate, it was 1.86e-5 V off)
    sc, model, t, ref = _setup(*HEAVY_ARM)
    assert model.driver.time_constant_s == pytest.approx(5e-4)  # the default driver
    plant = _design_plant(model)
    u_exact, _ = _exact_inverse(model, t, ref, ref.elbow)
    u_ff = _ff_voltage(sc, model, ref, plant)
    assert np.max(np.abs(u_exact)) > 1.0
    assert np.max(np.abs(u_ff - u_exact)) < 1e-5
    # the driver's share is worth having: T_drv vpn C' is far above that bound
    m, drv, ld, n = model.motor, model.driver, model.load, model.n_motors
    vpn = m.resistance_ohm / (drv.gain * m.torque_constant_nm_per_a)
    mass, lc, b = ld.mass_kg, ld.com_distance_m, ld.joint_damping_nm_s_per_rad
    ie = mass * ld.gyration_radius_m**2
    g = float(ld.gravity_torque(0.0)) / (mass * lc)
    a, a1, a2, a3 = ref.elbow.alpha, ref.elbow.dalpha, ref.elbow.ddalpha, ref.elbow.dddalpha
    _, J, dJ = _hand_geometry(model, a)
    tau = ie * a2 + b * a1 + mass * g * lc * np.cos(a)
    dC = (ie * a3 + b * a2 - mass * g * lc * np.sin(a) * a1) / (n * J) - tau * dJ * a1 / (n * J * J)
    assert np.max(np.abs(vpn * drv.time_constant_s * dC)) > 2e-5
    # and the rate the planner hands the controller is the hand-computed dC/dt
    np.testing.assert_allclose(ref.dload_torque, dC, rtol=0, atol=1e-9 * np.max(np.abs(dC)))


def test_without_the_arms_share_the_inversion_counts_it_twice():
    # the inversion of the plant as linearised (the arm's inertia and damping inside)
    # plus the reference load torque (the arm's inertia and damping again): the error is
    # volts_per_nm (I_r theta'' + b_r theta') at the operating point, 0.11 V here
    sc, model, t, ref = _setup(*HEAVY_ARM)
    plant = _design_plant(model)
    blind = dataclasses.replace(plant, load_inertia_kg_m2=0.0, load_damping_nm_s_per_rad=0.0)
    u_exact, _ = _exact_inverse(model, t, ref, ref.elbow)
    u_blind = _ff_voltage(sc, model, ref, blind)
    assert 0.1 < np.max(np.abs(u_blind - u_exact)) < 0.13
    # (with the driver lead T_drv d/dt of that share: the gravity row's lead is the
    # exact T_drv C', which holds the arm's share already)
    vpn, td = plant.volts_per_nm, plant.driver_time_constant_s
    i_r, b_r = plant.load_inertia_kg_m2, plant.load_damping_nm_s_per_rad
    twice = vpn * (i_r * (ref.ddtheta + td * ref.dddtheta) + b_r * (ref.dtheta + td * ref.ddtheta))
    np.testing.assert_allclose(
        u_blind - _ff_voltage(sc, model, ref, plant), twice, rtol=0, atol=1e-9
    )


def test_gravity_compensation_needs_a_plant_with_a_load_input():
    generic = LinearPlant(
        A=np.array([[0.0, 1.0], [0.0, -2.0]]),
        B=np.array([[0.0], [3.0]]),
        E=np.zeros((2, 1)),
        C=np.array([[1.0, 0.0]]),
        state_names=("theta", "omega"),
    )
    assert generic.volts_per_nm is None
    with pytest.raises(DesignError, match="gravity compensation needs the plant's volts_per_nm"):
        gravity_compensation_row(generic)
    # model inversion alone needs no load input
    row = feedforward_row(generic, Feedforward(model_inversion=True))
    np.testing.assert_allclose(row[[W_INDEX["ddtheta_ref"], W_INDEX["dtheta_ref"]]], [1 / 3, 2 / 3])


def test_gravity_compensation_alone_on_a_motor_is_the_holding_voltage_plus_the_driver_lead():
    # holding d at rest needs u = d T_m/(k_m I); the driver lead adds T_drv vpn d'
    k_m, t_m, inertia, kl, td = 0.532, 0.0086, 0.01, -0.05, 0.002
    p = motor_plant(
        k_m, t_m, inertia_kg_m2=inertia, load_stiffness_nm_per_rad=kl, driver_time_constant_s=td
    )
    row = gravity_compensation_row(p)
    want = np.zeros(N_W)
    want[W_INDEX["load_torque_ref"]] = t_m / (k_m * inertia)
    want[W_INDEX["dload_torque_ref"]] = td * t_m / (k_m * inertia)
    np.testing.assert_allclose(row, want, rtol=1e-12)
