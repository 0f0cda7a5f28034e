import math

import matplotlib
import pytest

from cadel.control.analysis import analyse, design_table
from cadel.control.factory import METHODS, design_controller, validate_controller_spec
from cadel.control.pid import THESIS_PID
from cadel.errors import ConfigError
from cadel.model.linear import motor_plant
from cadel.report.design import bode_figure, step_figure

matplotlib.use("Agg")

EXTRA = {
    "servo-poles-explicit": {"poles": [-20, [-30, 5], [-30, -5], "-50", -60]},
    "servo-lqr-explicit": {"q": [100, 1, 1, 1, 1], "r": 0.01},
}


@pytest.mark.parametrize("method", METHODS)
def test_every_method_designs_and_analyses(plant, plant3, method):
    spec = {"name": method, "method": method, **EXTRA.get(method, {})}
    d = design_controller(spec, plant3, dt_s=1e-3, u_max_v=12.0, where="controllers[0]")
    assert d.design_plant.n_states == 2 and d.plant is plant3
    a = analyse(d)
    row = a.row()
    assert set(row) >= {
        "method",
        "gains",
        "poles",
        "gain_margin_db",
        "phase_margin_deg",
        "settling_time_s",
        "overshoot_pct",
        "meets_spec",
        "stable",
    }
    assert row["stable"]


def test_thesis_preset_through_the_factory(plant):
    d = design_controller({"name": "t", "method": "pid-thesis"}, plant, dt_s=1e-3, u_max_v=12.0)
    g = d.pid_gains
    assert (g.kp, g.ki, g.kd) == (THESIS_PID.kp, THESIS_PID.ki, THESIS_PID.kd)
    assert g.derivative_filter.cutoff_rad_s == pytest.approx(
        10 * d.prototype.natural_frequency_rad_s
    )


def test_frequency_design_through_the_factory_meets_its_margin_on_the_linear_loop(plant):
    d = design_controller({"name": "f", "method": "pid-frequency"}, plant, dt_s=1e-3, u_max_v=12.0)
    m = analyse(d).margins
    assert m.gain_crossover_rad_s == pytest.approx(d.prototype.crossover_thesis_rad_s, rel=1e-5)
    assert m.phase_margin_deg == pytest.approx(math.degrees(d.prototype.phase_margin_rad), abs=1e-3)


def test_pd_gravity_meets_the_specification(plant):
    d = design_controller({"name": "pd", "method": "pd-gravity"}, plant, dt_s=1e-3, u_max_v=12.0)
    a = analyse(d)
    assert a.step.settling_time_s <= 0.15
    assert a.step.overshoot == pytest.approx(
        0.05, abs=2e-3
    )  # a pure P on this plant: the prototype


@pytest.mark.parametrize(
    "spec,msg",
    [
        (
            {"method": "pid-frequency", "overshoot": 1.5},
            r"controllers\[2\]\.overshoot must be in \(0, 1\), got 1\.5",
        ),
        (
            {"method": "pid-frequency", "alpha": -1},
            r"controllers\[2\]\.alpha must be a finite number > 0, got -1",
        ),
        (
            {"method": "pid-frequency", "colour": "red"},
            r"controllers\[2\]\.colour is not a key of method",
        ),
        ({"method": "pid-magic"}, r"controllers\[2\]\.method must be one of"),
        ({"method": "servo-poles-explicit"}, r"controllers\[2\]\.poles is required"),
        (
            {"method": "servo-poles-explicit", "poles": [-1, [-2, 1]]},
            r"controllers\[2\]\.poles\[1\] = .* conjugate",
        ),
        (
            {"method": "servo-poles-explicit", "poles": [1, 2]},
            r"controllers\[2\]\.poles\[0\] must have a finite negative",
        ),
        (
            {"method": "servo-poles-spec", "exosystem": "square"},
            r"controllers\[2\]\.exosystem must be one of",
        ),
        (
            {"method": "servo-poles-spec", "feedforward": "yes"},
            r"controllers\[2\]\.feedforward must be true or false",
        ),
        (
            {"method": "servo-lqr-explicit", "q": [1, 1, 1, 1, 1], "r": 0},
            r"controllers\[2\]\.r must be",
        ),
    ],
)
def test_factory_errors_name_the_field(plant, spec, msg):
    spec = {"name": "c", **spec}
    with pytest.raises(ConfigError, match=msg):
        validate_controller_spec(spec, "controllers[2]")
    with pytest.raises(ConfigError, match=msg):
        design_controller(spec, plant, dt_s=1e-3, u_max_v=12.0, where="controllers[2]")


def test_wrong_pole_count_is_reported_at_design(plant):
    with pytest.raises(ConfigError, match=r"controllers\[1\]\.poles must hold q \+ n = 5"):
        design_controller(
            {"name": "c", "method": "servo-poles-explicit", "poles": [-1, -2, -3]},
            plant,
            dt_s=1e-3,
            u_max_v=12.0,
            where="controllers[1]",
        )


def test_validation_fills_documented_defaults():
    p = validate_controller_spec({"name": "c", "method": "servo-poles-spec"})
    # the typed spec (validate_controller_spec returns a pydantic model, not a dict)
    assert p.settling_time_s == 0.15 and p.overshoot == 0.05
    assert p.exosystem == "constant+sine" and p.exosystem_frequency_rad_s == pytest.approx(
        2 * math.pi / 6
    )
    assert p.observer == "luenberger" and p.feedforward is False
    assert (
        validate_controller_spec({"name": "c", "method": "pd-gravity"}).gravity_compensation is True
    )


def test_unstable_design_is_reported_not_raised(plant):
    d = design_controller({"name": "f", "method": "pid-frequency"}, plant, dt_s=1e-3, u_max_v=12.0)
    slow_driver = motor_plant(0.532, 0.0086, driver_time_constant_s=0.2)
    a = analyse(d, slow_driver)
    assert not a.closed_loop.stable and not a.meets_spec
    assert math.isnan(a.step.settling_time_s)
    rows = design_table([d], slow_driver)
    assert rows[0]["stable"] is False


def test_figures_are_returned(plant):
    d = design_controller(
        {"name": "s", "method": "servo-poles-spec"}, plant, dt_s=1e-3, u_max_v=12.0
    )
    for f in (bode_figure(d), step_figure(d)):
        assert f.axes
        matplotlib.pyplot.close(f)


def test_every_method_has_one_registered_designer():
    from cadel.control.factory import DESIGNERS, designer

    assert list(DESIGNERS) == list(METHODS)
    with pytest.raises(
        ValueError, match="'pid-thesis' already has the designer _design_pid_thesis"
    ):
        designer("pid-thesis")(lambda spec, plant, ctx: None)
    with pytest.raises(ValueError, match="'pid-magic' is not a method"):
        designer("pid-magic")(lambda spec, plant, ctx: None)
    assert list(DESIGNERS) == list(METHODS)


def test_a_typed_spec_is_designed_as_given_and_a_table_is_validated_first(plant):
    from cadel.config.controllers import PidFrequencySpec

    spec = PidFrequencySpec(name="f", method="pid-frequency", structure="pi")
    d = design_controller(spec, plant, dt_s=1e-3, u_max_v=12.0)
    assert d.spec is spec and d.pid_gains.kd == 0.0  # a PI
    t = design_controller(
        {"name": "f", "method": "pid-frequency", "structure": "pi"}, plant, dt_s=1e-3, u_max_v=12.0
    )
    assert t.spec == spec and (t.pid_gains.kp, t.pid_gains.ki) == (d.pid_gains.kp, d.pid_gains.ki)
