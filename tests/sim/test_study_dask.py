"""A population study on a Dask LocalCluster, end to end: the same rows as in this
process, a worker killed mid-study, and ``cadel study``'s one-line refusals.

The independent reference of every Dask run is the same study run by the default
executor (the chunks in this process, one after another): the rows must be equal key by
key (``==``, NaN equal to NaN), in the same (controller, patient) order.  The chunk
count of a command's ``summary.json`` is checked against the anchors listed in its own
``results.csv`` (one chunk per anchor group when a group fits in one chunk).

One LocalCluster of two worker processes serves the module (starting one costs
seconds); ``cadel study --dask-local 2`` starts its own, as a user's command does.  The
motion is a short one (4.5 s) so that a study of a dozen patients takes a second.  No
time is asserted: the 120 s limits are safety nets against a hang.
"""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

import pytest
from sim.dask_support import SAFETY_NET_S, within  # tests/ is on sys.path (its conftest.py)

from cadel.cli.main import main
from cadel.config import Scenario, load_scenario
from cadel.sim.executors import DaskExecutor
from cadel.sim.population import Population, sample_population
from cadel.sim.population_study import StudyResult, run_study

#: The longest a step may take before the test counts it as hung [s].

#: A short motion (4.5 s) so that a study of a few patients takes seconds.
SHORT = (
    "trajectory.segments=[{to_deg = 20.0, duration_s = 2.0, pause_s = 0.5}, "
    "{to_deg = 0.0, duration_s = 2.0, pause_s = 0.0}]"
)
NAMES = ("pid-spec", "pid-spec+ff")
PATIENTS = 12
CHUNK_ROWS = 3

# one xdist worker runs every test of this module (and of test_executors.py), so that
# their LocalClusters do not compete (the mark is xdist's: unknown, and harmless, when
# the tests run with -p no:xdist)
with warnings.catch_warnings():
    warnings.simplefilter("ignore", pytest.PytestUnknownMarkWarning)
    pytestmark = pytest.mark.xdist_group("dask")


def same_value(a: Any, b: Any) -> bool:
    """``a == b`` and of one type (a pickled numpy scalar stays one), with NaN equal to
    NaN (a metric the run did not reach or the streamed path does not compute)."""
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(type(a) is type(b) and a == b)


def differences(rows: list[dict[str, Any]], reference: list[dict[str, Any]]) -> list[str]:
    """Where ``rows`` differ from ``reference``: ``"row 3 peak_voltage_v: 1.0 != 2.0"``."""
    if len(rows) != len(reference):
        return [f"{len(rows)} rows != {len(reference)} rows"]
    out = []
    for n, (row, ref) in enumerate(zip(rows, reference, strict=True)):
        if list(row) != list(ref):
            out.append(f"row {n} keys: {sorted(set(row) ^ set(ref))}")
            continue
        out += [
            f"row {n} {key}: {row[key]!r} != {ref[key]!r}"
            for key in ref
            if not same_value(row[key], ref[key])
        ]
    return out


def expected_order(population: Population) -> list[tuple[str, int]]:
    """(controller, patient index) of each row: every patient of each controller in turn."""
    return [(name, p.index) for name in NAMES for p in population.patients]


def err_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


# --- fixtures ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def patients() -> tuple[Scenario, Population]:
    scenario = load_scenario(overrides=[SHORT])
    population = sample_population(scenario, n=PATIENTS, seed=5)
    assert len(population.patients) == PATIENTS  # none refused: every row is simulated
    return scenario, population


def study(patients: tuple[Scenario, Population], **kwargs: Any) -> StudyResult:
    scenario, population = patients
    return run_study(scenario, population=population, names=NAMES, chunk_rows=CHUNK_ROWS, **kwargs)


@pytest.fixture(scope="module")
def local(patients: tuple[Scenario, Population]) -> StudyResult:
    """The reference: the same study on the default executor (this process)."""
    result = study(patients)
    assert result.executor.startswith("local threads")
    assert result.chunks > 2  # several chunks: the order of the results is at stake
    return result


# --- the same rows on Dask --------------------------------------------------------------


def test_a_dask_study_gives_the_local_rows_in_patient_order(
    patients: tuple[Scenario, Population], local: StudyResult, dask_executor: DaskExecutor
) -> None:
    result = within(SAFETY_NET_S, lambda: study(patients, executor=dask_executor))

    assert result.executor == "dask LocalCluster, 2 workers"
    assert result.chunks == local.chunks
    assert [(r["controller"], r["index"]) for r in result.rows] == expected_order(patients[1])
    assert differences(result.rows, local.rows) == []
    assert differences(result.nominal, local.nominal) == []  # run here in both cases


