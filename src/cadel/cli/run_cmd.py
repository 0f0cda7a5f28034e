"""``cadel run``: a therapy session on the motors (or on the emulator without a port), or an
identification experiment (``--experiment NAME``) through the same session machinery."""

from __future__ import annotations

import math
from pathlib import Path

import click

from cadel.cli.common import console, err_console, load, scenario_options
from cadel.errors import CadelError, ConfigError, SafetyStop


class StopNotConfirmed(CadelError):
    """A servo did not confirm the stop (exit status 3)."""

    exit_code = 3


class SignalStop(CadelError):
    """The session was stopped by a signal; exit 128 + its number, as a shell expects."""

    def __init__(self, name: str) -> None:
        import signal

        super().__init__(f"stopped by {name} (controlled stop done)")
        self.exit_code = 128 + int(getattr(signal, name))


#: The experiments of ``--experiment`` as the help names them (a test checks this list
#: against :data:`cadel.session.experiments.EXPERIMENTS`; the help does not import it).
EXPERIMENT_NAMES = (
    "pwm-steps",
    "pwm-chirp",
    "bam-sin-t2",
    "bam-up-down",
    "bam-multisine",
    "release",
)


@click.command("run")
@scenario_options
@click.option(
    "--port",
    default=None,
    help="Serial port of the servos, e.g. /dev/ttyUSB0 (default: session.port; "
    "none = cadel's emulator).",
)
@click.option(
    "--baud",
    default=None,
    type=int,
    help="Baud rate of the servos (default: session.baud, 1000000).",
)
@click.option(
    "--cycles", default=None, type=int, help="Number of therapy cycles (default: session.cycles)."
)
@click.option(
    "--log",
    "log_path",
    default=None,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Log file (default: session.log_dir/session-<time>-<mode>.jsonl).",
)
@click.option(
    "--fast",
    is_flag=True,
    help="On cadel's emulator only: run as fast as the machine computes instead of in real "
    "time (the result is the same; the emulator runs in lock-step with the session).",
)
@click.option(
    "--emulate-scenario",
    "emulate_scenario",
    default=None,
    type=click.Path(dir_okay=False, path_type=Path),
    help="On cadel's emulator only: the emulated servos carry this scenario file's device, "
    "forearm and [emulator] table instead of SCENARIO's (the session is still planned and "
    "designed from SCENARIO).",
)
@click.option(
    "--emulate-set",
    "emulate_overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="On cadel's emulator only: override a value of the device the emulator carries, "
    "e.g. --emulate-set patient.forearm_mass_kg=2.1 (device.*, patient.*, emulator.*, "
    "simulation.coulomb_friction_nm; repeatable).",
)
@click.option(
    "--experiment",
    "experiment",
    default=None,
    metavar="NAME",
    help="Run an identification experiment instead of the therapy cycle: "
    + ", ".join(EXPERIMENT_NAMES)
    + " ('--experiment list' describes each and its parameters).",
)
@click.option(
    "--experiment-set",
    "experiment_settings",
    multiple=True,
    metavar="KEY=VALUE",
    help="Set a parameter of the --experiment, e.g. --experiment-set amplitudes_v=1,2 "
    "(repeatable; the defaults derive from the scenario).",
)
@click.option(
    "--lsl",
    "publish_lsl",
    is_flag=True,
    help="Publish the session as Lab Streaming Layer streams while it runs: cadel-session "
    "(every logged signal), cadel-events (phases, monitor trips) and cadel-<sensor> for "
    "each [sensors] stream, for LabRecorder (needs pylsl: pip install 'cadel[sensors]').",
)
@click.option(
    "--view",
    "live_view",
    is_flag=True,
    help="Serve the live view while the session runs: a local web page (the URL with its "
    "token is printed) with the elbow angle, tracking error, PWM, cable tension, EMG, each "
    "safety monitor's margin, the phase and the Stop and Torque off buttons (needs pip "
    "install 'cadel[view]'). 'cadel view LOG' replays a log on the same page.",
)
@click.option(
    "--view-host",
    default="127.0.0.1",
    show_default=True,
    help="Address the live view listens on (loopback by default; another address lets the "
    "page be opened from other machines: a warning is printed).",
)
def run(
    scenario: Path | None,
    overrides: tuple[str, ...],
    port: str | None,
    baud: int | None,
    cycles: int | None,
    log_path: Path | None,
    fast: bool,
    emulate_scenario: Path | None,
    emulate_overrides: tuple[str, ...],
    experiment: str | None,
    experiment_settings: tuple[str, ...],
    publish_lsl: bool,
    live_view: bool,
    view_host: str,
) -> None:
    """Run SCENARIO's therapy cycle on the two servos, logged and watched by the safety monitors.

    Establishes the start pose from the calibration ('cadel calibrate'), holds and
    checks it, homes to the motion's start if needed, runs the cycles in the [session]
    mode (pwm, position-stream or profile), shows live progress, returns to the start
    pose and ends with a verified torque off (or hold).  Ctrl-C, SIGTERM and SIGHUP stop
    in a controlled way.  Without a port it runs on cadel's emulator (coupled, wire
    timing) in lock-step with the session, so it works the same on any machine, idle or
    busy (--fast: faster than real time).  Every input is checked, and the log opened,
    before the torque goes on.

    \b
    A different "true" device on the emulator (for identification): --emulate-set
    KEY=VALUE and --emulate-scenario FILE make the emulated servos and forearm differ
    from the model the session is designed with (another forearm mass, motor inertia,
    friction, driver lag, [emulator] gain divisor or encoder offset); the log's header
    records the difference.  Not with --port.

    \b
    Identification experiments (--experiment NAME, '--experiment list' for the list):
    PWM voltage doublets (pwm-steps), a PWM chirp in a low-gain position loop
    (pwm-chirp), BAM's motions streamed at several servo P gains (bam-sin-t2,
    bam-up-down, bam-multisine; one log per gain, -kp<gain> in its name) and a torque-off
    release (release: only on the bench, the built-in 'bench' scenario or
    --set session.patient_attached=false).  Each is
    planned and checked before anything moves (the nominal model predicts what a
    voltage does) and runs with the safety monitors and the log of a session; the log's
    header records the experiment and every parameter.

    \b
    Exit status: 0 completed; 2 a safety stop or a refused start; 3 a servo did not
    confirm the stop (it names the servo); 130 Ctrl-C; 143 SIGTERM; 129 SIGHUP.

    \b
    Example:
      cadel run --set trajectory.segments[0].duration_s=12
      cadel run --fast --cycles 2
      cadel run --fast --emulate-set patient.forearm_mass_kg=2.1
      cadel run my-patient.toml --port /dev/ttyUSB0 --baud 1000000 --cycles 3
      cadel run --fast --experiment pwm-steps --experiment-set amplitudes_v=1,2
      cadel run bench --fast --experiment release
      cadel log show latest
    """
    from cadel.session import prepare_session, session_scenario

    if experiment == "list":
        from cadel.session.experiments import experiment_lines

        for text in experiment_lines():
            console.print(text, markup=False, highlight=False, soft_wrap=True)
        return
    if experiment_settings and experiment is None:
        raise ConfigError(
            "--experiment-set sets a parameter of an --experiment; give --experiment NAME"
        )
    if experiment is not None and cycles is not None:
        raise ConfigError(
            f"--cycles counts therapy cycles, but --experiment {experiment} runs once; drop --cycles"
        )
    sc = session_scenario(load(scenario, overrides), cycles=cycles, port=port, baud=baud)
    if experiment is not None:  # the refusals that need no planning, before anything else
        from cadel.session.experiments import check_request

        check_request(sc, experiment, experiment_settings)
    if sc.session.port and (emulate_scenario is not None or emulate_overrides):
        given = "--emulate-scenario" if emulate_scenario is not None else "--emulate-set"
        raise ConfigError(
            f"{given} changes cadel's emulator, but this session runs on the port "
            f"{sc.session.port!r} (--port or session.port); drop {given} or the port"
        )
    carried = None
    if not sc.session.port:  # cadel's emulator: the device it carries (checked here, early)
        from cadel.session.emulated import emulated_device

        carried = emulated_device(sc, path=emulate_scenario, overrides=emulate_overrides)
    from cadel.cli.warmup import announce_compiling, warm_in_background

    # said before the plan: preparing it runs (and so compiles) the controller's step
    groups = (["emulator"] if not sc.session.port else []) + (
        ["controller"] if sc.session.mode == "pwm" or experiment is not None else []
    )
    announce_compiling(groups, err_console.print)
    if experiment is not None:  # every check before anything is opened, each run's too
        from cadel.session.experiments import plan_experiment

        runs = list(plan_experiment(sc, experiment, experiment_settings).runs)
    else:
        runs = [prepare_session(sc)]  # every check before anything is opened
    if not sc.session.port:
        # for a later 'cadel simulate'; never beside a session on the wall clock (the
        # motors), whose loop it would slow down
        warm_in_background(["simulate"])

    def started(plan, info) -> None:
        exp = plan.experiment
        if exp is not None:
            console.print(
                f"experiment {exp.name}"
                + (f" run {exp.index}/{exp.count} ({exp.label})" if exp.count > 1 else "")
                + f": {exp.summary}; "
                + ", ".join(f"{k} = {v}" for k, v in exp.parameters.items()),
                markup=False,
                highlight=False,
                soft_wrap=True,
            )
        # the emulated patient's sensors read the emulated arm: the emulator then runs in
        # this process (cadel.session.runner)
        proc = "in this process" if plan.scenario.sensors.emulated_sources else "in its own process"
        where = (
            info.port
            if info.kind == "bus"
            else f"{info.port} (cadel emulator {proc}, coupled, wire timing, lock-step"
            f"{', as fast as it computes' if fast else ', real time'})"
        )
        console.print(
            f"{plan.mode} mode, controller {plan.controller_name or '-'}, "
            f"{1 / plan.dt_s:.0f} Hz, on {where}"
        )
        for line in plan.gains.lines() if plan.gains else []:
            console.print(f"  servo PID gains: {line}")
        if not sc.session.patient_attached:
            console.print(
                f"bench: no patient attached (session.patient_attached = false); the load is "
                f"the scenario's [patient], {sc.patient.forearm_mass_kg:g} kg",
                markup=False,
                highlight=False,
            )
        if plan.limits.disabled:
            err_console.print(
                f"[bold yellow]warning:[/] safety monitors disabled on purpose "
                f"(session.safety.disabled_monitors): {', '.join(sorted(plan.limits.disabled))}"
            )
        for w in info.warnings:
            err_console.print(f"[bold yellow]warning:[/] {w}")
        if carried is not None and carried.differs:
            err_console.print(
                f"cadel run: {carried.description}", markup=False, highlight=False, soft_wrap=True
            )

    last = [0.0]

    def line(p) -> str:
        where = (
            f"{p.phase:12s}"
            if experiment is not None
            else f"{p.phase:6s} cycle {p.cycle}/{p.cycles}"
        )
        return (
            f"{where}  t {p.t_s:6.2f}/{p.duration_s:.1f} s  "
            f"error {p.tracking_error_deg:6.2f} deg  supply {p.voltage_v:4.1f} V  "
            f"loop {p.loop_rate_hz:5.0f} Hz"
        )

    paths: list[Path | None] = [log_path]
    if experiment is not None:
        from cadel.hardware.log import check_log_path
        from cadel.session.experiments import run_log_path

        paths = [run_log_path(log_path, r) if log_path is not None else None for r in runs]
        for p in paths:  # every run's log checked before the first run moves anything
            if p is not None:
                check_log_path(p)
    res = None
    for plan, path in zip(runs, paths, strict=True):
        view = _start_view(plan, view_host) if live_view else None
        try:
            res = _run_one(plan, path, started, line, last, fast, carried, publish_lsl, view)
        finally:
            if view is not None:
                view.stop()
        _report(res)
        if not res.completed:
            break
    assert res is not None
    _finish(res)


