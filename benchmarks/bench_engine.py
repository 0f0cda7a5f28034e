"""Benchmark: cadel's simulation engine against python-control, and batch throughput.

Run:  python benchmarks/bench_engine.py [--duration 50] [--reference-duration 5]
          [--baseline-duration 50] [--variants 1000] [--sections sampled,continuous,batch]

1. ``sampled``: the sampled-data closed loop, the engine's normal mode (the 1 kHz
   digital controller, its voltage held (zero-order hold) and the nonlinear device
   plant integrated between samples), simulated by
     * baseline: the way a python-control user simulates a digital controller on a
       nonlinear continuous plant.  python-control cannot interconnect a continuous
       ``nlsys`` with a discrete-time system (``ct.interconnect`` / ``ct.feedback``
       raise ``ValueError: Systems have incompatible timebases``, control 0.10.2), so
       the plant is a ``ct.nlsys`` (its ``derivatives``), the controller is stepped in
       Python at every sample (``ctrl.step``) and the plant is advanced over each
       period by one ``input_output_response`` call (its default solver, RK45 with
       scipy's default tolerances) with the voltage held; over ``--baseline-duration``
       seconds (default the whole cycle, 50 000 samples, a few minutes);
     * cadel:    ``simulate(ctrl, NonlinearPlant(model), traj)`` (the compiled loop),
   both against a tight reference of the same sampled loop (the same per-sample loop
   with ``solve_ivp`` Radau, rtol 1e-10, between the samples) over its first
   ``--reference-duration`` seconds (the start transient, where the errors are largest).
   Printed: wall time of each, the ratio (scaled by simulated time when the baseline
   is shortened), and the peak motor-angle error of each against the reference.
2. ``continuous``: one therapy cycle of the default scenario, the same continuous
   closed loop (the nonlinear device plant + the continuous pid-spec+ff controller
   with saturation and anti-windup) simulated by
     * baseline: python-control's nonlinear ``input_output_response`` (its default
       solver, RK45 with scipy's default tolerances), and
     * cadel:    the engine's continuous-controller option (plant and controller states
       stepped together, the closed loop's linear part exact, the reference a cubic
       over each step; :mod:`cadel.sim.continuous`) at each of ``--continuous-steps``,
       best of three runs each,
   both against a tight ``solve_ivp`` Radau (rtol 1e-10) reference of that loop over
   its first ``--reference-duration`` seconds (the start transient, where the errors
   are largest; Radau at that tolerance needs minutes per 10 s of this loop), each on
   the recorded grid of the step.
   Printed: wall time of each for the whole cycle, the peak motor-angle errors, and
   the ratio at the largest step whose accuracy equals or beats python-control's.
3. ``batch``: the sampled-data loop: wall time of one cycle, and a batch of N
   forearm-mass variants (+-30 %) in one call, against the named baseline "N single
   runs in sequence"; cycle-simulations per second.
"""

from __future__ import annotations

import argparse
import itertools
import os
import time

import control as ct
import numpy as np
from scipy.integrate import solve_ivp

from cadel.config import load_scenario
from cadel.control.base import Measurement, Reference
from cadel.control.factory import design_all
from cadel.model import DeviceModel, NonlinearPlant
from cadel.sim.engine import SimOptions, simulate
from cadel.sim.reference import continuous_closed_loop as closed_loop_rhs
from cadel.trajectory import plan_trajectory

SECTIONS = ("sampled", "continuous", "batch")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--duration",
        type=float,
        default=50.0,
        help="continuous section: simulated time of the python-control baseline [s] "
        "(one cycle: 50)",
    )
    ap.add_argument(
        "--reference-duration",
        type=float,
        default=5.0,
        help="span of the tight Radau references (sampled and continuous sections) "
        "used for the accuracies [s] (default 5)",
    )
    ap.add_argument(
        "--baseline-duration",
        type=float,
        default=None,
        help="simulated time of the sampled section's python-control per-sample loop [s] "
        "(default: the whole cycle, 50 000 samples, a few minutes); when shorter, the "
        "printed ratio is scaled by simulated time",
    )
    ap.add_argument("--variants", type=int, default=1000, help="batch size of the throughput test")
    ap.add_argument(
        "--continuous-steps",
        type=lambda v: [float(x) for x in v.split(",")],
        default=[1.0, 2.0, 5.0, 10.0],
        help="continuous section: steps of cadel's continuous option [ms], multiples of the "
        "1 ms controller period (default 1,2,5,10)",
    )
    ap.add_argument(
        "--controller", default="pid-spec+ff", help="controller design (default pid-spec+ff)"
    )
    ap.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated sections to run, of {', '.join(SECTIONS)} (default all)",
    )
    args = ap.parse_args()
    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [s for s in sections if s not in SECTIONS]
    if bad or not sections:
        ap.error(f"--sections: unknown {bad} (choose from {', '.join(SECTIONS)})")

    sc = load_scenario()
    model = DeviceModel.from_scenario(sc)
    traj = plan_trajectory(sc, model)
    d = design_all(sc, model, [args.controller])[0]
    ctrl = d.controller
    plant = NonlinearPlant(model)
    print(
        f"controller: {d.name} ({d.method}), {plant.n_states} plant + {ctrl.n_states} controller states, "
        f"cycle {traj.duration_s:g} s, {os.cpu_count()} cores, python-control {ct.__version__}"
    )
    first = True
    for name in SECTIONS:
        if name in sections:
            if not first:
                print()
            first = False
            {"sampled": sampled_section, "continuous": continuous_section, "batch": batch_section}[
                name
            ](args, model, traj, d, plant)


