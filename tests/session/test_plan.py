"""A session's plan refuses, before any port opens, a controller that the session's own
sampled loop would make unstable (a destabilising gain never reaches the motors).

The sampled loop itself is checked against SciPy in tests/control/test_sampled_stability.py."""

from __future__ import annotations

import pytest

from cadel.config import load_scenario
from cadel.errors import DesignError
from cadel.session import prepare_session


@pytest.mark.parametrize("rate_hz", [100.0, 1000.0])
def test_a_controller_unstable_at_the_session_rate_is_refused(rate_hz):
    sc = load_scenario(overrides=["session.controller=poles-spec", f"session.rate_hz={rate_hz}"])
    if rate_hz == 100.0:
        with pytest.raises(
            DesignError, match=r"session\.rate_hz = 100 Hz has spectral radius 1\.2\d\d"
        ):
            prepare_session(sc)
    else:
        plan = prepare_session(sc)  # at 1 kHz the same specification is sampled-stable
        assert plan.designed.name == "poles-spec"


def test_the_default_session_controller_is_accepted():
    plan = prepare_session(load_scenario())
    assert plan.mode == "pwm" and plan.designed is not None
