"""Benchmark: cadel's simulation engine against python-control, and batch throughput.

Run:  python benchmarks/bench_engine.py [--duration 50] [--reference-duration 5] [--variants 1000]

1. One therapy cycle of the default scenario, the same continuous closed loop (the
   nonlinear device plant + the continuous pid-spec+ff controller with saturation and
   anti-windup) simulated by
     * baseline: python-control's nonlinear ``input_output_response`` (its default
       solver, RK45 with scipy's default tolerances), and
     * cadel:    the engine's continuous-controller option (plant and controller stepped
       together at 0.1 ms, exact linear part),
   both against a tight ``solve_ivp`` Radau (rtol 1e-10) reference of that loop over
   its first ``--reference-duration`` seconds (the start transient, where the errors
   are largest; Radau at that tolerance needs minutes per 10 s of this loop).
   Printed: wall time of each for the whole cycle, the ratio, and the peak motor-angle
   error of each against the reference.
2. The sampled-data loop (the engine's normal mode, 1 kHz digital controller): wall
   time of one cycle, and a batch of N forearm-mass variants (+-30 %) in one call,
   against the named baseline "N single runs in sequence"; cycle-simulations per second.
"""

from __future__ import annotations

import argparse
import os
import time

import control as ct
import numpy as np
from scipy.integrate import solve_ivp

