"""The live view's cost to the control loop: period jitter with and without ``--view``.

Issue 16 asks that the live view (``cadel run --view``: a local web server fed by the
session's log, a browser tab drawing the session) leave the loop's timing alone: its 99th
percentile control period within 10 % of the same session without the view.  This
benchmark measures that on the set-up of ``bench_loop_rate.py``: ``cadel emulate --ids 1,2
--baud 1000000 --wire-timing --coupled`` in a subprocess (its own interpreter, as a real
bus is its own hardware), and real-time pwm-mode sessions (controller pid-thesis, the
4.5 s cycle repeated to last ``--seconds``) through :class:`DynamixelBus` at each target
rate, calibrated before each session as that benchmark does.

Per rate, the conditions, alternated (no view, view, no view, view ... ``--repeats``
rounds) so that a drift of the machine's load biases none:

* **no view** (the baseline): the session alone;
* **view**: :class:`~cadel.view.live.LiveView` started and given to the session
  (``run_session_arguments``), and a headless Chromium (Debian's, driven by Playwright
  from this process; the browser's own processes do the drawing) with one tab open on the
  view's URL for the whole session.  The tab's count of rows received is printed;
* **server only** (``--conditions "no view,view,server only"``): the view started and
  given to the session, no tab open: the view's own cost (its server and the page's
  signals, in whichever process :class:`~cadel.view.live.LiveView` runs them) told from
  the browser's (CPU time on the same cores);
* **idle browser**: as "view", the browser started in the scheduler's idle class
  (``chrt --idle 0``, as the view's own process runs): what a lab gets by starting its
  browser so on the session's machine (or by opening the page on another one);
* **cpu-matched** (in the default set): no view, but a busy process (nice 0) taking the
  share of a core the browser's processes took in the round's "view" session (measured
  from /proc): the control that tells the view's design from the machine's cores, as any
  program of that appetite beside the session does the same to the loop.

The browser runs as a therapist's would, without the right to raise its threads'
priority: run by root (as here) Chromium puts its display and I/O threads at nice -8,
above the session and the emulator, which no ordinary user's browser can; the benchmark
then starts it through ``setpriv`` without CAP_SYS_NICE (``--browser-priority root``:
as root launches it).

From each session's log (``loop_period_s`` over the cycle phase, its first period left
out): the achieved rate, the median and 99th-percentile period, the jitter as p99 -
median and as the 99th percentile of ``|period - nominal|``, and the largest period.  Then
per rate and condition the ratios to the baseline of the median and the p99 (per round,
and pooled over the rounds), and whether the pooled p99 is within 10 % of the baseline's.

The emulator and the SDK's busy-waiting receive loop each want a core and Chromium wants
more: on a 2-core machine with other work the figures are noisy; the 1-minute load
average is printed before and after each session.

Usage::

    .venv/bin/python benchmarks/bench_view_jitter.py [--rates 100,500] [--seconds 20]
        [--repeats 2] [--conditions "no view,view,cpu-matched,server only"]
        [--browser-priority root]
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cadel.config import load_scenario
from cadel.hardware.bus import DynamixelBus
from cadel.hardware.calibration import calibrate_bus
from cadel.hardware.emulator import spawn_emulator_process
from cadel.hardware.log import read_log
from cadel.session import prepare_session, run_session

BAUD = 1_000_000
IDS = (1, 2)
#: The SDK's latency timer of the benchmark's buses [ms]: the packet timeout is then
#: 2 x 50 + 2 = 102 ms (default 34 ms), as the real-time tests allow an emulator process
#: on a loaded machine (tests/hardware/session_helpers.py).  It changes nothing in a
#: transaction that is answered; it keeps a late answer from aborting the session's start.
LATENCY_TIMER_MS = 50.0
#: The cycle of bench_loop_rate.py (4.5 s), repeated ``session.cycles`` times.
CYCLE_S = 4.5
SHORT = (
    "trajectory.segments=[{to_deg=20.0, duration_s=2.0, pause_s=0.5},{to_deg=0.0, duration_s=2.0}]"
)
#: The conditions: the baseline; the view with a tab open on it; the view with no tab
#: (its own cost, without the browser's); no view, but a busy process taking the share of
#: a core the browser took in the round's "view" session (the control: what any program
#: of that appetite does to the loop on these cores).
CONDITIONS = ("no view", "view", "server only", "cpu-matched", "idle browser")
#: The issue's target: the p99 period with the view within this fraction of without.
TARGET = 0.10
#: The tab's start-up (its scripts compiled, the first layout) before the session [s].
SETTLE_S = 1.0
#: The page's counter of rows received (set by the page's script).
ROWS_JS = "Number(document.getElementById('phase')?.dataset.rows || 0)"


@dataclass
class Run:
    """One session's timing over its cycle phase."""

    rate_hz: float
    cond: str
    repeat: int
    periods: np.ndarray
    end: str
    page_rows: int | None
    load: tuple[float, float]
    #: The share of a core the browser's processes took ("view"), or the busy process
    #: was set to take ("cpu-matched").
    cpu_share: float | None = None

    @property
    def nominal_s(self) -> float:
        return 1.0 / self.rate_hz

    def stats(self) -> dict[str, float]:
        per = self.periods
        med = float(np.median(per))
        p99 = float(np.percentile(per, 99))
        return {
            "achieved": 1.0 / float(np.mean(per)),
            "median": med,
            "p99": p99,
            "jitter": p99 - med,
            "dev99": float(np.percentile(np.abs(per - self.nominal_s), 99)),
            "max": float(np.max(per)),
        }