def _start_view(plan, host: str):
    """The live view of ``plan``'s session, started; its URL printed."""
    try:
        from cadel.view.live import LiveView
    except ImportError as err:
        raise ConfigError("--view needs the view's packages: pip install 'cadel[view]'") from err
    if host not in ("127.0.0.1", "localhost", "::1"):
        err_console.print(
            f"warning: the live view listens on {host}: anyone who can reach it and has the "
            "URL's token can stop the session; keep the token to yourself"
        )
    view = LiveView(plan, host=host).start()
    console.print(f"live view: {view.server.url}", highlight=False, markup=False, soft_wrap=True)
    console.print(
        f"read-only view: {view.server.view_url}", highlight=False, markup=False, soft_wrap=True
    )
    return view


def _run_one(plan, log_path, started, line, last, fast, carried, publish_lsl=False, view=None):
    """One session (a therapy session, or one run of an experiment) with live progress."""
    from cadel.session import run_session

    extra = view.run_session_arguments() if view is not None else {}

    if console.is_terminal:
        from rich.live import Live
        from rich.text import Text

        with Live(Text("starting"), console=console, refresh_per_second=4, transient=False) as live:
            return run_session(
                plan,
                log_path=log_path,
                progress=lambda p: live.update(Text(line(p))),
                on_start=started,
                handle_signals=True,
                emulator_pace=0.0 if fast else 1.0,
                announce=err_console.print,
                emulated_device=carried,
                publish_lsl=publish_lsl,
                **extra,
            )

    def progress(p) -> None:  # piped: one line every 2 s
        if p.t_s - last[0] >= 2.0 or p.t_s < last[0]:
            last[0] = p.t_s
            console.print(line(p), highlight=False, markup=False)

    return run_session(
        plan,
        log_path=log_path,
        progress=progress,
        on_start=started,
        handle_signals=True,
        emulator_pace=0.0 if fast else 1.0,
        announce=err_console.print,
        emulated_device=carried,
        publish_lsl=publish_lsl,
        **extra,
    )


