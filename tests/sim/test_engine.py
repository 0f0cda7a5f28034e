import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cadel.control.base import Measurement, Reference
from cadel.control.factory import design_all
from cadel.errors import ConfigError
from cadel.model import DeviceModel, NonlinearPlant
from cadel.sim.engine import SimOptions, simulate
from cadel.sim.imperfections import ideal_scenario
from cadel.sim.metrics import run_metrics
from cadel.sim.study import run_scenario
from cadel.trajectory import plan_trajectory
from cadel.units import RAD_PER_TICK

# The independent reference integrator of the sampled loops below: SciPy's DOP853
# (explicit Dormand-Prince 8(5,3)) at rtol 1e-10 on derivatives(), restarted at every
# controller sample.  Over a 1 ms segment the plant is not stiff: Radau at the same
# tolerance gave the same errors to 1e-12 rad (measured on the default scenario,
# with and without Coulomb friction) and took 4-12x longer.
REFERENCE_METHOD = "DOP853"


@pytest.fixture(scope="module")
def ideal_model(scenario) -> DeviceModel:
    """The default device without its dry friction (the default's 0.02 N*m off), for the
    tolerances stated for a smooth plant (the friction's zone adds an error of its own,
    tests/model/test_one_physics.py) and for runs "without imperfections"."""
    return DeviceModel.from_scenario(ideal_scenario(scenario))


@pytest.fixture(scope="module")
def setup(scenario, model):
    traj = plan_trajectory(scenario, model)
    designs = {d.name: d for d in design_all(scenario, model)}
    return traj, designs


def test_engine_agrees_with_a_tight_scipy_reference_of_the_same_sampled_loop(ideal_model, setup):
    # the same sampled-data loop: the plant integrated between samples by DOP853
    # (rtol 1e-10), the controller updated at each sample with the held voltage (without
    # dry friction: the 1e-6 rad is the exact linear part's and ETD2's on a smooth plant)
    model = ideal_model
    traj, designs = setup
    d = designs["pid-thesis"]
    plant = NonlinearPlant(model)
    res = simulate(d.controller, plant, traj)
    n = 1000  # the first second: the start transient, the largest and fastest errors
    t = np.arange(n + 1) * d.controller.dt_s
    ref = traj.motor_reference(model, t)
    ctrl = d.controller
    ctrl.reset(1)
    x = plant.initial_state(1, elbow_angle_rad=traj.start_angle_rad)[0]
    worst = 0.0
    for k in range(n):
        r = Reference(
            *(
                a[k : k + 1]
                for a in (
                    ref.theta,
                    ref.dtheta,
                    ref.ddtheta,
                    ref.dddtheta,
                    ref.load_torque,
                    ref.dload_torque,
                )
            )
        )
        u = ctrl.step(Measurement(np.array([x[0]])), r)
        uu = np.array([[u[0], u[0]]])
        sol = solve_ivp(
            lambda _t, y, uu=uu: plant.derivatives(y[None, :], uu)[0],
            (0.0, ctrl.dt_s),
            x,
            method=REFERENCE_METHOD,
            rtol=1e-10,
            atol=1e-12,
        )
        x = sol.y[:, -1]
        worst = max(worst, abs(x[0] - res.signals["theta"][0, k + 1]))
        assert res.signals["u"][0, k] == pytest.approx(u[0], abs=1e-6)
    assert worst < 1e-6


def test_a_batch_equals_single_runs_bit_for_bit(model, setup):
    traj, designs = setup
    ctrl = designs["poles-spec+ff"].controller
    heavy = model.with_load(mass_kg=2.1).load
    batch = simulate(
        ctrl, NonlinearPlant(model, loads=[model.load, heavy, model.load, model.load]), traj
    )
    one = simulate(ctrl, NonlinearPlant(model), traj)
    one_heavy = simulate(ctrl, NonlinearPlant(model, loads=[heavy]), traj)
    for name, sig in batch.signals.items():
        np.testing.assert_array_equal(sig[0], one.signals[name][0], err_msg=name)
        np.testing.assert_array_equal(sig[2], one.signals[name][0], err_msg=name)
        np.testing.assert_array_equal(sig[1], one_heavy.signals[name][0], err_msg=name)
    assert not np.array_equal(batch.signals["u"][1], batch.signals["u"][0])
    same = simulate(ctrl, NonlinearPlant(model), traj, batch=3)
    np.testing.assert_array_equal(same.signals["theta"][1], one.signals["theta"][0])


