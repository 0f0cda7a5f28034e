"""LinearPlant: its scalar fields are read from (or checked against) its matrices."""

from __future__ import annotations

import control as ct
import numpy as np
import pytest

from cadel.errors import ConfigError
from cadel.model.linear import LinearPlant, motor_plant

K_M, T_M, INERTIA, K_L, T_DRV = 0.532, 0.0086, 0.004, -0.03, 0.002


def _matrices(driver: bool = True) -> dict:
    """The corrected thesis eq. 3.34 (errata 2) with the driver lag of eq. 2.12, by hand."""
    a, b, kl = 1 / T_M, K_M / T_M, K_L / INERTIA
    if driver:
        return {
            "A": np.array([[0.0, 1.0, 0.0], [-kl, -a, b], [0.0, 0.0, -1 / T_DRV]]),
            "B": np.array([[0.0], [0.0], [1 / T_DRV]]),
            "E": np.array([[0.0], [-1 / INERTIA], [0.0]]),
            "C": np.array([[1.0, 0.0, 0.0]]),
            "state_names": ("theta", "omega", "u_drv"),
        }
    return {
        "A": np.array([[0.0, 1.0], [-kl, -a]]),
        "B": np.array([[0.0], [b]]),
        "E": np.array([[0.0], [-1 / INERTIA]]),
        "C": np.array([[1.0, 0.0]]),
        "state_names": ("theta", "omega"),
    }


def test_the_fields_are_read_from_the_matrices():
    p = LinearPlant(**_matrices())
    assert p.gain_rad_per_v_s == pytest.approx(K_M, rel=1e-12)
    assert p.time_constant_s == pytest.approx(T_M, rel=1e-12)
    # holding 1 N*m at rest: 0 = b u - 1/I  ->  u = T_m / (k_m I)
    assert p.volts_per_nm == pytest.approx(T_M / (K_M * INERTIA), rel=1e-12)
    assert p.load_stiffness_nm_per_rad == pytest.approx(K_L, rel=1e-12)
    assert p.driver_time_constant_s == pytest.approx(T_DRV, rel=1e-12)
    assert p.inertia_kg_m2 == pytest.approx(INERTIA, rel=1e-12)
    assert LinearPlant(**_matrices(driver=False)).driver_time_constant_s == 0.0


@pytest.mark.parametrize(
    "field, value",
    [
        ("gain_rad_per_v_s", 0.6),
        ("time_constant_s", 0.01),
        ("volts_per_nm", 1.0),  # the old default of motor_plant, inconsistent with I = 1
        ("load_stiffness_nm_per_rad", 0.0),
        ("driver_time_constant_s", 0.0005),
    ],
)
def test_a_field_that_contradicts_the_matrices_is_refused_by_name(field, value):
    with pytest.raises(
        ConfigError,
        match=rf"linear plant {field} = {value!r} does not match its matrices, which give",
    ):
        LinearPlant(**_matrices(), **{field: value})


def test_consistent_fields_are_accepted():
    p = LinearPlant(
        **_matrices(),
        gain_rad_per_v_s=K_M,
        time_constant_s=T_M,
        volts_per_nm=T_M / (K_M * INERTIA),
        load_stiffness_nm_per_rad=K_L,
        driver_time_constant_s=T_DRV,
    )
    q = motor_plant(
        K_M, T_M, inertia_kg_m2=INERTIA, load_stiffness_nm_per_rad=K_L, driver_time_constant_s=T_DRV
    )
    for name in ("A", "B", "E", "C"):
        np.testing.assert_allclose(getattr(p, name), getattr(q, name), rtol=1e-15)
    assert q.volts_per_nm == pytest.approx(p.volts_per_nm, rel=1e-12)
    with pytest.raises(ConfigError, match=r"linear plant volts_per_nm = 1.0 does not match"):
        motor_plant(K_M, T_M, volts_per_nm=1.0)


def test_a_generic_plant_needs_no_motor_fields_and_refuses_them():
    A = np.array([[-1.0, 2.0, 0.0], [0.0, -3.0, 1.0], [0.5, 0.0, -4.0]])
    kw = {
        "A": A,
        "B": np.array([[0.0], [0.0], [1.0]]),
        "E": np.zeros((3, 1)),
        "C": np.array([[1.0, 0.0, 0.0]]),
        "state_names": ("x1", "x2", "x3"),
    }
    p = LinearPlant(**kw)
    assert p.gain_rad_per_v_s is None and p.time_constant_s is None and p.volts_per_nm is None
    assert p.driver_time_constant_s == 0.0
    with pytest.raises(
        ConfigError,
        match=r"linear plant time_constant_s = 0.01 cannot be checked .*do not start with",
    ):
        LinearPlant(**kw, time_constant_s=0.01)
    with pytest.raises(ConfigError, match="cannot reduce a plant with states"):
        p.reduced()


