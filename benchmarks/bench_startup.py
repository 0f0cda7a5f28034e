"""Start-up time of the ``cadel`` command against a bare interpreter, and its compile time.

Runs each command in a fresh process (``python -m cadel ...``, the interpreter of this
script, the ``cadel`` that it imports) and prints, per command, the median over
``--repeat`` runs of its wall time and of its CPU time (user + sys of the process), and
both as a ratio to the named baseline ``python -c pass`` (an interpreter that starts
and exits).  The machine may be shared: CPU time is the steadier figure.

* ``--version``, ``--help``, ``config --help``: parsing only; they import click (and
  rich for the help pages), none of numpy, numba, SciPy, python-control, matplotlib.
* ``config show``: loads and validates the default scenario.
* ``emulate --ids 1,2``: the time until the port line is printed (the process is then
  stopped with Ctrl-C); CPU read from ``/proc`` at that moment.
* with ``--compile``: the compiled (numba) kernels, cold and warm: the on-disk cache
  (``__pycache__/*.nbi``, ``*.nbc`` next to the kernel modules of the imported cadel) is
  removed before ``emulate`` and again before ``simulate``, each run once cold; then
  ``simulate`` once warm (in a temporary folder; cold, it takes tens of seconds on a
  loaded 2-core machine).  The cache of the imported copy is left warm afterwards.

Usage::

    python benchmarks/bench_startup.py [--repeat 5] [--compile]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cadel

PY = sys.executable
SRC = Path(cadel.__file__).resolve().parent
CLK_TCK = os.sysconf("SC_CLK_TCK")


def run(args: list[str], cwd: str) -> tuple[float, float]:
    """Wall and CPU time [s] of one process running to its end."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        [PY, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"{' '.join(args)} failed with status {status}")
    return wall, usage.ru_utime + usage.ru_stime


def run_emulate(cwd: str) -> tuple[float, float]:
    """Wall and CPU time [s] from the start of ``cadel emulate`` to its port line."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    t0 = time.perf_counter()
    # Ctrl-C stops it; a shell's background job would have passed SIGINT on ignored
    proc = subprocess.Popen(
        [PY, "-m", "cadel", "emulate", "--ids", "1,2"],
        cwd=cwd,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        preexec_fn=_default_sigint,
    )
    assert proc.stdout is not None
    line = proc.stdout.readline()
    wall = time.perf_counter() - t0
    with open(f"/proc/{proc.pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime + stime
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        raise SystemExit("cadel emulate did not stop on Ctrl-C within 15 s") from None
    if not line.startswith("/dev/"):
        raise SystemExit(f"cadel emulate printed no port: {line!r}")
    return wall, cpu


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def clear_kernel_cache() -> int:
    """Remove numba's cache files of the imported cadel; return how many."""
    files = [*SRC.rglob("__pycache__/*.nbi"), *SRC.rglob("__pycache__/*.nbc")]
    for f in files:
        f.unlink()
    return len(files)


def row(name: str, wall: list[float], cpu: list[float], base: tuple[float, float] | None) -> None:
    w, c = statistics.median(wall), statistics.median(cpu)
    ratio = f"{w / base[0]:8.1f}x {c / base[1]:8.1f}x" if base else f"{'1.0x':>9} {'1.0x':>9}"
    print(f"{name:34s} {w:8.3f} s {c:8.3f} s {ratio}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per command (median)")
    ap.add_argument(
        "--compile",
        action="store_true",
        help="also time emulate and simulate with the kernel cache cleared, then warm",
    )
    args = ap.parse_args()
    print(f"cadel from {SRC}; {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}")
    print(f"{'command':34s} {'wall':>10} {'cpu':>10} {'wall/base':>9} {'cpu/base':>9}")
    with tempfile.TemporaryDirectory() as tmp:
        commands = [
            ("baseline: python -c pass", ["-c", "pass"]),
            ("cadel --version", ["-m", "cadel", "--version"]),
            ("cadel --help", ["-m", "cadel", "--help"]),
            ("cadel config --help", ["-m", "cadel", "config", "--help"]),
            ("cadel config show", ["-m", "cadel", "config", "show"]),
        ]
        base = None
        for name, cmd in commands:
            times = [run(cmd, tmp) for _ in range(args.repeat)]
            row(name, [t[0] for t in times], [t[1] for t in times], base)
            if base is None:
                base = (
                    statistics.median(t[0] for t in times),
                    statistics.median(t[1] for t in times),
                )
        if args.compile:
            n = clear_kernel_cache()
            print(f"-- kernel cache cleared ({n} files)")
            w, c = run_emulate(tmp)
            row("cadel emulate to port, cold", [w], [c], base)
            clear_kernel_cache()
            w, c = run(["-m", "cadel", "simulate"], tmp)
            row("cadel simulate, cold", [w], [c], base)
            w, c = run(["-m", "cadel", "simulate"], tmp)
            row("cadel simulate, warm", [w], [c], base)
        times = [run_emulate(tmp) for _ in range(args.repeat)]
        row("cadel emulate to port, warm", [t[0] for t in times], [t[1] for t in times], base)


if __name__ == "__main__":
    main()
