"""The servo's P gain divisor measured from a position stream (cadel.identify.servo_loop).

The data come from cadel's emulated XL430 firmware told to divide its Position P Gain by
a divisor the estimator is not given (the ``[emulator]`` table's
``position_p_gain_divisor``: 128 as the e-manual says, 256 as BAM measured on an XL330),
driven through the official dynamixel-sdk exactly as a position-stream session drives a
servo: every 10 ms of emulated time read Present Position and Present PWM, then write
the next Goal Position of a sin(t^2) sweep (BAM's ``sin_time_square``).  The estimate
must be the hidden divisor, exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from dynamixel_sdk import port_handler as sdk_port_module
from hardware.hw_helpers import BAUD, open_sdk  # tests/ is on sys.path (its conftest.py)

from cadel.errors import ConfigError
from cadel.hardware import xl430
from cadel.hardware.emulator import Emulator, EmulatorOptions
from cadel.identify.servo_loop import servo_position_gain
from cadel.units import PWM_FULL_SCALE, RAD_PER_TICK, RAD_S_PER_VELOCITY_UNIT

A_OPERATING_MODE, A_TORQUE = 11, 64
A_POS_D, A_POS_I, A_POS_P = 80, 82, 84
A_GOAL_POSITION, A_PRESENT_PWM, A_PRESENT_VELOCITY, A_PRESENT_POSITION = 116, 124, 128, 132
KPP_TABLE = 400
PERIOD_S = 0.01


def _stream(divisor: int, amplitude_ticks: float = 300.0, duration_s: float = 8.0):
    """(goal_rad, present_rad, pwm_duty, speed_rad_s) of a P-only servo streamed a sin(t^2)
    sweep.  The SDK's latency timer is 250 ms as in test_sdk_examples.py (the emulator's
    thread may wait that long on a loaded machine; no packet here is expected to time
    out, so it costs nothing)."""
    opts = EmulatorOptions(
        baud=BAUD, wire_timing=False, lockstep=True, position_p_gain_divisor=divisor
    )
    old, sdk_port_module.LATENCY_TIMER = sdk_port_module.LATENCY_TIMER, 250
    try:
        return _stream_on(opts, amplitude_ticks, duration_s)
    finally:
        sdk_port_module.LATENCY_TIMER = old


def _stream_on(opts: EmulatorOptions, amplitude_ticks: float, duration_s: float):
    with Emulator([1], options=opts) as emu:
        sdk = open_sdk(emu)
        p0 = sdk.r(1, A_PRESENT_POSITION, 4, signed=True)
        assert sdk.w1(1, A_OPERATING_MODE, int(xl430.OperatingMode.EXTENDED_POSITION))[0] == 0
        for addr, value in ((A_POS_D, 0), (A_POS_I, 0), (A_POS_P, KPP_TABLE)):
            assert sdk.w2(1, addr, value)[0] == 0
        assert sdk.w1(1, A_TORQUE, 1)[0] == 0
        goal, pres, pwm, vel = [], [], [], []
        n = int(round(duration_s / PERIOD_S))
        for k in range(n):
            pres.append(sdk.r(1, A_PRESENT_POSITION, 4, signed=True) - p0)
            pwm.append(sdk.r(1, A_PRESENT_PWM, 2, signed=True))
            vel.append(sdk.r(1, A_PRESENT_VELOCITY, 4, signed=True))
            t = k * PERIOD_S
            g = int(round(amplitude_ticks * math.sin(1.5 * t * t)))
            assert sdk.w4(1, A_GOAL_POSITION, p0 + g)[0] == 0
            goal.append(g)
            emu.advance_to(emu.time_s + PERIOD_S)
        assert emu.error is None
    return (
        np.array(goal) * RAD_PER_TICK,
        np.array(pres) * RAD_PER_TICK,
        np.array(pwm) / PWM_FULL_SCALE,
        np.array(vel) * RAD_S_PER_VELOCITY_UNIT,
    )


@pytest.fixture(scope="module", params=[128, 256])
def stream(request):
    return request.param, _stream(request.param)


def test_the_hidden_divisor_is_found_exactly(stream):
    divisor, (goal, pres, pwm, vel) = stream
    fit = servo_position_gain(goal, pres, pwm, KPP_TABLE, present_speed_rad_s=vel)
    assert fit.divisor_exact == divisor, fit
    # the estimate itself: within 1 % and within 4 of its own standard errors
    assert fit.divisor == pytest.approx(divisor, rel=1e-2)
    assert abs(fit.divisor - divisor) < 4 * fit.divisor_stderr
    assert fit.divisor_stderr < 0.005 * divisor
    # a period reads, then writes: the goal in effect at a read is the previous row's
    assert fit.goal_lag_periods == 1
    # the law's residual is the rounding of Present PWM to a whole count (RMS 1/sqrt(12))
    # the law's residual: the rounding of Present PWM and of the position of the tick
    # before the read to whole counts and ticks (about g/2 for a gain g = 400/divisor)
    assert fit.residual_rms_counts < 1.5 * KPP_TABLE / divisor
    assert fit.n_used > 100 and fit.emanual_divisor == 128
    assert not [w for w in fit.warnings if "not a power of two" in w]
    # cadel's emulated firmware computes the PWM from the position at the start of the
    # tick and updates Present Position after it: one tick
    assert fit.position_lag_ticks == pytest.approx(1.0, abs=0.5)


def test_without_the_speed_the_estimate_is_biased_beyond_its_standard_error(stream):
    """Fitted on the position read alone, a moving servo's PWM looks larger than the gain
    times the read error (it came from the position a tick earlier): the estimate is low
    by far more than its standard error claims, and a warning says the speed is missing.
    (The power of two is still the right one: the bias is about 1.5 % here.)"""
    divisor, (goal, pres, pwm, _) = stream
    fit = servo_position_gain(goal, pres, pwm, KPP_TABLE)
    assert fit.position_lag_ticks is None
    assert fit.divisor < divisor and divisor - fit.divisor > 10 * fit.divisor_stderr
    assert [w for w in fit.warnings if "without the speed" in w]


def test_a_wrong_gain_table_value_gives_another_divisor_not_a_false_power_of_two(stream):
    """Told the table held 10 % more than was written, the ratio is 10 % off (no rounding
    hides it)."""
    divisor, (goal, pres, pwm, vel) = stream
    fit = servo_position_gain(goal, pres, pwm, int(KPP_TABLE * 1.1), present_speed_rad_s=vel)
    assert fit.divisor == pytest.approx(1.1 * divisor, rel=1e-2)
    assert fit.divisor_exact is None
    assert [w for w in fit.warnings if "is not a power of two" in w]


def test_too_little_motion_is_refused_with_a_reason():
    goal, pres, pwm, vel = _stream(128, amplitude_ticks=2.0, duration_s=1.0)
    with pytest.raises(ConfigError, match=r"P gain cannot be measured: \d+ rows .* 20 needed"):
        servo_position_gain(goal, pres, pwm, KPP_TABLE, present_speed_rad_s=vel)


def test_angles_and_pwm_in_different_frames_are_refused(stream):
    _, (goal, pres, pwm, _vel) = stream
    with pytest.raises(ConfigError, match="not in the same frame"):
        servo_position_gain(goal, pres, -pwm, KPP_TABLE)


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"i_gain_table": 10}, "i_gain_table must be 0 to measure the P gain from a log, got 10"),
        ({"d_gain_table": 5}, "d_gain_table must be 0"),
        ({"pwm_cap_duty": 0.0}, r"pwm_cap_duty must be in \(0, 1\], got 0.0"),
    ],
)
def test_bad_arguments_name_the_field(kwargs, message):
    z = np.zeros(50)
    with pytest.raises(ConfigError, match=message):
        servo_position_gain(z, z, z, KPP_TABLE, **kwargs)


def test_bad_arrays_name_the_field():
    with pytest.raises(ConfigError, match="present_rad must hold 50 values, got 49"):
        servo_position_gain(np.zeros(50), np.zeros(49), np.zeros(50), KPP_TABLE)
    bad = np.zeros(50)
    bad[7] = np.nan
    with pytest.raises(ConfigError, match="present_pwm_duty must hold finite numbers, got nan"):
        servo_position_gain(np.zeros(50), np.zeros(50), bad, KPP_TABLE)
    with pytest.raises(ConfigError, match="p_gain_table must be a control-table gain > 0"):
        servo_position_gain(np.zeros(50), np.zeros(50), np.zeros(50), 0)


# ----------------------------------------------------------------- from a session's log
@pytest.fixture(scope="module")
def bam_log(tmp_path_factory):
    """The bam-sin-t2 experiment (one gain, KPP(TBL) = 171, I = D = 0) on the coupled
    emulated device whose firmware divides its P gain by 256."""
    from cadel.config import load_scenario
    from cadel.session.emulated import emulated_device
    from cadel.session.experiments import plan_experiment, run_experiment

    sc = load_scenario(overrides=["session.stop_duration_s=0.05"])
    dev = emulated_device(sc, overrides=["emulator.position_p_gain_divisor=256"])
    plan = plan_experiment(sc, "bam-sin-t2", ["kp_table=171", "duration_s=6"])
    (res,) = run_experiment(
        plan,
        log_path=tmp_path_factory.mktemp("bam") / "bam.jsonl",
        emulator_pace=0.0,
        emulator_in_process=True,
        emulated_device=dev,
    )
    assert res.completed, res.reason
    return res.log_path


def test_each_servos_divisor_is_measured_from_an_experiment_log(bam_log):
    from cadel.identify.logdata import load_logs
    from cadel.identify.servo_loop import servo_gain_fits

    fits = servo_gain_fits(load_logs([bam_log])[0])
    assert fits is not None and len(fits) == 2
    for f in fits:
        assert f.divisor_exact == 256 and abs(f.divisor - 256) < 4 * f.divisor_stderr + 0.5


def test_logs_without_a_p_only_servo_loop_measure_nothing(tmp_path):
    """A pwm session, and a position-stream session whose servos run the PID design (I
    and D gains): no P-only law to fit."""
    from hardware import log_damage
    from identify import truth_logs

    from cadel.identify.logdata import load_logs
    from cadel.identify.servo_loop import servo_gain_fits

    pwm = log_damage.real_log(tmp_path / "pwm.jsonl")
    assert servo_gain_fits(load_logs([pwm])[0]) is None
    pid = truth_logs.emulated_log(
        tmp_path / "pid.jsonl", {}, log_damage.SHORT, "session.mode=position-stream"
    )
    lg = load_logs([pid])[0]
    assert lg.mode == "position-stream" and lg.header["gains_table"]["position_i_gain"] > 0
    assert servo_gain_fits(lg) is None


def test_cadel_identify_reports_the_divisor_of_a_held_out_experiment(bam_log, tmp_path, capsys):
    """The divisor is measured in every position-stream log, held out or not, and lands
    in the summary and fit.json (the fit itself runs on a pwm log of the same device)."""
    import json

    from hardware import log_damage

    from cadel.cli.main import main

    pwm = log_damage.real_log(tmp_path / "pwm.jsonl")
    out = tmp_path / "id"
    code = main(
        [
            "identify",
            str(pwm),
            "--holdout",
            str(bam_log),
            "--free",
            "patient.forearm_mass_kg",
            "--out",
            str(out),
        ]
    )
    stdout = capsys.readouterr().out
    assert code == 0, stdout
    assert "servo 2 P-gain divisor (bam.jsonl): " in stdout and "-> 256 (e-manual 128)" in stdout
    loops = json.loads((out / "fit.json").read_text())["servo_loop"]
    assert [r["divisor_exact"] for r in loops] == [256, 256]


def test_cadel_identify_fits_a_bam_log_with_the_divisor_it_measured(bam_log, tmp_path, capsys):
    """A position-stream log to fit: its divisor (256) is measured first, the fit replays
    the log through the servo's loop with it, and the calibrated scenario carries it."""
    from cadel.cli.main import main
    from cadel.config import load_scenario

    out = tmp_path / "id"
    code = main(["identify", str(bam_log), "--free", "patient.forearm_mass_kg", "--out", str(out)])
    stdout = capsys.readouterr().out
    assert code == 0, stdout
    text = (out / "calibrated.toml").read_text()
    assert "# measured: the servos' position loop divides KPP(TBL) by 256" in text
    sc = load_scenario(out / "calibrated.toml")
    assert sc.device.servo.position_p_gain_divisor == 256
    # the emulated forearm is the scenario's (1.6 kg): found through the servo's loop
    assert sc.patient.forearm_mass_kg == pytest.approx(1.6, rel=0.02)
    assert "Servo P-gain divisor 256 measured in bam.jsonl" in (out / "report.html").read_text()