def test_a_worker_killed_mid_study_loses_no_patient(
    patients: tuple[Scenario, Population],
    local: StudyResult,
    dask_executor: DaskExecutor,
    cluster: tuple[DaskExecutor, list[str]],
) -> None:
    _executor, heard = cluster
    client = dask_executor.client
    pids = client.run(os.getpid)
    assert len(pids) == 2
    events_before = len(dask_executor.events)
    killed: list[str] = []
    seen: list[tuple[str, int, int]] = []

    def kill_a_busy_worker_after_the_first_chunk(what: str, done: int, total: int) -> None:
        seen.append((what, done, total))
        if killed:
            return
        # the worker holding the most chunks (running or queued on it) loses them
        busy = sorted(
            ((len(keys), worker) for worker, keys in client.processing().items() if worker in pids),
            reverse=True,
        )
        victim = busy[0][1] if busy and busy[0][0] else next(iter(pids))
        os.kill(pids[victim], signal.SIGKILL)
        killed.append(victim)

    result = within(
        SAFETY_NET_S,
        lambda: study(
            patients, executor=dask_executor, progress=kill_a_busy_worker_after_the_first_chunk
        ),
    )

    assert len(killed) == 1
    assert seen[-1] == ("chunks", result.chunks, result.chunks)
    assert {r["index"] for r in result.rows} == {p.index for p in patients[1].patients}
    assert [(r["controller"], r["index"]) for r in result.rows] == expected_order(patients[1])
    assert differences(result.rows, local.rows) == []
    new_events = dask_executor.events[events_before:]
    assert len(new_events) == 1, new_events
    assert new_events[0].startswith(f"worker {killed[0]} lost; chunk")
    assert new_events[0].endswith("rescheduled")
    assert "\n" not in new_events[0]
    assert heard[-1] == new_events[0]


# --- the command: one line, nothing written ---------------------------------------------

PERCENTILE = "error: --percentile must be a number strictly between 0 and 100"


@pytest.mark.parametrize(
    ("args", "start", "end"),
    [
        pytest.param(["--percentile", "0"], PERCENTILE, "got 0", id="percentile-0"),
        pytest.param(["--percentile", "100"], PERCENTILE, "got 100", id="percentile-100"),
        pytest.param(["--percentile", "-5"], PERCENTILE, "got -5", id="percentile-minus-5"),
        pytest.param(["--percentile", "nan"], PERCENTILE, "got nan", id="percentile-nan"),
        pytest.param(
            ["--chunk-rows", "0"], "error: --chunk-rows must be >= 1", "got 0", id="chunk-rows-0"
        ),
        pytest.param(
            ["--dask-local", "2", "--scheduler", "tcp://x:1"],
            "error: --dask-local starts a cluster and --scheduler joins one: give one of them",
            "got --dask-local 2 and --scheduler 'tcp://x:1'",
            id="dask-local-and-scheduler",
        ),
        pytest.param(
            # a negative spread of the body mass (the library test covers the forearm's)
            ["--set", "population.body_mass_kg.sd=-12"],
            "error: population.body_mass_kg.sd must be >= 0",
            "got -12",
            id="negative-body-mass-sd",
        ),
    ],
)
def test_a_bad_study_command_is_one_line_and_writes_nothing(
    args: list[str], start: str, end: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "study"
    assert main(["study", "-n", "2", "--out", str(out), *args]) == 2
    err = err_lines(capsys.readouterr().err)
    assert len(err) == 1, err
    assert err[0].startswith(start), err
    assert err[0].endswith(end), err
    assert not out.exists()


def test_an_unreachable_scheduler_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    # a process of its own: distributed's log lines, if any escaped, would show on its
    # stderr; the executor's connect timeout (10 s) is not an option of the command
    pytest.importorskip("distributed")
    out = tmp_path / "study"
    cmd = [sys.executable, "-m", "cadel", "study", "-n", "2", "--out", str(out)]
    done = subprocess.run(
        [*cmd, "--scheduler", "tcp://127.0.0.1:1"],
        capture_output=True,
        text=True,
        timeout=SAFETY_NET_S,
        cwd=tmp_path,
    )
    assert done.returncode == 2, done.stderr
    err = err_lines(done.stderr)
    assert len(err) == 1, err
    assert err[0].startswith("error: scheduler tcp://127.0.0.1:1: nothing listens there")
    assert err[0].endswith("check the address and that `dask scheduler` runs there")
    assert not out.exists()


# --- the command on a LocalCluster ------------------------------------------------------


def test_dask_local_writes_the_local_results_byte_for_byte(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("distributed")
    args = ["study", "-n", "6", "--controllers", "pid-spec+ff", "--set", SHORT]
    local_out, dask_out = tmp_path / "local", tmp_path / "dask"

    assert main([*args, "--out", str(local_out)]) == 0
    dask_argv = [*args, "--dask-local", "2", "--out", str(dask_out)]
    assert within(SAFETY_NET_S, lambda: main(dask_argv)) == 0
    text = capsys.readouterr().out
    assert "on dask LocalCluster, 2 workers); report written to" in text

    local_csv = (local_out / "results.csv").read_bytes()
    assert (dask_out / "results.csv").read_bytes() == local_csv
    with (dask_out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 6 and {r["controller"] for r in rows} == {"pid-spec+ff"}
    summary = json.loads((dask_out / "summary.json").read_text())
    local_summary = json.loads((local_out / "summary.json").read_text())
    assert summary["executor"] == "dask LocalCluster, 2 workers"
    assert local_summary["executor"].startswith("local threads")
    # 6 patients in chunks of 256: one chunk per anchor (one cable geometry)
    assert summary["chunks"] == len({r["anchor_distance_m"] for r in rows})
    assert summary["chunks"] == local_summary["chunks"]
