"""The cable tension inferred from Present Load against the emulated cables' own tension.

:meth:`DeviceModel.cable_tension_from_load` reads tension from what the servos report
(Present Load, Present Input Voltage, Present Velocity), as the live view plots it.  The
truth here is the emulator's cable force (:attr:`PlantPhysics.cable_tension_n`), taken
at every 1 ms tick, and the emulated forearm is 40 % heavier than the session's model:
an estimate that predicted the tension from the model's arm (rather than reading it from
the registers) would be off by that much.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "hardware"))
from session_helpers import calibrate_emulator, lockstep_rig, short_scenario

from cadel.config import load_scenario
from cadel.hardware.log import read_log
from cadel.model.plant import DeviceModel
from cadel.session import prepare_session, run_session


def test_rest_tension_is_the_inverse_of_present_load_by_hand():
    m = DeviceModel.from_scenario(load_scenario())
    alpha = 0.5
    # at rest the cable holds the arm's share: T = tau_g / (n J R) (errata 5)
    want = float(m.cable_tension(alpha))
    # the register a servo at rest would report, by hand: k_t i / (k_t k_drv V / R_a)
    tau = float(m.motor_load_torque(alpha))
    frac = tau / (m.motor.torque_constant_nm_per_a * m.driver.gain * 12.0 / m.motor.resistance_ohm)
    got = m.cable_tension_from_load([frac, frac], 12.0, 0.0, alpha)
    assert got == pytest.approx([want, want], rel=1e-9)
    # moving: the viscous and Coulomb friction the motor overcomes are not cable tension
    w = 2.0
    moving = m.cable_tension_from_load(frac, 12.0, w, alpha)
    fric = m.motor.friction_nm_s_per_rad * w + m.coulomb_friction_nm
    assert moving == pytest.approx(want - fric / m.geometry.pulley_radius_m, rel=1e-6)


def test_tension_from_the_logged_registers_follows_the_emulated_cables(tmp_path):
    plan = prepare_session(short_scenario("pwm", "pid-thesis"))
    heavy = plan.model.with_load(mass_kg=1.4 * plan.model.load.mass_kg)
    truth: list[tuple[float, float, float]] = []
    with lockstep_rig(plan, model=heavy) as rig:
        phys = rig.emu.physics

        def record(t_s: float, _alpha: float) -> None:
            tn = phys.cable_tension_n
            truth.append((t_s, float(tn[0]), float(tn[1])))

        rig.emu.add_tick_listener(record)
        cal = calibrate_emulator(rig, plan)
        res = run_session(plan, device=rig.bus(), log_path=tmp_path / "t.jsonl", calibration=cal)
    assert res.completed, res.reason
    log = read_log(tmp_path / "t.jsonl")
    c = log.columns
    cyc = c["phase"] == "cycle"
    tt = np.asarray(truth)
    t_rows = c["host_time_s"][cyc]

    def estimate(accel: bool) -> np.ndarray:
        cols = []
        for k in (1, 2):
            # the shaft's acceleration from the reference's (the log holds its speed)
            acc = np.gradient(c["dtheta_ref_rad_s"][cyc], t_rows) if accel else 0.0
            cols.append(
                plan.model.cable_tension_from_load(
                    c[f"load_fraction_{k}"][cyc],
                    c[f"voltage_v_{k}"][cyc],
                    c[f"omega_rad_s_{k}"][cyc],
                    motor_accel_rad_s2=acc,
                )
            )
        return np.column_stack(cols)

    est, quasi_static = estimate(True), estimate(False)
    # the log's time and the emulator's are the same clock in lock-step; the registers
    # are sampled within the period before the row
    true = np.column_stack([np.interp(t_rows, tt[:, 0], tt[:, k]) for k in (1, 2)])
    err = est - true
    rms = float(np.sqrt(np.mean(err**2)))
    mean_true = float(np.mean(true))
    # the heavy arm shows in the estimate: its mean is the truth's, not the model's arm's
    model_mean = float(np.mean(plan.model.cable_tension(c["alpha_rad"][cyc])))
    assert abs(float(np.mean(est)) - mean_true) < 0.05 * mean_true
    assert abs(model_mean - mean_true) > 0.2 * mean_true  # the test can tell them apart
    # tolerance: Present Load's 0.1 % step (0.19 N here), the registers sampled up to a
    # period before the row, and the reference's acceleration for the shaft's (measured
    # 0.57 N RMS of 11.7 N; without the rotor's inertia term 1.0 N)
    step_n = plan.model.stall_torque_nm(12.0) * 1e-3 / plan.model.geometry.pulley_radius_m
    assert rms < max(0.07 * mean_true, 3 * step_n), (rms, mean_true, step_n)
    rms_qs = float(np.sqrt(np.mean((quasi_static - true) ** 2)))
    assert rms < 0.8 * rms_qs  # the inertia term is worth having
    assert math.isfinite(rms)