def test_a_row_without_a_goal_ends_a_looped_segment(bam_log):
    """A failed Goal Position write (or a stop) logs no command: the servo's loop cannot
    be replayed across it, so no segment spans it and the replay stays finite."""
    import dataclasses

    from cadel.identify.logdata import load_logs
    from cadel.identify.replay import make_segments, replay
    from cadel.model.plant import DeviceModel

    lg = load_logs([bam_log])[0]
    k = int(make_segments([lg], 1.0).start_row[1]) + 30
    cmd = lg.command.copy()
    cmd[k] = np.nan
    broken = dataclasses.replace(lg, command=cmd)
    segs = make_segments([broken], 1.0)
    used = segs.start_row[:, None] + np.arange(-1, segs.length)[None, :]  # rows r-1 .. r+L-1
    assert not np.isin(k, used).any()
    model = DeviceModel.from_scenario(
        broken.scenario.with_overrides(["device.servo.position_p_gain_divisor=256"])
    )
    th, _ = replay(model, segs)
    assert np.isfinite(th).all()


@pytest.mark.parametrize(
    "table, message",
    [
        ({"position_p_gain": "abc"}, "gains_table.position_p_gain must be a table value"),
        ({"position_p_gain": 171, "position_i_gain": -5}, "gains_table.position_i_gain"),
        ({"position_p_gain": True}, "got bool True"),
        ({"position_p_gain": 171.5}, "a whole number 0..16383, got float 171.5"),
        ([171], "gains_table must be a table of servo gains, got list [171]"),
    ],
)
def test_a_malformed_gains_table_is_one_clear_line(bam_log, table, message):
    import dataclasses

    from cadel.errors import ConfigError
    from cadel.identify.logdata import load_logs
    from cadel.identify.replay import make_segments
    from cadel.identify.servo_loop import servo_gain_fits

    lg = load_logs([bam_log])[0]
    bad = dataclasses.replace(lg, header={**lg.header, "gains_table": table})
    for call in (lambda: make_segments([bad], 1.0), lambda: servo_gain_fits(bad)):
        with pytest.raises(ConfigError) as err:
            call()
        assert message in str(err.value) and "\n" not in str(err.value)
        assert "bam.jsonl" in str(err.value)