def test_a_large_batch_with_imperfections_equals_its_single_run_bit_for_bit(model, setup):
    # 10 rows: one chunk (under 2 x MIN_ROWS_PER_THREAD), so the rows run through the
    # vectorised loops (a vector body and its remainder); a single run takes the
    # row-by-row path.
    # The encoder offset is drawn per row from the seed, so row 0 is the single run.
    traj, designs = setup
    ctrl = designs["lqr-bryson+ff"].controller
    loads = [model.with_load(mass_kg=m).load for m in np.linspace(1.1, 2.1, 10)]
    opts = SimOptions(record_every=10, encoder_quantisation=True, measurement_delay_s=2e-3)
    batch = simulate(ctrl, NonlinearPlant(model, loads=loads), traj, options=opts)
    one = simulate(ctrl, NonlinearPlant(model, loads=loads[:1]), traj, options=opts)
    for name, sig in batch.signals.items():
        np.testing.assert_array_equal(sig[0], one.signals[name][0], err_msg=name)
    assert not np.array_equal(batch.signals["theta"][4], batch.signals["theta"][0])


def test_a_batch_split_over_threads_equals_it_on_one_thread_bit_for_bit(model, setup):
    # 70 rows: two threads of 35 (>= MIN_ROWS_PER_THREAD each) where two cores are, one
    # thread under engine_thread_limit(1); the rows' results do not depend on the split
    from cadel.sim.engine import MIN_ROWS_PER_THREAD, engine_thread_limit, engine_threads

    traj, designs = setup
    ctrl = designs["pid-spec+ff"].controller
    loads = [model.with_load(mass_kg=m).load for m in np.linspace(1.1, 2.1, 70)]
    opts = SimOptions(record_every=50, encoder_quantisation=True, measurement_delay_s=1e-3)
    plant = NonlinearPlant(model, loads=loads)
    split = simulate(ctrl, plant, traj, options=opts)
    with engine_thread_limit(1):
        assert engine_threads() == 1
        one = simulate(ctrl, plant, traj, options=opts)
    assert engine_threads() >= 1
    assert len(loads) >= 2 * MIN_ROWS_PER_THREAD  # the split this test is about
    for name, sig in split.signals.items():
        np.testing.assert_array_equal(sig, one.signals[name], err_msg=name)
    assert not np.array_equal(split.signals["theta"][69], split.signals["theta"][0])


def test_a_large_batch_without_imperfections_equals_single_runs(model, setup):
    traj, designs = setup
    ctrl = designs["pid-spec+ff"].controller
    loads = [model.with_load(mass_kg=m).load for m in np.linspace(1.1, 2.1, 10)]
    batch = simulate(
        ctrl, NonlinearPlant(model, loads=loads), traj, options=SimOptions(record_every=10)
    )
    for i in (0, 4, 9):
        one = simulate(
            ctrl, NonlinearPlant(model, loads=[loads[i]]), traj, options=SimOptions(record_every=10)
        )
        for name, sig in batch.signals.items():
            np.testing.assert_array_equal(sig[i], one.signals[name][0], err_msg=f"row {i} {name}")


def test_plant_substeps_refine_the_same_sampled_loop(ideal_model, setup):
    # the plant integrated in 4 steps per controller period: the same sampled loop,
    # recorded at the samples, within the integration error of one step per period
    # (without dry friction: the 1e-7 rad is a smooth plant's; with friction the engine
    # converges as h^2, tests/model/test_one_physics.py)
    model = ideal_model
    traj, designs = setup
    ctrl = designs["pid-thesis"].controller
    one = simulate(ctrl, NonlinearPlant(model), traj)
    four = simulate(ctrl, NonlinearPlant(model), traj, options=SimOptions(plant_substeps=4))
    assert four.t_s.shape == one.t_s.shape
    np.testing.assert_allclose(four.t_s, one.t_s)
    diff = np.max(np.abs(four.signals["theta"][0] - one.signals["theta"][0]))
    assert 0 < diff < 1e-7