@pytest.mark.filterwarnings(
    "ignore:System is unstable"
)  # the angle's integrator; modred still applies
def test_reduction_is_the_dc_matched_residualisation():
    # with an armature-current state the back-emf couples the fast state to omega: the
    # reduction must carry it (python-control's modred, matchdc), not drop the state
    ra, la, kt, im, fm = 8.57, 2e-3, 1.07, 2e-3, 0.1
    A = np.array([[0.0, 1.0, 0.0], [0.0, -fm / im, kt / im], [0.0, -kt / la, -ra / la]])
    B = np.array([[0.0], [0.0], [1 / la]])
    E = np.array([[0.0], [-1 / im], [0.0]])
    p = LinearPlant(
        A=A, B=B, E=E, C=np.array([[1.0, 0.0, 0.0]]), state_names=("theta", "omega", "i_a")
    )
    r = p.reduced()
    full = ct.ss(A, np.hstack([B, E]), p.C, np.zeros((1, 2)))
    ref = ct.modred(full, [2], method="matchdc")
    np.testing.assert_allclose(r.A, ref.A, rtol=1e-12)
    np.testing.assert_allclose(np.hstack([r.B, r.E]), ref.B, rtol=1e-12)
    # = the L_a = 0 motor of errata 2: T_m = R_a I/(R_a F_m + k_t^2), k_m = k_t/(R_a F_m + k_t^2)
    assert r.time_constant_s == pytest.approx(ra * im / (ra * fm + kt * kt), rel=1e-12)
    assert r.gain_rad_per_v_s == pytest.approx(kt / (ra * fm + kt * kt), rel=1e-12)
    assert p.volts_per_nm == pytest.approx(ra / kt, rel=1e-12)
    # the driver plant reduces to the plant without driver (unit static gain)
    d = LinearPlant(**_matrices()).reduced()
    q = LinearPlant(**_matrices(driver=False))
    for name in ("A", "B", "E", "C"):
        np.testing.assert_allclose(getattr(d, name), getattr(q, name), rtol=1e-15)


def test_the_load_share_must_fit_inside_the_plant():
    p = motor_plant(
        K_M, T_M, inertia_kg_m2=INERTIA, load_inertia_kg_m2=0.001, load_damping_nm_s_per_rad=0.1
    )
    assert p.reduced().load_inertia_kg_m2 == 0.001
    with pytest.raises(ConfigError, match=r"load_inertia_kg_m2 must be in \[0, 0.004"):
        motor_plant(K_M, T_M, inertia_kg_m2=INERTIA, load_inertia_kg_m2=0.004)
    damping = INERTIA / T_M
    with pytest.raises(ConfigError, match="load_damping_nm_s_per_rad must be in"):
        motor_plant(K_M, T_M, inertia_kg_m2=INERTIA, load_damping_nm_s_per_rad=damping)


def test_the_device_linearisation_is_self_consistent(model):
    # DeviceModel.linearise passes k_m, T_m, volts_per_nm and the inertia separately:
    # they agree with each other (checked at construction) and with the hand values
    p = model.linearise()
    m, drv = model.motor, model.driver
    assert p.volts_per_nm == pytest.approx(
        m.resistance_ohm / (drv.gain * m.torque_constant_nm_per_a), rel=1e-12
    )
    assert p.driver_time_constant_s == drv.time_constant_s


def test_linearise_records_the_arms_share(model):
    # the arm reflected to one motor at the operating point: I_e/(n J^2), b/(n J^2)
    a0 = model.geometry.zero_elbow_angle_rad
    J = float(model.geometry.motor_angle_derivatives(a0)[1])
    ld, n = model.load, model.n_motors
    p = model.linearise()
    assert p.load_inertia_kg_m2 == pytest.approx(
        ld.mass_kg * ld.gyration_radius_m**2 / (n * J * J), rel=1e-12
    )
    assert p.load_damping_nm_s_per_rad == pytest.approx(
        ld.joint_damping_nm_s_per_rad / (n * J * J), rel=1e-12
    )
