import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cadel.control.specs import Specs, damping_from_overshoot, second_order_spec
from cadel.errors import ConfigError


def test_damping_at_five_percent_is_0690():
    # errata 7: delta = -ln Mp / sqrt(pi^2 + ln^2 Mp)
    assert damping_from_overshoot(0.05) == pytest.approx(0.690, abs=5e-4)


@given(st.floats(1e-4, 0.95))
def test_damping_inverts_the_overshoot_formula(mp):
    d = damping_from_overshoot(mp)
    assert 0 < d < 1
    # thesis eq. 3.4
    assert math.exp(-math.pi * d / math.sqrt(1 - d * d)) == pytest.approx(mp, rel=1e-10)


@given(st.floats(0.01, 10.0), st.floats(1e-3, 0.9))
def test_exact_crossover_and_phase_margin_of_the_prototype(ts, mp):
    s = second_order_spec(Specs(ts, mp))
    d, wn, w = s.damping, s.natural_frequency_rad_s, s.crossover_exact_rad_s
    assert 3.0 / (d * wn) == pytest.approx(ts, rel=1e-12)  # eq. 3.3
    loop = wn**2 / (1j * w * (1j * w + 2 * d * wn))  # prototype open loop of eq. 3.2
    assert abs(loop) == pytest.approx(1.0, rel=1e-10)
    assert math.pi + np.angle(loop) == pytest.approx(s.phase_margin_rad, rel=1e-10)
    assert s.crossover("thesis") == wn


def test_crossover_ratio_at_delta_069():
    s = second_order_spec(Specs(0.15, 0.05))
    assert s.crossover_exact_rad_s / s.natural_frequency_rad_s == pytest.approx(0.655, abs=1e-3)
    assert s.natural_frequency_rad_s == pytest.approx(3 / (0.15 * 0.690), rel=1e-3)


def test_dominant_poles_are_the_prototype_roots():
    s = second_order_spec(Specs(0.3, 0.1))
    d, wn = s.damping, s.natural_frequency_rad_s
    for p in s.dominant_poles:
        assert abs(p * p + 2 * d * wn * p + wn * wn) < 1e-9 * wn * wn
    assert s.dominant_poles[0].imag > 0
    assert s.dominant_poles[0] == np.conj(s.dominant_poles[1])


@pytest.mark.parametrize(
    "ts,mp,field",
    [
        (0.15, 1.5, "overshoot"),
        (0.15, 0.0, "overshoot"),
        (-1.0, 0.05, "settling_time_s"),
        (math.nan, 0.05, "settling_time_s"),
    ],
)
def test_invalid_specs_name_the_field(ts, mp, field):
    with pytest.raises(ConfigError, match=field):
        Specs(ts, mp)