def find_chromium() -> str:
    """Debian's Chromium and Playwright, or exit with what is missing."""
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        sys.exit(
            "bench_view_jitter needs playwright (the view's test extra: "
            ".venv/bin/pip install playwright); the browser itself is Debian's chromium"
        )
    path = shutil.which("chromium") or (
        "/usr/bin/chromium" if os.path.exists("/usr/bin/chromium") else None
    )
    if path is None:
        sys.exit("bench_view_jitter needs Debian's chromium (apt-get install chromium)")
    return path


def as_a_user(chromium: str, folder: Path) -> tuple[str, str]:
    """The browser as a therapist's would run: without the right to raise its priority.

    Run by root, Chromium raises its display and I/O threads to nice -8 (CAP_SYS_NICE):
    they then outrank the session's threads and the emulator's process (nice 0), which a
    browser of an ordinary user cannot.  Where this benchmark runs as root, the browser is
    started through ``setpriv`` without CAP_SYS_NICE (RLIMIT_NICE 0: nothing below nice 0).
    Returns the executable to launch and what it is.
    """
    if os.geteuid() != 0:
        return chromium, "run by an ordinary user"
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        return chromium, "run by root with CAP_SYS_NICE (no setpriv): its threads at nice -8"
    wrapper = folder / "chromium-without-sys-nice"
    wrapper.write_text(
        f'#!/bin/sh\nexec {setpriv} --bounding-set -sys_nice --inh-caps -sys_nice {chromium} "$@"\n'
    )
    wrapper.chmod(0o755)
    return str(wrapper), "run by root without CAP_SYS_NICE (setpriv): its threads at nice 0"


def scenario(port: str, rate: float, cycles: int):
    return load_scenario(
        overrides=[
            SHORT,
            "session.mode=pwm",
            "session.controller=pid-thesis",
            f"session.rate_hz={rate}",
            f"session.cycles={cycles}",
            'session.safety.disabled_monitors=["overrun"]',
            f'session.port="{port}"',
        ]
    )


def calibrate(port: str, sc, plan):
    """``cadel calibrate`` on the emulator, the arm at rest (as bench_loop_rate.py)."""
    bus = DynamixelBus(port, BAUD, latency_timer_ms=LATENCY_TIMER_MS)
    bus.open(plan.setup)
    try:
        return calibrate_bus(bus, sc, plan.model, plan.model.geometry.zero_elbow_angle_rad)
    finally:
        bus.close()


def cpu_seconds(name_part: str) -> float:
    """CPU time [s] of this host's processes whose name holds ``name_part``."""
    total = 0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        if name_part in text[text.find("(") + 1 : text.rfind(")")]:
            f = text[text.rfind(")") + 2 :].split()
            total += int(f[11]) + int(f[12])
    return total / os.sysconf("SC_CLK_TCK")


#: A process busy for ``share`` of every 10 ms (nice 0, as a browser's threads).
HOG = (
    "import sys, time\n"
    "d = float(sys.argv[1]) * 0.01\n"
    "while True:\n"
    "    t = time.perf_counter() + d\n"
    "    while time.perf_counter() < t: pass\n"
    "    time.sleep(0.01 - d)\n"
)