def test_runs_are_deterministic_for_a_seed(model, setup):
    traj, designs = setup
    ctrl = designs["pid-spec"].controller
    opts = SimOptions(encoder_quantisation=True, seed=7)
    a = simulate(ctrl, NonlinearPlant(model), traj, options=opts, batch=2)
    b = simulate(ctrl, NonlinearPlant(model), traj, options=opts, batch=2)
    np.testing.assert_array_equal(a.signals["theta"], b.signals["theta"])
    c = simulate(
        ctrl,
        NonlinearPlant(model),
        traj,
        options=SimOptions(encoder_quantisation=True, seed=8),
        batch=2,
    )
    assert not np.array_equal(a.signals["theta"], c.signals["theta"])


def test_encoder_quantisation_produces_errors_of_the_expected_size(ideal_model, setup):
    # without dry friction: the "clean" run has no imperfection at all, so its tracking
    # error is the controller's alone (well under a tick)
    model = ideal_model
    traj, designs = setup
    ctrl = designs["pid-spec+ff"].controller
    clean = simulate(ctrl, NonlinearPlant(model), traj)
    q = simulate(ctrl, NonlinearPlant(model), traj, options=SimOptions(encoder_quantisation=True))
    meas_err = q.signals["theta_meas"][0] - q.signals["theta"][0]
    # the measurement error is uniform within half a tick: bounded, std = tick / sqrt(12)
    assert np.max(np.abs(meas_err)) <= RAD_PER_TICK / 2 * (1 + 1e-9)
    assert np.std(meas_err) == pytest.approx(RAD_PER_TICK / np.sqrt(12), rel=0.15)
    # the tracking error grows to the order of a tick, no more
    e_clean = np.max(np.abs(clean.error("motor")[0]))
    e_q = np.max(np.abs(q.error("motor")[0]))
    assert e_clean < 0.2 * RAD_PER_TICK < e_q < 3 * RAD_PER_TICK


def test_measurement_delay_shifts_the_measurement(model, setup):
    traj, designs = setup
    ctrl = designs["pid-spec"].controller
    r = simulate(ctrl, NonlinearPlant(model), traj, options=SimOptions(measurement_delay_s=0.003))
    th, meas = r.signals["theta"][0], r.signals["theta_meas"][0]
    np.testing.assert_array_equal(meas[3:], th[:-3])


def test_an_unstable_design_is_reported_not_raised(scenario):
    # the PID designed for a continuous loop at w_gc = 29 rad/s, sampled at 10 Hz: the
    # hold's delay destroys the phase margin and the sampled loop is unstable
    sc = scenario.with_overrides(["simulation.controller_rate_hz=10"])
    _, outcomes = run_scenario(sc, ["pid-spec", "poles-spec+ff"])
    by = {o.designed.name: o for o in outcomes}
    assert by["pid-spec"].metrics["stable"] is False
    assert by["poles-spec+ff"].metrics["stable"] in (True, False)  # reported either way, no crash
    from rich.console import Console

    from cadel.cli.simulate_cmd import metrics_table
    from cadel.report.simulation import metrics_rows

    con = Console(width=160, record=True)
    con.print(metrics_table(metrics_rows(outcomes), "t"))
    assert "UNSTABLE" in con.export_text()


def test_a_saturating_scenario_shows_saturation(scenario):
    sc = scenario.with_overrides(
        [
            "trajectory.segments[0].duration_s=4.0",
            "patient.forearm_mass_kg=2.5",
        ]
    )
    _, outcomes = run_scenario(sc, ["pid-thesis", "pid-spec+ff"])
    for o in outcomes:
        m = o.metrics
        assert m["saturated_fraction"] > 0.01
        assert m["peak_voltage_v"] == pytest.approx(12.0)
        assert m["stable"] is True


