import subprocess
import sys

import pytest
from click.testing import CliRunner

from cadel.cli.main import cli


def _commands():
    out = []
    for name, cmd in cli.commands.items():
        subs = getattr(cmd, "commands", None)
        if subs:
            out += [(name, s) for s in subs]
        else:
            out.append((name, None))
    return out


@pytest.mark.parametrize("name,sub", _commands())
def test_every_command_has_help_with_an_example(name, sub):
    args = [name] + ([sub] if sub else []) + ["--help"]
    r = CliRunner().invoke(cli, args)
    assert r.exit_code == 0, r.output
    assert "Example" in r.output and "cadel " in r.output


def test_plan_writes_figures(tmp_path):
    out = tmp_path / "plan"
    r = subprocess.run([sys.executable, "-m", "cadel.cli.main", "plan", "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "minimum cable tension" in r.stdout
    for name in ("elbow_angle", "motor_angle", "cable_length", "tension"):
        data = (out / f"{name}.png").read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert not list(tmp_path.glob(".plan.partial-*"))


def test_design_prints_a_table_per_controller(tmp_path):
    out = tmp_path / "design"
    r = subprocess.run([sys.executable, "-m", "cadel.cli.main", "design", "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    for name in ("pid-thesis", "poles-thesis", "lqr-thesis", "pid-spec", "poles-spec", "lqr-bryson",
                 "pd-gravity", "pid-spec+ff"):
        assert f"{name}  (" in r.stdout
        assert (out / f"{name}_bode.png").exists() and (out / f"{name}_step.png").exists()
    assert "Kp=11.778 Ki=199.72 Kd=0.17364" in r.stdout
    assert r.stdout.count("phase margin") == 10
    assert r.stdout.count("linear step vs spec") == 10
    pd = r.stdout[r.stdout.index("pd-gravity  ("):]
    pd = pd[: pd.index("└")]
    assert "0.15 s: met" in pd  # the type-1 PD settles within the specification
