"""Executors: the same results, in item order, here and on a Dask LocalCluster.

One LocalCluster of two worker processes serves the whole module (starting one costs
seconds).  The functions mapped are the standard library's (``sum`` over a ``range``,
``math.sqrt``, ``operator.truediv``), importable by the worker processes, and every
result is checked against an independent reference: the closed form of an arithmetic
series, ``sum(range(a, b)) = (a + b - 1) (b - a) / 2``, or the function called here.

No time is asserted: durations only shape the runs (a long first chunk finishes last),
and the 120 s limits are safety nets against a hang.
"""

from __future__ import annotations

import functools
import math
import operator
import os
import signal
import subprocess
import sys
import threading
import time
import warnings
from typing import Any

import pytest
from sim.dask_support import SAFETY_NET_S, within  # tests/ is on sys.path (its conftest.py)

from cadel.errors import ConfigError
from cadel.sim.engine import engine_threads
from cadel.sim.executors import DaskExecutor, LocalExecutor, open_executor

#: The longest a step may take before the test counts it as hung [s].

# one xdist worker runs every test of this module, so that one LocalCluster serves them
# (the mark is xdist's: unknown, and harmless, when the tests run with -p no:xdist)
with warnings.catch_warnings():
    warnings.simplefilter("ignore", pytest.PytestUnknownMarkWarning)
    pytestmark = pytest.mark.xdist_group("dask")


def series_sum(span: range) -> int:
    """Closed form of ``sum(span)`` for a unit-step range (Gauss)."""
    return (span.start + span.stop - 1) * (span.stop - span.start) // 2


@functools.cache
def range_length_for(duration_s: float) -> int:
    """Length of a range whose ``sum`` takes about ``duration_s`` here, now."""
    length = 1_000_000
    start = time.perf_counter()
    sum(range(length))
    elapsed = max(time.perf_counter() - start, 1e-4)
    return max(10_000, int(length * duration_s / elapsed))


def local_executor() -> LocalExecutor:
    """Two chunks at a time whatever the cores (the default is one per core)."""
    return LocalExecutor(workers=2)


# --- the same results, in order -------------------------------------------------------


@pytest.mark.parametrize("kind", ["local", "dask"])
def test_results_come_back_in_item_order(kind: str, request: pytest.FixtureRequest) -> None:
    executor = local_executor() if kind == "local" else request.getfixturevalue("dask_executor")
    # the first chunk is long, the others short: on two workers it finishes last
    spans = [range(range_length_for(0.3))] + [range(i, 1000 * i) for i in range(1, 40)]
    seen: list[tuple[int, int]] = []

    results = executor.map(sum, spans, progress=lambda done, total: seen.append((done, total)))

    assert results == [series_sum(span) for span in spans]
    assert seen == [(done, 40) for done in range(1, 41)]


@pytest.mark.parametrize("kind", ["local", "dask"])
def test_stdlib_function_over_40_items(kind: str, request: pytest.FixtureRequest) -> None:
    executor = local_executor() if kind == "local" else request.getfixturevalue("dask_executor")
    items = [float(i) for i in range(40)]
    seen: list[int] = []
    assert executor.map(math.sqrt, items, progress=lambda done, total: seen.append(done)) == [
        math.sqrt(x) for x in items
    ]
    assert seen[-1] == 40
    assert executor.map(math.sqrt, []) == []


def test_descriptions_and_worker_counts(dask_executor: DaskExecutor) -> None:
    local = open_executor()
    assert isinstance(local, LocalExecutor)
    assert local.description == f"local threads ({os.cpu_count()} cores)"
    assert local.workers == engine_threads()
    assert LocalExecutor(workers=1).workers == 1
    assert dask_executor.description == "dask LocalCluster, 2 workers"
    assert dask_executor.workers == 2


