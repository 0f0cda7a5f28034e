import json
import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest
import scipy.io

from cadel.io import atomic_directory

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "report"
    r = subprocess.run(
        [sys.executable, "-m", "cadel.cli.main", "simulate", "--controllers", "pid-thesis,poles-spec+ff", "--out", str(out)],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stderr
    assert "pid-thesis" in r.stdout and "peak err" in r.stdout
    return out


def test_report_files(report_dir):
    for name in ("pid-thesis", "poles-spec_ff"):
        csv_text = (report_dir / "runs" / f"{name}.csv").read_text().splitlines()
        assert csv_text[0].startswith("t_s,theta_ref_rad,theta_rad,error_motor_rad")
        assert len(csv_text) == 50002
        mat = scipy.io.loadmat(report_dir / "runs" / f"{name}.mat")
        assert mat["theta_rad"].size == 50001
        np.testing.assert_allclose(mat["t_s"].ravel()[-1], 50.0)
    data = json.loads((report_dir / "metrics.json").read_text())
    assert set(data["controllers"]) == {"pid-thesis", "poles-spec+ff"}
    assert data["units"]["peak_error_elbow_deg"]["frame"] == "elbow"
    assert data["controllers"]["pid-thesis"]["stable"] is True
    assert (report_dir / "metrics.csv").read_text().startswith("controller,method,stable,")
    html = (report_dir / "report.html").read_text()
    assert "http://" not in html and "https://" not in html  # self-contained
    assert html.count("data:image/png;base64,") == 2 + 4
    assert "patient.forearm_mass_kg" in html


def test_report_opens_in_headless_chromium_and_every_figure_loads(report_dir, tmp_path):
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing: .ci/run must install it (apt-get install chromium)")
        pytest.skip("needs chromium (apt-get install chromium; .ci/run installs it)")
    r = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'chrome'}", "--virtual-time-budget=10000", "--dump-dom",
         (report_dir / "report.html").as_uri()],
        capture_output=True, text=True, timeout=120,
    )
    m = re.search(r'data-figures="(\d+)" data-figures-loaded="(\d+)"', r.stdout)
    assert m, r.stdout[:500] + r.stderr[-2000:]
    assert int(m.group(1)) == 6 and m.group(1) == m.group(2)


def test_an_interrupted_report_leaves_the_previous_one(tmp_path):
    dest = tmp_path / "out"
    atomic_directory(dest, lambda d: (d / "report.html").write_text("first"))

    def crash(d):
        (d / "report.html").write_text("half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_directory(dest, crash)
    assert (dest / "report.html").read_text() == "first"
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