def sampled_section(
    args: argparse.Namespace, model: DeviceModel, traj, d, plant: NonlinearPlant
) -> None:
    """The sampled-data loop: python-control per-sample loop vs cadel, vs a Radau per-sample loop."""
    ctrl = d.controller
    dt = ctrl.dt_s
    T_bl = (
        traj.duration_s
        if args.baseline_duration is None
        else min(args.baseline_duration, traj.duration_s)
    )
    T_ref = min(args.reference_duration, T_bl)
    n_bl = int(round(T_bl / dt))
    n_ref = int(round(T_ref / dt))
    nm, i_om = plant.n_motors, plant.state_names.index("omega")
    x0 = plant.initial_state(1, elbow_angle_rad=traj.start_angle_rad)[0]
    print(
        f"sampled-data loop: {1 / dt:g} Hz digital controller, zero-order hold, plant integrated between samples"
    )

    def measure(x: np.ndarray) -> Measurement:
        return Measurement(np.array([x[0]]), np.array([x[i_om]]) if ctrl.uses_velocity else None)

    def reference_at(t: np.ndarray):
        ref = traj.motor_reference(model, t)
        cols = (ref.theta, ref.dtheta, ref.ddtheta, ref.dddtheta, ref.load_torque, ref.dload_torque)
        return [Reference(*(a[k : k + 1] for a in cols)) for k in range(len(t))]

    # --- tight reference: the same per-sample loop, Radau between the samples ------------
    def rhs(_t: float, y: np.ndarray, uu: np.ndarray) -> np.ndarray:
        return plant.derivatives(y[None, :], uu)[0]

    t0 = time.perf_counter()
    refs = reference_at(np.arange(n_ref) * dt)
    ctrl.reset(1)
    x, nfev = x0.copy(), 0
    theta_ref = np.empty(n_ref + 1)
    theta_ref[0] = x[0]
    for k in range(n_ref):
        u = float(ctrl.step(measure(x), refs[k])[0])
        sol = solve_ivp(
            rhs, (0.0, dt), x, method="Radau", rtol=1e-10, atol=1e-12, args=(np.full((1, nm), u),)
        )
        x = sol.y[:, -1]
        nfev += sol.nfev
        theta_ref[k + 1] = x[0]
    t_ref = time.perf_counter() - t0
    print(
        f"reference  per-sample loop, solve_ivp Radau rtol 1e-10 over the first {T_ref:g} s: "
        f"{t_ref:8.2f} s ({nfev} evaluations)"
    )

    # --- baseline: python-control, controller stepped in Python, one input_output_response per sample
    # python-control cannot close this loop in one call: with control 0.10.2,
    # ct.interconnect([ct.nlsys(...continuous...), ct.ss(..., dt=0.001)], ...) (and ct.feedback)
    # raise "ValueError: Systems have incompatible timebases".  So the controller runs here in
    # Python and each period is one input_output_response call with the voltage held (ZOH).
    nev = [0]

    def updfcn(t: float, x: np.ndarray, u: np.ndarray, params: dict) -> np.ndarray:
        nev[0] += 1
        return plant.derivatives(x[None, :], u[None, :])[0]

    sys = ct.nlsys(updfcn, None, inputs=nm, states=plant.n_states, name="cadel-plant")
    t0 = time.perf_counter()
    refs = reference_at(np.arange(n_bl) * dt)
    ctrl.reset(1)
    x = x0.copy()
    theta_ct = np.empty(n_bl + 1)
    theta_ct[0] = x[0]
    for k in range(n_bl):
        u = float(ctrl.step(measure(x), refs[k])[0])
        resp = ct.input_output_response(sys, T=[0.0, dt], U=np.full((nm, 2), u), X0=x)
        x = resp.states[:, -1]
        theta_ct[k + 1] = x[0]
    t_ct = time.perf_counter() - t0
    err_ct = float(np.max(np.abs(theta_ct[: n_ref + 1] - theta_ref)))
    print(
        f"baseline   python-control, sampled-data loop ({n_bl} input_output_response calls, default solver, "
        f"{T_bl:g} s): {t_ct:8.3f} s, peak error {err_ct:.3e} rad"
    )
    print(
        f"           ({1e3 * t_ct / n_bl:.2f} ms and {nev[0] / n_bl:.1f} plant evaluations per sample)"
    )

    # --- cadel engine, the normal sampled-data mode -----------------------------------------
    simulate(ctrl, plant, traj)  # compile / warm
    t_en = min(_timed(lambda: simulate(ctrl, plant, traj)) for _ in range(3))
    res = simulate(ctrl, plant, traj)
    err_en = float(np.max(np.abs(res.signals["theta"][0][: n_ref + 1] - theta_ref)))
    print(
        f"cadel      engine, simulate(ctrl, NonlinearPlant(model), traj) ({traj.duration_s:g} s, best of 3): "
        f"{t_en:8.3f} s, peak error {err_en:.3e} rad"
    )
    if T_bl < traj.duration_s:
        scaled = t_ct / T_bl * traj.duration_s / t_en
        print(
            f"ratio      python-control / cadel wall time = {scaled:8.1f}x  SCALED BY SIMULATED TIME "
            f"(python-control ran {T_bl:g} s, cadel {traj.duration_s:g} s; unscaled {t_ct / t_en:.1f}x)"
        )
    else:
        print(
            f"ratio      python-control / cadel wall time = {t_ct / t_en:8.1f}x "
            f"(both {traj.duration_s:g} s simulated)"
        )
    print(
        f"accuracy   cadel {err_en:.2e} rad vs python-control {err_ct:.2e} rad "
        f"(peak motor-angle error over the first {T_ref:g} s): "
        f"{'equal or better' if err_en <= err_ct else 'WORSE'}"
    )