def test_worker_processes_cap_the_engine_threads(dask_executor: DaskExecutor) -> None:
    # two workers of one thread each: the cores left to each running chunk
    expected = os.environ.get("CADEL_ENGINE_THREADS") or str(max(1, (os.cpu_count() or 1) // 2))
    seen = dask_executor.client.run(os.getenv, "CADEL_ENGINE_THREADS")
    assert len(seen) == 2
    assert set(seen.values()) == {expected}


# --- lost workers ---------------------------------------------------------------------


def test_a_worker_killed_mid_map_loses_no_result(
    dask_executor: DaskExecutor, cluster: tuple[DaskExecutor, list[str]]
) -> None:
    _executor, heard = cluster
    client = dask_executor.client
    pids = client.run(os.getpid)
    assert len(pids) == 2
    spans = [range(i, i + range_length_for(0.3)) for i in range(20)]
    killed: list[str] = []
    events_before = len(dask_executor.events)

    def kill_a_busy_worker(done: int, total: int) -> None:
        if killed:
            return
        busy = [worker for worker, keys in client.processing().items() if keys and worker in pids]
        victim = busy[0] if busy else next(iter(pids))
        os.kill(pids[victim], signal.SIGKILL)
        killed.append(victim)

    results = within(
        SAFETY_NET_S, lambda: dask_executor.map(sum, spans, progress=kill_a_busy_worker)
    )

    assert results == [series_sum(span) for span in spans]
    new_events = dask_executor.events[events_before:]
    assert len(new_events) == 1, new_events
    assert new_events[0].startswith(f"worker {killed[0]} lost; chunk")
    assert new_events[0].endswith("rescheduled")
    assert "\n" not in new_events[0]
    assert heard[-1] == new_events[0]


def test_a_chunk_that_kills_every_worker_is_given_up() -> None:
    # os._exit ends the worker process that runs it: the scheduler reschedules the chunk
    # until allowed-failures (3 by default) is exceeded, then reports KilledWorker.  On a
    # cluster of its own: after four deaths in a row its nannies may take minutes to
    # bring the workers back on a busy machine, and the module's other tests need both
    pytest.importorskip("distributed")
    with DaskExecutor(local_workers=2, connect_timeout_s=SAFETY_NET_S) as executor:
        with pytest.raises(ConfigError) as info:
            within(SAFETY_NET_S, lambda: executor.map(os._exit, [3]))
        new_events = list(executor.events)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("chunk 0 (of 0..0) failed: the workers running it died 4 times")
    assert "allowed-failures = 3" in message
    assert len(new_events) == 4
    assert all(" lost; chunk 0 rescheduled" in event for event in new_events[:3])
    assert new_events[3].endswith(" lost; chunk 0 given up")


# --- errors ---------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["local", "dask"])
def test_a_failing_chunk_is_named_in_one_line(kind: str, request: pytest.FixtureRequest) -> None:
    executor = local_executor() if kind == "local" else request.getfixturevalue("dask_executor")
    with pytest.raises(ConfigError) as info:
        executor.map(functools.partial(operator.truediv, 1.0), [1.0, 2.0, 0.0, 4.0])
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("chunk 2 (of 0..3) failed: ZeroDivisionError: float division by zero")
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    if kind == "dask":
        assert message.endswith("(after 2 retries)")


def test_local_chunks_at_a_time_share_the_engine_threads() -> None:
    # each chunk's batched runs get cores // workers threads, in its own thread
    def threads_inside(_: int) -> tuple[int, str]:
        return engine_threads(), threading.current_thread().name

    cores = engine_threads()
    for workers in (1, 2, 3):
        seen = LocalExecutor(workers=workers).map(threads_inside, range(6))
        assert {n for n, _ in seen} == {max(1, cores // workers)}
        if workers > 1:
            assert all(name.startswith("cadel-chunk") for _, name in seen)
    assert engine_threads() == cores  # the limit stays inside the chunks


def test_local_failure_names_the_first_failing_chunk_in_item_order() -> None:
    # chunk 3 fails at once, chunk 1 after a while: the error is chunk 1's, the failure
    # of an earlier chunk in item order, as one chunk at a time would report it
    def task(i: int) -> int:
        if i == 1:
            time.sleep(0.2)
            raise ValueError("late")
        if i == 3:
            raise ValueError("early")
        return i

    with pytest.raises(ConfigError, match=r"^chunk 1 \(of 0\.\.5\) failed: ValueError: late$"):
        LocalExecutor(workers=2).map(task, range(6))


def test_an_interrupt_between_local_chunks_cancels_the_rest_and_leaves_no_thread() -> None:
    # Ctrl-C reaches the main thread while it gathers: here the progress callback (run
    # there, after chunk 2 of 40) raises it; the chunks not started are cancelled, the
    # running ones finish, and no thread of the executor is left
    started: list[int] = []

    def task(i: int) -> int:
        started.append(i)
        time.sleep(0.05)  # 40 chunks take 1 s on two threads: the interrupt comes first
        return i

    def progress(done: int, total: int) -> None:
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        LocalExecutor(workers=2).map(task, range(40), progress=progress)
    assert len(started) < 40
    assert not [t for t in threading.enumerate() if t.name.startswith("cadel-chunk")]


@pytest.mark.parametrize("workers", [0, -1, 1.5, True, "2"])
def test_local_workers_must_be_a_positive_integer(workers: Any) -> None:
    with pytest.raises(ConfigError, match=r"^LocalExecutor workers must be an integer >= 1"):
        LocalExecutor(workers=workers)


@pytest.mark.parametrize(
    ("kwargs", "names"),
    [
        ({"scheduler": "tcp://127.0.0.1:8786", "local_workers": 2}, "got both"),
        ({"local_workers": 0}, "local_workers must be an integer >= 1, got 0"),
        ({"local_workers": 2.5}, "local_workers must be an integer >= 1, got 2.5"),
        ({"local_workers": 2, "threads_per_worker": 0}, "threads_per_worker must be"),
        ({"local_workers": 2, "retries": -1}, "retries must be an integer >= 0, got -1"),
        ({"scheduler": "x", "connect_timeout_s": 0}, "connect_timeout_s must be"),
        ({"scheduler": "bogus://host:8786"}, "got 'bogus://host:8786' (unknown scheme 'bogus')"),
        ({"scheduler": "localhost"}, "got 'localhost' (missing port number"),
        ({"scheduler": "tcp://:8786"}, "got 'tcp://:8786' (needs a host and a port"),
        ({"scheduler": "tcp://host:99999"}, "got 'tcp://host:99999' (needs a host and a port"),
        ({"scheduler": ""}, "must be a dask scheduler address like tcp://HOST:8786"),
    ],
)
def test_bad_arguments_are_one_line_errors(kwargs: dict[str, Any], names: str) -> None:
    pytest.importorskip("distributed")
    with pytest.raises(ConfigError) as info:
        open_executor(**kwargs)
    assert "\n" not in str(info.value)
    assert names in str(info.value)


def test_an_unreachable_scheduler_is_one_line_and_leaves_nothing_behind() -> None:
    psutil = pytest.importorskip("psutil")
    pytest.importorskip("distributed")
    children_before = {child.pid for child in psutil.Process().children(recursive=True)}
    threads_before = set(threading.enumerate())

    with pytest.raises(ConfigError) as info:
        DaskExecutor(scheduler="tcp://127.0.0.1:1", connect_timeout_s=2)

    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(
        "scheduler tcp://127.0.0.1:1: nothing listens there (connection refused)"
    )
    children_after = {child.pid for child in psutil.Process().children(recursive=True)}
    assert children_after <= children_before
    # a distributed.Client that fails to connect would leave its "IO loop" thread running
    new_threads = [t.name for t in set(threading.enumerate()) - threads_before if t.is_alive()]
    assert not [name for name in new_threads if "IO loop" in name], new_threads


def test_without_dask_the_error_says_how_to_install_it(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` now fails
    with pytest.raises(ConfigError) as info:
        open_executor(local_workers=2)
    assert str(info.value) == (
        "--dask-local/--scheduler need the dask extra: pip install 'cadel[dask]'"
    )
    assert isinstance(open_executor(), LocalExecutor)  # the default needs no dask


def test_importing_the_module_does_not_import_dask() -> None:
    code = (
        "import sys, cadel.sim.executors\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    assert out.stdout.strip() == "[]"


def test_a_port_that_accepts_but_is_no_scheduler_times_out_in_one_line() -> None:
    # distributed's connect timeout does not bound its handshake: a listening socket
    # that never answers must still give up after connect_timeout_s
    import socket

    pytest.importorskip("distributed")
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen(4)
        port = server.getsockname()[1]
        with pytest.raises(ConfigError) as info:
            DaskExecutor(scheduler=f"tcp://127.0.0.1:{port}", connect_timeout_s=2)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(
        f"scheduler tcp://127.0.0.1:{port}: no Dask scheduler answered within 2 s "
        "(OSError: the port accepted but sent nothing in 2 s)"
    )
