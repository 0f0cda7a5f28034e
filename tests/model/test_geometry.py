import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cadel.errors import ConfigError, GeometryError
from cadel.model import CableGeometry

THESIS = CableGeometry((0.0, 0.15), 0.25, 0.0, 0.008, 0.0)


def test_thesis_form_of_length_and_jacobian():
    # eqs 2.1-2.2 with A = (0, M): l = sqrt(L^2 + M^2 - 2 L M sin a); errata 5: dl/da = -L M cos a / l
    a = np.linspace(-1.2, 1.2, 101)
    L, M = 0.25, 0.15
    l_ref = np.sqrt(L**2 + M**2 - 2 * L * M * np.sin(a))
    np.testing.assert_allclose(THESIS.cable_length(a), l_ref, rtol=1e-14)
    np.testing.assert_allclose(THESIS.jacobian(a), -L * M * np.cos(a) / l_ref, rtol=1e-12)


@pytest.mark.parametrize(
    "geo",
    [
        THESIS,
        CableGeometry((0.02, 0.12), 0.27, 0.015, 0.006, math.radians(-10)),
        CableGeometry((-0.03, 0.2), 0.22, -0.01, 0.01, math.radians(20)),
    ],
)
def test_round_trip_over_whole_range_and_jacobian(geo):
    lo, hi = geo.monotone_range_rad
    a = np.linspace(lo + 1e-3, hi - 1e-3, 2001)
    theta = geo.motor_angle(a)
    back = geo.elbow_angle(theta)
    assert np.max(np.abs(back - a)) < 1e-12 * 10  # a few ulps of ~1 rad over the range
    # Jacobian and higher derivatives against central differences
    h = 1e-6
    _l, dl, d2l = geo.cable_length_derivatives(a)
    np.testing.assert_allclose(
        dl, (geo.cable_length(a + h) - geo.cable_length(a - h)) / (2 * h), atol=1e-8
    )
    np.testing.assert_allclose(
        d2l, (geo.jacobian(a + h) - geo.jacobian(a - h)) / (2 * h), atol=1e-6
    )
    _th, J, Ja, Jaa = geo.motor_angle_derivatives(a)
    np.testing.assert_allclose(J, -dl / geo.pulley_radius_m, rtol=1e-12)
    _, Jp, Jap, _ = geo.motor_angle_derivatives(a + h)
    _, Jm, Jam, _ = geo.motor_angle_derivatives(a - h)
    np.testing.assert_allclose(Ja, (Jp - Jm) / (2 * h), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(Jaa, (Jap - Jam) / (2 * h), rtol=1e-5, atol=1e-5)
    assert np.all(J > 0), "winding positive: flexion must increase the motor angle"


@settings(max_examples=200, deadline=None)
@given(st.floats(min_value=-1.5, max_value=1.5))
def test_round_trip_property(alpha):
    back = float(THESIS.elbow_angle(THESIS.motor_angle(alpha)))
    assert abs(back - alpha) < 1e-12


def test_motor_angle_is_zero_at_reference_pose_and_flexion_winds():
    geo = CableGeometry((0.0, 0.15), 0.25, 0.0, 0.008, math.radians(10))
    assert abs(float(geo.motor_angle(math.radians(10)))) < 1e-15
    assert float(geo.motor_angle(math.radians(30))) > 0 > float(geo.motor_angle(math.radians(-30)))


def test_inverse_outside_range_is_a_clear_error():
    with pytest.raises(
        GeometryError, match=r"motor angle must lie in \[.*\] rad for this geometry, got 1000"
    ):
        THESIS.elbow_angle(1000.0)
    with pytest.raises(GeometryError, match="cable length must lie in"):
        THESIS.elbow_angle_from_length(2.0)


def test_bad_geometry_is_refused():
    with pytest.raises(
        ConfigError, match=r"pulley.radius_m must be a finite number > 0, got -0.01"
    ):
        CableGeometry((0.0, 0.15), 0.25, 0.0, -0.01)
    with pytest.raises(ConfigError, match="the patient's range of motion"):
        THESIS.check_range(math.radians(-95), math.radians(60), what="patient's range of motion")