def test_anti_windup_and_metrics_in_both_frames(setup, model):
    traj, designs = setup
    r = simulate(designs["pid-thesis"].controller, NonlinearPlant(model), traj)
    m = run_metrics(r)
    # the elbow error is the motor error divided by J = dtheta/dalpha (errata 18)
    J = model.geometry.motor_angle_derivatives(r.reference.elbow.alpha)[1]
    ratio = np.radians(m["peak_error_elbow_deg"]) / m["peak_error_motor_rad"]
    assert 1 / J.max() * 0.8 < ratio < 1 / J.min() * 1.2
    assert m["min_tension_n"] > model.pretension_n and m["slack"] is False
    assert m["cable_length_min_mm"] == pytest.approx(
        1000 * model.geometry.cable_length(np.radians(60)), rel=1e-3
    )


def test_continuous_controller_option_agrees_with_a_tight_radau_reference(ideal_model, setup):
    # the continuous closed loop (plant + continuous pid-spec+ff) by Radau rtol 1e-10,
    # over the start transient, against the option at 1 ms and at 5 ms steps (without dry
    # friction: the tolerances are those of a smooth plant)
    from cadel.sim.reference import continuous_closed_loop as closed_loop_rhs

    model = ideal_model
    traj, designs = setup
    ctrl = designs["pid-spec+ff"].controller
    plant = NonlinearPlant(model)
    T = 0.5

    def ref_fn(t):
        r = traj.motor_reference(model, np.array([t]))
        return np.array(
            [
                r.theta[0],
                r.dtheta[0],
                r.ddtheta[0],
                r.dddtheta[0],
                r.load_torque[0],
                r.dload_torque[0],
            ]
        )

    x0 = plant.initial_state(1, elbow_angle_rad=traj.start_angle_rad)[0]
    z0 = np.concatenate([x0, np.zeros(ctrl.n_states)])
    t = np.arange(int(T / 1e-3) + 1) * 1e-3
    sol = solve_ivp(
        closed_loop_rhs(plant, ctrl, ref_fn),
        (0, T),
        z0,
        method="Radau",
        rtol=1e-10,
        atol=1e-12,
        t_eval=t,
    )
    fine = simulate(ctrl, plant, traj, options=SimOptions(continuous_controller=True))
    err_fine = np.max(np.abs(fine.signals["theta"][0][: len(t)] - sol.y[0]))
    coarse = simulate(
        ctrl, plant, traj, options=SimOptions(continuous_controller=True, continuous_step_s=5e-3)
    )
    np.testing.assert_allclose(coarse.t_s[:3], [0.0, 5e-3, 1e-2])
    err_coarse = np.max(np.abs(coarse.signals["theta"][0][: len(t[::5])] - sol.y[0][::5]))
    sampled = simulate(ctrl, plant, traj)
    err_sampled = np.max(np.abs(sampled.signals["theta"][0][: len(t)] - sol.y[0]))
    # the motion is ~0.1 rad over this span; the 1 kHz sampled loop is another loop
    assert err_fine < 1e-8
    assert err_coarse < 1e-7
    assert err_sampled > 10 * err_fine


def test_continuous_option_batch_equals_single_runs(model, setup):
    traj, designs = setup
    ctrl = designs["poles-spec+ff"].controller
    loads = [model.with_load(mass_kg=m).load for m in np.linspace(1.1, 2.1, 10)]
    opts = SimOptions(continuous_controller=True, continuous_step_s=2e-3, record_every=5)
    batch = simulate(ctrl, NonlinearPlant(model, loads=loads), traj, options=opts)
    for i in (0, 7):
        one = simulate(ctrl, NonlinearPlant(model, loads=[loads[i]]), traj, options=opts)
        for name, sig in batch.signals.items():
            np.testing.assert_array_equal(sig[i], one.signals[name][0], err_msg=f"row {i} {name}")
    assert not batch.diverged.any()


def test_continuous_option_refuses_sampling_imperfections(model, setup):
    traj, designs = setup
    with pytest.raises(ConfigError, match="continuous-controller option"):
        simulate(
            designs["pid-spec"].controller,
            NonlinearPlant(model),
            traj,
            options=SimOptions(continuous_controller=True, encoder_quantisation=True),
        )
    with pytest.raises(ConfigError, match="continuous_step_s"):
        SimOptions(continuous_controller=True, continuous_step_s=-1.0)