from cadel.config import load_scenario
from cadel.model import DeviceModel, NonlinearPlant
from cadel.sim.engine import SimOptions, simulate
from cadel.sim.reference import continuous_closed_loop as closed_loop_rhs
from cadel.sim.study import design_all
from cadel.trajectory import plan_trajectory


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=50.0, help="simulated time [s] (one cycle: 50)")
    ap.add_argument("--reference-duration", type=float, default=5.0,
                    help="span of the tight Radau reference used for the accuracies [s]")
    ap.add_argument("--variants", type=int, default=1000, help="batch size of the throughput test")
    ap.add_argument("--controller", default="pid-spec+ff")
    args = ap.parse_args()

    sc = load_scenario()
    model = DeviceModel.from_scenario(sc)
    traj = plan_trajectory(sc, model)
    d = design_all(sc, model, [args.controller])[0]
    ctrl = d.controller
    plant = NonlinearPlant(model)
    T = min(args.duration, traj.duration_s)
    dt = ctrl.dt_s
    t_grid = np.arange(int(round(T / dt)) + 1) * dt

    # the planner's exact reference (smooth within each trajectory piece), the same
    # function for the Radau reference and the baseline
    def ref_fn(t: float) -> np.ndarray:
        r = traj.motor_reference(model, np.array([t]))
        return np.array([r.theta[0], r.dtheta[0], r.ddtheta[0], r.dddtheta[0], r.load_torque[0]])

    x0 = plant.initial_state(1, elbow_angle_rad=traj.start_angle_rad)[0]
    z0 = np.concatenate([x0, np.zeros(ctrl.n_states)])
    f = closed_loop_rhs(plant, ctrl, ref_fn)
    print(f"closed loop: {d.name} ({d.method}), {plant.n_states} plant + {ctrl.n_states} controller states, "
          f"{T:g} s, {os.cpu_count()} cores")

    # --- tight reference ------------------------------------------------------------
    # integrated piece by piece between the trajectory's breakpoints, where the
    # reference's jerk (an input of the feed-forward) jumps
    t0 = time.perf_counter()
    T_ref = min(args.reference_duration, T)
    breaks = sorted({0.0, T_ref, *(p.t_start_s for p in traj.pieces if 0 < p.t_start_s < T_ref)})
    t_grid_ref = t_grid[t_grid <= T_ref + 1e-12]
    theta_ref = np.empty_like(t_grid_ref)
    z, nfev = z0, 0
    for a, b in zip(breaks[:-1], breaks[1:]):
        sel = (t_grid_ref >= a) & (t_grid_ref <= b)
        sol = solve_ivp(f, (a, b), z, method="Radau", rtol=1e-10, atol=1e-12, t_eval=t_grid_ref[sel])
        theta_ref[sel] = sol.y[0]
        z = solve_ivp(f, (a, b), z, method="Radau", rtol=1e-10, atol=1e-12).y[:, -1] if sol.t[-1] < b else sol.y[:, -1]
        nfev += sol.nfev
    t_ref = time.perf_counter() - t0
    n_ref = len(t_grid_ref)
    print(f"reference  solve_ivp Radau rtol 1e-10 over the first {T_ref:g} s: {t_ref:8.2f} s ({nfev} evaluations)")

    # --- baseline: python-control input_output_response ----------------------------------
    sysf = ct.nlsys(lambda t, x, u, params: f(t, x), None, inputs=0, states=len(z0), name="cadel-loop")
    t0 = time.perf_counter()
    resp = ct.input_output_response(sysf, T=t_grid, U=0, X0=z0)
    t_ct = time.perf_counter() - t0
    err_ct = float(np.max(np.abs(resp.states[0][:n_ref] - theta_ref)))
    print(f"baseline   python-control input_output_response (default solver): {t_ct:8.3f} s, "
          f"peak error {err_ct:.3e} rad")

    # --- cadel engine, continuous controller ------------------------------------------------
    opts = SimOptions(plant_substeps=10, continuous_controller=True)
    short = traj if T >= traj.duration_s else None
    simulate(ctrl, plant, traj, options=opts)  # compile / warm
    t0 = time.perf_counter()
    res = simulate(ctrl, plant, traj, options=opts)
    t_en = time.perf_counter() - t0
    err_en = float(np.max(np.abs(res.signals["theta"][0][:n_ref] - theta_ref)))
    print(f"cadel      engine, continuous controller (0.1 ms steps):         {t_en:8.3f} s, "
          f"peak error {err_en:.3e} rad")
    print(f"ratio      python-control / cadel wall time = {t_ct / t_en:8.1f}x "
          f"(for {traj.duration_s:g} s simulated by cadel vs {T:g} s by python-control"
          f"{'' if short else '; scaled to equal time: ' + format(t_ct / t_en * traj.duration_s / T, '.1f') + 'x'})")
    sampled = simulate(ctrl, plant, traj)
    err_sd = float(np.max(np.abs(sampled.signals["theta"][0][:n_ref] - theta_ref)))
    print(f"(cadel's 1 kHz sampled-data loop, a different loop, differs from the continuous one by {err_sd:.2e} rad)")
    print(f"accuracy   cadel {err_en:.2e} rad vs python-control {err_ct:.2e} rad: "
          f"{'equal or better' if err_en <= err_ct else 'WORSE'}")

    # --- the sampled-data loop and batch throughput --------------------------------------
    simulate(ctrl, plant, traj)
    t0 = time.perf_counter()
    simulate(ctrl, plant, traj)
    t_one = time.perf_counter() - t0
    print(f"\nsampled-data loop (1 kHz digital controller), one {traj.duration_s:g} s cycle: {t_one:.3f} s")
    N = args.variants
    rng = np.random.default_rng(0)
    masses = model.load.mass_kg * rng.uniform(0.7, 1.3, N)
    loads = [model.with_load(mass_kg=float(m)).load for m in masses]
    bplant = NonlinearPlant(model, loads=loads)
    simulate(ctrl, NonlinearPlant(model, loads=loads[:2]), traj, options=SimOptions(record_every=100))
    t0 = time.perf_counter()
    bres = simulate(ctrl, bplant, traj, options=SimOptions(record_every=100))
    t_batch = time.perf_counter() - t0
    print(f"batch      {N} mass variants in one call: {t_batch:.3f} s = {N / t_batch:.0f} cycle-simulations/s "
          f"({int(bres.diverged.sum())} diverged)")
    print(f"baseline   {N} single runs in sequence (estimated from one): {N * t_one:.1f} s; "
          f"ratio {N * t_one / t_batch:.1f}x")


if __name__ == "__main__":
    main()
