"""``cadel emulate``: help text with an example, and a running emulator the SDK can ping."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

from click.testing import CliRunner
from dynamixel_sdk import PacketHandler, PortHandler

from cadel.cli.main import cli


def test_help_has_an_example():
    out = CliRunner().invoke(cli, ["emulate", "--help"]).output
    assert "Example:" in out and "cadel emulate --ids 1,2" in out


def test_emulate_prints_a_port_the_sdk_can_use():
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cadel.cli.main", "emulate", "--ids", "3,4", "--baud", "1000000"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        port_name = proc.stdout.readline().strip()
        assert port_name.startswith("/dev/pts/")
        port = PortHandler(port_name)
        assert port.setBaudRate(1_000_000)
        assert PacketHandler(2.0).ping(port, 4) == (1060, 0, 0)
        port.closePort()
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0


def test_emulate_says_it_is_preparing_before_the_physics_is_built():
    """A first run compiles the kernels before the port line: the user is told at once.

    stderr is merged into stdout, so the order of the lines is the order of the writes:
    the notice, the port, then the 'emulating ...' line.
    """
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "cadel.cli.main", "emulate", "--ids", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        first = proc.stdout.readline().strip()
        second = proc.stdout.readline().strip()
        assert first.startswith("cadel emulate: preparing") and "compiles its kernels" in first
        assert second.startswith("/dev/pts/")
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0