def one_session(
    port: str,
    rate: float,
    cycles: int,
    cond: str,
    repeat: int,
    chromium: str,
    log: Path,
    share: float | None = None,
) -> Run:
    """A session at ``rate`` in condition ``cond`` (see :data:`CONDITIONS`); ``share``:
    the busy process's share of a core ("cpu-matched")."""
    import subprocess

    from playwright.sync_api import sync_playwright

    from cadel.view.live import LiveView

    sc = scenario(port, rate, cycles)
    plan = prepare_session(sc)
    cal = calibrate(port, sc, plan)

    def session(**view_arguments):
        return run_session(
            plan,
            device=DynamixelBus(port, BAUD, latency_timer_ms=LATENCY_TIMER_MS),
            log_path=log,
            calibration=cal,
            **view_arguments,
        )

    page_rows = None
    cpu_share = None
    load0 = os.getloadavg()[0]
    if cond == "no view":
        res = session()
    elif cond == "cpu-matched":
        cpu_share = min(max(share or 0.0, 0.01), 0.99)
        hog = subprocess.Popen([sys.executable, "-c", HOG, str(cpu_share)])
        try:
            res = session()
        finally:
            hog.kill()
            hog.wait()
    else:
        lv = LiveView(plan).start()
        try:
            if cond == "server only":
                res = session(**lv.run_session_arguments())
            else:
                exe = chromium
                if cond == "idle browser":
                    exe = str(log.with_suffix(".idle-browser"))
                    Path(exe).write_text(
                        f'#!/bin/sh\nexec {shutil.which("chrt")} --idle 0 {chromium} "$@"\n'
                    )
                    Path(exe).chmod(0o755)
                with sync_playwright() as pw:
                    browser = pw.chromium.launch(executable_path=exe, args=["--no-sandbox"])
                    page = browser.new_page(viewport={"width": 1200, "height": 900})
                    page.goto(lv.server.url)
                    page.wait_for_load_state("load")
                    time.sleep(SETTLE_S)
                    c0, w0 = cpu_seconds("chrom"), time.monotonic()
                    res = session(**lv.run_session_arguments())
                    cpu_share = (cpu_seconds("chrom") - c0) / (time.monotonic() - w0)
                    time.sleep(0.3)  # the last push (every 0.1 s)
                    page_rows = int(page.evaluate(ROWS_JS))
                    browser.close()
        finally:
            lv.stop()
    load1 = os.getloadavg()[0]
    lg = read_log(log)
    per = lg.columns["loop_period_s"][lg.columns["phase"] == "cycle"][1:]
    end = "ok" if res.completed else (res.violation.monitor if res.violation else res.reason)
    if len(per) < 2:
        raise RuntimeError(f"the session logged no cycle phase (it ended: {end})")
    return Run(
        rate, cond, repeat, np.asarray(per, dtype=float), end, page_rows, (load0, load1), cpu_share
    )


def print_run(r: Run) -> None:
    s = r.stats()
    ms = {k: 1e3 * v for k, v in s.items() if k != "achieved"}
    rows = "-" if r.page_rows is None else str(r.page_rows)
    print(
        f"{r.rate_hz:6.0f} {r.cond:>12} {r.repeat:>3} {len(r.periods):>7}"
        f" {s['achieved']:7.1f}Hz {ms['median']:7.3f} {ms['p99']:7.3f} {ms['jitter']:7.3f}"
        f" {ms['dev99']:7.3f} {ms['max']:7.3f} {r.end:>5} {rows:>6}"
        f"   {r.load[0]:4.2f}->{r.load[1]:4.2f}"
        + ("" if r.cpu_share is None else f"   cpu {100 * r.cpu_share:.0f} % of a core"),
        flush=True,
    )