def continuous_section(
    args: argparse.Namespace, model: DeviceModel, traj, d, plant: NonlinearPlant
) -> None:
    """The continuous loop: python-control input_output_response vs the engine's continuous option."""
    ctrl = d.controller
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
    print(
        f"closed loop: {d.name} ({d.method}), {plant.n_states} plant + {ctrl.n_states} controller states, "
        f"{T:g} s, {os.cpu_count()} cores"
    )

    # --- tight reference ------------------------------------------------------------
    # integrated piece by piece between the trajectory's breakpoints, where the
    # reference's jerk (an input of the feed-forward) jumps
    t0 = time.perf_counter()
    T_ref = min(args.reference_duration, T)
    breaks = sorted({0.0, T_ref, *(p.t_start_s for p in traj.pieces if 0 < p.t_start_s < T_ref)})
    t_grid_ref = t_grid[t_grid <= T_ref + 1e-12]
    theta_ref = np.empty_like(t_grid_ref)
    z, nfev = z0, 0
    for a, b in itertools.pairwise(breaks):
        sel = (t_grid_ref >= a) & (t_grid_ref <= b)
        sol = solve_ivp(
            f, (a, b), z, method="Radau", rtol=1e-10, atol=1e-12, t_eval=t_grid_ref[sel]
        )
        theta_ref[sel] = sol.y[0]
        z = (
            solve_ivp(f, (a, b), z, method="Radau", rtol=1e-10, atol=1e-12).y[:, -1]
            if sol.t[-1] < b
            else sol.y[:, -1]
        )
        nfev += sol.nfev
    t_ref = time.perf_counter() - t0
    n_ref = len(t_grid_ref)
    print(
        f"reference  solve_ivp Radau rtol 1e-10 over the first {T_ref:g} s: {t_ref:8.2f} s ({nfev} evaluations)"
    )

    # --- baseline: python-control input_output_response ----------------------------------
    sysf = ct.nlsys(
        lambda t, x, u, params: f(t, x), None, inputs=0, states=len(z0), name="cadel-loop"
    )
    t0 = time.perf_counter()
    resp = ct.input_output_response(sysf, T=t_grid, U=0, X0=z0)
    t_ct = time.perf_counter() - t0
    err_ct = float(np.max(np.abs(resp.states[0][:n_ref] - theta_ref)))
    print(
        f"baseline   python-control input_output_response (default solver): {t_ct:8.3f} s, "
        f"peak error {err_ct:.3e} rad"
    )

    # --- cadel engine, continuous controller ------------------------------------------------
    # the closed loop's linear part is exact, so the step is set by the accuracy wanted:
    # every step is timed and checked against the reference on its own grid
    print(
        f"cadel      engine, continuous-controller option (exact linear closed loop), "
        f"the whole {traj.duration_s:g} s cycle:"
    )
    best = None
    for step_ms in args.continuous_steps:
        h = step_ms * 1e-3
        every = int(round(h / dt))
        opts = SimOptions(continuous_controller=True, continuous_step_s=h)
        simulate(ctrl, plant, traj, options=opts)  # compile / warm / fit the blocks once
        t_en = min(
            _timed(lambda opts=opts: simulate(ctrl, plant, traj, options=opts)) for _ in range(3)
        )
        res = simulate(ctrl, plant, traj, options=opts)
        n = len(theta_ref[::every])
        err_en = float(np.max(np.abs(res.signals["theta"][0][:n] - theta_ref[::every])))
        err_ct_h = float(np.max(np.abs(resp.states[0][:n_ref][::every] - theta_ref[::every])))
        ratio = t_ct / t_en * (traj.duration_s / T)
        ok = err_en <= err_ct_h
        print(
            f"           step {step_ms:5.2f} ms: {t_en:8.4f} s, peak error {err_en:.3e} rad "
            f"(python-control on the same grid {err_ct_h:.3e}: {'equal or better' if ok else 'WORSE'}); "
            f"ratio {ratio:8.1f}x"
        )
        if ok and (best is None or ratio > best[1]):
            best = (step_ms, ratio, err_en, err_ct_h)
    scaled = (
        ""
        if traj.duration_s <= T
        else f" (scaled to equal simulated time: python-control ran {T:g} s)"
    )
    if best is None:
        print("ratio      no step of cadel's continuous option matched python-control's accuracy")
    else:
        print(
            f"ratio      python-control / cadel wall time = {best[1]:8.1f}x at the largest step with equal or "
            f"better accuracy ({best[0]:g} ms: {best[2]:.2e} vs {best[3]:.2e} rad){scaled}"
        )
    sampled = simulate(ctrl, plant, traj)
    err_sd = float(np.max(np.abs(sampled.signals["theta"][0][:n_ref] - theta_ref)))
    print(
        f"(cadel's 1 kHz sampled-data loop, a different loop, differs from the continuous one by {err_sd:.2e} rad)"
    )


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def batch_section(
    args: argparse.Namespace, model: DeviceModel, traj, d, plant: NonlinearPlant
) -> None:
    """The sampled-data loop's batch throughput against N single runs."""
    ctrl = d.controller
    simulate(ctrl, plant, traj)
    t_one = min(_timed(lambda: simulate(ctrl, plant, traj)) for _ in range(3))
    print(
        f"sampled-data loop (1 kHz digital controller), one {traj.duration_s:g} s cycle: {t_one:.3f} s (best of 3)"
    )
    N = args.variants
    rng = np.random.default_rng(0)
    masses = model.load.mass_kg * rng.uniform(0.7, 1.3, N)
    loads = [model.with_load(mass_kg=float(m)).load for m in masses]
    simulate(
        ctrl, NonlinearPlant(model, loads=loads[:2]), traj, options=SimOptions(record_every=100)
    )
    # a fresh plant each time: its one-time discretisation is part of the work
    times = []
    for _ in range(3):
        bplant = NonlinearPlant(model, loads=loads)
        t0 = time.perf_counter()
        bres = simulate(ctrl, bplant, traj, options=SimOptions(record_every=100))
        times.append(time.perf_counter() - t0)
    t_batch = min(times)
    print(
        f"batch      {N} mass variants in one call (a record every 0.1 s): {t_batch:.3f} s = "
        f"{N / t_batch:.0f} cycle-simulations/s, best of 3 (all three: "
        f"{', '.join(f'{N / t:.0f}' for t in times)}/s; {int(bres.diverged.sum())} diverged)"
    )
    print(
        f"baseline   {N} single runs in sequence (estimated from one): {N * t_one:.1f} s; "
        f"ratio {N * t_one / t_batch:.1f}x"
    )


if __name__ == "__main__":
    main()