def _report(res) -> None:
    """How a session ended, for the operator."""
    s = res.summary

    def ms(key: str) -> float:
        v = s.get(key)
        return math.nan if v is None else 1e3 * float(v)

    style = "green" if res.completed else "bold red"
    console.print(f"[{style}]{res.reason}[/]")
    stop_style = "" if res.stop.ok else "[bold red]"
    console.print(
        f"{res.periods} periods, loop median {ms('loop_period_median_s'):.2f} ms, "
        f"p99 {ms('loop_period_p99_s'):.2f} ms, peak elbow error "
        f"{s.get('max_tracking_error_elbow_deg', math.nan):.2f} deg; motors: "
        f"{stop_style}{res.stop.summary_line()}{'[/]' if stop_style else ''}"
    )
    for m in res.stop.messages:
        err_console.print(f"[{'bold red' if not res.stop.ok else 'yellow'}]{m}[/]")
    for m in s.get("calibration_problems") or []:
        err_console.print(
            f"[bold yellow]warning:[/] the calibration file was not updated ({m}); "
            "run 'cadel calibrate' before the next session"
        )
    console.print(f"log written to {res.log_path}")


def _finish(res) -> None:
    """The exit status of the session that ended the command."""
    if not res.stop.ok:
        raise StopNotConfirmed(
            f"DANGER: servo {', '.join(map(str, res.stop.failed_ids))} did not confirm the "
            f"{res.stop.behaviour} ({'; '.join(res.stop.messages)}); cut the servos' power"
        )
    if res.violation is not None:
        raise SafetyStop(f"safety stop ({res.violation.monitor}): {res.reason}")
    if res.signal is not None:
        raise SignalStop(res.signal)
    if res.interrupted:
        raise click.exceptions.Abort()