def summarise(rate: float, runs: list[Run]) -> None:
    """The ratios to the baseline, and the verdict against the issue's target."""
    base = [r for r in runs if r.cond == "no view"]
    for cond in dict.fromkeys(r.cond for r in runs if r.cond != "no view"):
        print(f"-- {rate:g} Hz: {cond} / no view")
        other = [r for r in runs if r.cond == cond]
        for b in other:
            a = next((r for r in base if r.repeat == b.repeat), None)
            if a is None:
                continue
            sa, sb = a.stats(), b.stats()
            print(
                f"   repeat {b.repeat}: median {sb['median'] / sa['median']:.3f},"
                f" p99 {sb['p99'] / sa['p99']:.3f}, p99-median {sb['jitter'] / sa['jitter']:.2f},"
                f" p99|dev| {sb['dev99'] / sa['dev99']:.2f}"
            )
        if not base:
            print("   not compared: no baseline session ran")
            continue
        pa = np.concatenate([r.periods for r in base])
        pb = np.concatenate([r.periods for r in other])
        p99a, p99b = np.percentile(pa, 99), np.percentile(pb, 99)
        meda, medb = np.median(pa), np.median(pb)
        ratio = p99b / p99a
        print(
            f"   pooled ({len(pa)} / {len(pb)} periods): median {1e3 * meda:.3f} / "
            f"{1e3 * medb:.3f} ms = {medb / meda:.3f}, p99 {1e3 * p99a:.3f} / {1e3 * p99b:.3f} ms"
            f" = {ratio:.3f}"
        )
        verdict = "within" if ratio <= 1.0 + TARGET else "NOT within"
        print(
            f"   p99 ({cond}) is {verdict} {100 * TARGET:.0f} % of the no-view p99"
            f" ({100 * (ratio - 1):+.1f} %)",
            flush=True,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rates", default="100,500", help="target loop rates [Hz]")
    ap.add_argument(
        "--seconds", type=float, default=20.0, help="the cycle phase of each session [s]"
    )
    ap.add_argument("--repeats", type=int, default=2, help="rounds of the conditions per rate")
    ap.add_argument(
        "--conditions",
        default="no view,view,idle browser,cpu-matched",
        help="comma-separated, run in this order each round: " + ", ".join(CONDITIONS),
    )
    ap.add_argument(
        "--browser-priority",
        choices=("user", "root"),
        default="user",
        help="user: the browser without the right to raise its threads' priority, as a "
        "therapist's (default); root: as root launches it (its threads at nice -8)",
    )
    args = ap.parse_args()
    chromium = find_chromium()
    cycles = max(1, math.ceil(args.seconds / CYCLE_S))
    rates = [float(r) for r in args.rates.split(",")]
    conds = [c.strip() for c in args.conditions.split(",")]
    bad = [c for c in conds if c not in CONDITIONS]
    if "cpu-matched" in conds and (
        "view" not in conds or conds.index("view") > conds.index("cpu-matched")
    ):
        sys.exit("--conditions: cpu-matched takes the share of the round's view: put view first")
    if bad or "no view" not in conds:
        sys.exit(f"--conditions: {bad or 'no view missing'}; choose from {', '.join(CONDITIONS)}")
    with tempfile.TemporaryDirectory(prefix="bench-view-") as tmp:
        what = "run by root with CAP_SYS_NICE: its threads at nice -8"
        if args.browser_priority == "user" or os.geteuid() != 0:
            chromium, what = as_a_user(chromium, Path(tmp))
        emu, port = spawn_emulator_process(IDS, baud=BAUD, wire_timing=True, coupled=True)
        try:
            print(f"emulator on {port}, 2 x XL430 at {BAUD} baud with wire timing")
            print(f"browser: headless {find_chromium()}, {what}")
            print(
                f"sessions: pwm, pid-thesis, {cycles} x {CYCLE_S:g} s cycles;"
                f" {args.repeats} rounds of ({', '.join(conds)}) per rate; {os.cpu_count()} cores,"
                f" load {os.getloadavg()[0]:.2f}"
            )
            print(
                "periods [ms] over the cycle phase; page: the tab's rows received;"
                " load: 1-min average before -> after"
            )
            print(
                f"{'rate':>6} {'condition':>12} {'rep':>3} {'periods':>7} {'achieved':>9} {'median':>7}"
                f" {'p99':>7} {'p99-med':>7} {'p99|dev|':>7} {'max':>7} {'end':>5} {'page':>6}"
                "   load"
            )
            for rate in rates:
                runs: list[Run] = []
                for k in range(1, args.repeats + 1):
                    share = None  # the browser's, in this round's "view" session
                    for i, cond in enumerate(conds):
                        log = Path(tmp) / f"{rate:g}-{k}-{i}.jsonl"
                        try:
                            run = one_session(port, rate, cycles, cond, k, chromium, log, share)
                            if cond == "view":
                                share = run.cpu_share
                        except Exception as err:  # noqa: BLE001 - reported; the others still run
                            print(
                                f"{rate:6.0f} {cond:>12} {k:>3} failed: {type(err).__name__}: {err}"
                            )
                            continue
                        runs.append(run)
                        print_run(run)
                summarise(rate, runs)
        finally:
            emu.send_signal(signal.SIGINT)
            emu.wait(timeout=10)


if __name__ == "__main__":
    main()
