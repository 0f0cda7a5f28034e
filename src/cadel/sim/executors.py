"""Executors: run a study's chunk tasks here, or on a Dask cluster, results in task order.

A population study (:mod:`cadel.sim.population_study`) is cut into *chunk tasks*: each
task is a small picklable object and a top-level function ``fn(task) -> result`` runs
it (one batched engine call plus its metrics, seconds each).  Chunks are the unit of
distribution because they are coarse enough that shipping a task and its result costs
little next to computing it, and independent, so any worker may run any chunk, in any
order, as often as needed: ``fn`` computes only from its argument, so a chunk run twice
gives the same result (the engine is bit-reproducible), and retrying one is safe.

An executor offers one call, ``map(fn, items, progress=...)``, which returns
``[fn(item) for item in items]``: the results always come back **in item order**,
whatever order the chunks finish in, so the study assembles its table exactly as if it
had run the chunks one after another.  Two implementations share that interface
(:class:`Executor`):

* :class:`LocalExecutor` (the default) runs every chunk in this process, in order; the
  engine inside a chunk already spreads its rows over the cores with threads.
* :class:`DaskExecutor` sends the chunks to a Dask cluster through the real
  ``distributed`` API (:meth:`distributed.Client.map`, :class:`distributed.as_completed`):
  either a :class:`distributed.LocalCluster` of worker processes that it starts and
  stops itself (``local_workers=N``), or a scheduler already running elsewhere
  (``scheduler="tcp://HOST:8786"``).  Scheduling, retries and rescheduling are the
  scheduler's; this module only submits, collects and reports.

Failures
--------
A chunk whose function raises is run again up to ``retries`` times (Dask's
``retries=`` of :meth:`~distributed.Client.map`); if it still fails, ``map`` cancels the
chunks still pending and raises one :class:`~cadel.errors.ConfigError` naming the chunk
and its cause (``chunk 3 (of 0..39) failed: ZeroDivisionError: division by zero``), chained
to the original exception.  :class:`LocalExecutor` raises the same error (without
retries), so a study sees one error whichever executor ran it.

A *lost worker* (its process killed, its machine gone) loses no result: the scheduler
puts the chunks that were running or queued on it back in the queue, and the other
workers (or the worker the LocalCluster's nanny restarts in its place) run them.  The
results already collected are safe, because ``map`` gathers each result as soon as its
chunk finishes and then releases it on the cluster, so nothing finished lives only in a
worker's memory.  A chunk is given up only when the workers running it have died more
than ``distributed.scheduler.allowed-failures`` times (3 by default, the scheduler's own
setting: a chunk that kills every worker it runs on, by exhausting its memory for
instance, would otherwise loop forever); ``map`` then raises a
:class:`~cadel.errors.ConfigError` naming the chunk.  Each worker lost during a ``map``
is reported once, when the ``map`` ends (from the scheduler's event log), as a sentence
appended to :attr:`DaskExecutor.events` and passed to the ``on_event`` callback
(``worker tcp://127.0.0.1:40123 lost; chunks 4, 5 rescheduled``), while distributed's
own log lines (``Restarting worker``, ``Worker process ... was killed by signal 9``) are
kept off the terminal.

Engine threads in workers
-------------------------
The engine sizes its thread pool from ``os.cpu_count()``; two worker processes of one
thread each on two cores would then run four engine threads.  A LocalCluster's worker
processes are therefore started with the environment variable ``CADEL_ENGINE_THREADS``
set to ``max(1, os.cpu_count() // (local_workers * threads_per_worker))``, the cores
left to each running chunk (unless the variable is already set in this process, which
then wins); the engine reads it to cap its pool.  Workers of a remote scheduler are
started by their owner: start them as ``CADEL_ENGINE_THREADS=1 dask worker ADDRESS``
when each runs as many chunks at once as it has cores (``dask worker``'s default).

Long module: one idea, where chunk tasks run; most of its length is the Dask half's
checks, error messages and loss reports, which a user meets only through this module.

Importing this module does not import dask: :class:`DaskExecutor` imports
``distributed`` when it is built, and says how to install it (``pip install
'cadel[dask]'``) if it is missing.

Examples
--------
>>> import math
>>> with open_executor() as executor:
...     executor.map(math.sqrt, [1.0, 4.0, 9.0])
[1.0, 2.0, 3.0]
"""

from __future__ import annotations

import asyncio
import logging
import os
import re
import uuid
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from functools import partial
from types import ModuleType, TracebackType
from typing import TYPE_CHECKING, Any, Protocol, Self, TypeVar

from cadel.errors import ConfigError

if TYPE_CHECKING:
    from distributed import Client, Future, LocalCluster

__all__ = [
    "ENGINE_THREADS_ENV",
    "Executor",
    "LocalExecutor",
    "DaskExecutor",
    "open_executor",
]

T = TypeVar("T")
R = TypeVar("R")

#: The environment variable that caps the engine's threads in a worker process.
ENGINE_THREADS_ENV = "CADEL_ENGINE_THREADS"

#: Called after each finished chunk with (chunks done, chunks in all).
Progress = Callable[[int, int], None]

_DASK_MISSING = "--dask-local/--scheduler need the dask extra: pip install 'cadel[dask]'"
#: The longest cause quoted in an error message [characters].
_MAX_CAUSE_CHARS = 200


class Executor(Protocol):
    """What a study needs of an executor: ``map`` in order, ``close``, a description."""

    #: One line saying where the chunks run, e.g. ``"dask LocalCluster, 2 workers"``.
    description: str
    #: How many chunks run at the same time.
    workers: int
    #: Sentences about the run worth telling the user (lost workers), in order.
    events: list[str]

    def map(
        self, fn: Callable[[T], R], items: Iterable[T], *, progress: Progress | None = None
    ) -> list[R]:
        """``[fn(item) for item in items]``, in item order."""
        ...

    def close(self) -> None:
        """Release what the executor started."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


def _one_line(text: str) -> str:
    """The first line of ``text``, cut to :data:`_MAX_CAUSE_CHARS` characters."""
    line = text.strip().splitlines()[0] if text.strip() else ""
    if len(line) > _MAX_CAUSE_CHARS:
        line = line[: _MAX_CAUSE_CHARS - 3] + "..."
    return line


def _cause(exc: BaseException) -> str:
    """``"TypeName: first line of the message"`` (the type alone for an empty message)."""
    message = _one_line(str(exc))
    return f"{type(exc).__name__}: {message}" if message else type(exc).__name__


def _chunk_failed(index: int, total: int, cause: str) -> ConfigError:
    return ConfigError(f"chunk {index} (of 0..{total - 1}) failed: {cause}")


class _ClosedOnExit:
    """``with executor:`` closes it (both executors)."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class LocalExecutor(_ClosedOnExit):
    """Runs every chunk in this process, as many at a time as there are cores.

    The default executor: no Dask process is started.  ``workers`` chunks run at the
    same time, each in a thread of this process whose batched engine runs get
    ``cores // workers`` threads (:func:`cadel.sim.engine.engine_thread_limit`; the
    compiled loop releases the GIL).  Two chunks of one thread each beat one chunk of
    two threads after another: a population's chunks are small (one cable anchor's
    patients each), and a batch of a few dozen rows runs faster on one thread than on
    two; the linear analysis of one chunk (Python, holding the GIL) also runs while
    another simulates.  A row's result does not depend on the threads: the results are
    those of one chunk at a time, bit for bit, in task order.

    Parameters
    ----------
    workers : int, optional
        Chunks at a time (>= 1); default the engine's threads
        (:func:`cadel.sim.engine.engine_threads`: the cores, or ``CADEL_ENGINE_THREADS``).

    Attributes
    ----------
    description : str
        ``"local threads (N cores)"``.
    workers : int
        Chunks run at the same time.
    events : list of str
        Always empty (nothing here can be lost).

    Examples
    --------
    >>> import math
    >>> LocalExecutor().map(math.factorial, [3, 4], progress=lambda done, total: None)
    [6, 24]
    """

    def __init__(self, workers: int | None = None) -> None:
        from cadel.sim.engine import engine_threads

        threads = engine_threads()
        if workers is None:
            workers = threads
        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ConfigError(f"LocalExecutor workers must be an integer >= 1, got {workers!r}")
        self.description = f"local threads ({os.cpu_count() or 1} cores)"
        self.workers = workers
        self._engine_threads = max(1, threads // workers)
        self.events: list[str] = []

    def map(
        self, fn: Callable[[T], R], items: Iterable[T], *, progress: Progress | None = None
    ) -> list[R]:
        """Run ``fn`` on every item, ``workers`` at a time, and gather in item order.

        Parameters
        ----------
        fn : callable
            ``fn(item) -> result``; called from this executor's threads.
        items : iterable
            The chunk tasks.
        progress : callable, optional
            ``progress(done, total)`` after each chunk, in item order.

        Returns
        -------
        list
            ``[fn(item) for item in items]``.

        Raises
        ------
        ConfigError
            If ``fn`` raises on a chunk: names the first such chunk in item order and
            the cause (the original exception is its ``__cause__``); the chunks not yet
            started are cancelled.
        """
        from cadel.sim.engine import engine_thread_limit

        tasks = list(items)
        threads = self._engine_threads

        def run(task: T) -> R:
            with engine_thread_limit(threads):
                return fn(task)

        results: list[R] = []
        pool = None
        if self.workers == 1 or len(tasks) <= 1:  # in this thread, one after another
            outcomes: Iterable[Callable[[], R]] = (partial(run, task) for task in tasks)
        else:
            pool = ThreadPoolExecutor(max_workers=self.workers, thread_name_prefix="cadel-chunk")
            outcomes = [pool.submit(run, task).result for task in tasks]
        try:
            for index, outcome in enumerate(outcomes):
                try:
                    results.append(outcome())
                except Exception as exc:
                    raise _chunk_failed(index, len(tasks), _cause(exc)) from exc
                if progress is not None:
                    progress(index + 1, len(tasks))
        finally:
            if pool is not None:
                # on an error or Ctrl-C no new chunk starts; the running ones end their batch
                pool.shutdown(wait=True, cancel_futures=True)
        return results

    def close(self) -> None:
        """Nothing to release."""


def _import_distributed() -> ModuleType:
    try:
        import distributed
    except ImportError as err:
        raise ConfigError(_DASK_MISSING) from err
    return distributed


def _check_address(address: object) -> str:
    """``address`` if ``distributed`` can connect to it, else one-line ConfigError.

    Accepted: ``SCHEME://LOCATION`` with a scheme ``distributed`` registers (``tcp``,
    ``tls``, ``inproc``, ``ws``, ``wss``, ``ucx``) or a bare ``HOST:PORT`` (``tcp``);
    every scheme but ``inproc`` needs a host and a port in 1..65535.
    """
    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port
    from distributed.comm.registry import backends

    expected = f"must be a dask scheduler address like tcp://HOST:8786 (schemes {', '.join(sorted(backends))})"
    if not isinstance(address, str) or not address.strip():
        raise ConfigError(f"scheduler {expected}, got {address!r}")
    scheme, location = parse_address(address, strict=False)
    if scheme not in backends:
        raise ConfigError(f"scheduler {expected}, got {address!r} (unknown scheme {scheme!r})")
    if scheme == "inproc":
        if not location:
            raise ConfigError(f"scheduler {expected}, got {address!r} (no location)")
        return address
    try:
        host, port = parse_host_port(location)
    except ValueError as err:
        raise ConfigError(f"scheduler {expected}, got {address!r} ({err})") from err
    if not host or not 1 <= port <= 65535:
        raise ConfigError(
            f"scheduler {expected}, got {address!r} (needs a host and a port in 1..65535)"
        )
    return address


def _deepest_cause(exc: BaseException) -> str:
    """The innermost cause of a failed connection, without distributed's object reprs."""
    while exc.__cause__ is not None:
        exc = exc.__cause__
    # distributed prefixes "in <distributed.comm.tcp.TCPConnector object at 0x...>: "
    return re.sub(r"^in <[^>]*>: ", "", _cause(exc))


def _probe_scheduler(address: str, timeout_s: float) -> None:
    """Open and close one connection to ``address``, or raise a one-line ConfigError.

    Done before building a :class:`distributed.Client`: a Client that fails to connect
    leaves its event-loop thread running; this probe runs in its own short-lived loop.
    """
    from distributed.comm import connect
    from distributed.security import Security

    async def probe() -> None:
        comm = await connect(address, timeout=timeout_s, **Security().get_connection_args("client"))
        await comm.close()

    async def bounded() -> None:
        # connect's timeout does not bound the handshake: a port that accepts and never
        # answers (not a Dask scheduler) would hang here without this
        try:
            await asyncio.wait_for(probe(), timeout_s)
        except TimeoutError:
            raise OSError(f"the port accepted but sent nothing in {timeout_s:g} s") from None

    where = f"scheduler {address}"
    # a refused TCP port answers at once: say so without distributed's retries (which
    # wait the whole timeout for a port that nothing listens on)
    from distributed.comm import parse_address, parse_host_port

    scheme, loc = parse_address(address)
    if scheme == "tcp":
        import socket

        host, port = parse_host_port(loc)
        try:
            socket.create_connection((host, port), timeout=timeout_s).close()
        except ConnectionRefusedError as err:
            raise ConfigError(
                f"{where}: nothing listens there (connection refused); check the address "
                "and that `dask scheduler` runs there"
            ) from err
        except OSError:
            pass  # a timeout or an unknown host: distributed's own attempt says it below
    with ThreadPoolExecutor(max_workers=1) as pool:  # a loop of its own, even under Jupyter's
        try:
            pool.submit(asyncio.run, bounded()).result()
        except OSError as err:
            raise ConfigError(
                f"{where}: no Dask scheduler answered within {timeout_s:g} s "
                f"({_deepest_cause(err)}); check the address and that `dask scheduler` runs there"
            ) from err
        except Exception as err:
            raise ConfigError(
                f"{where}: did not answer as a Dask scheduler ({_deepest_cause(err)}); "
                "check the address and the dask version on both ends"
            ) from err


class DaskExecutor(_ClosedOnExit):
    """Runs the chunks on a Dask cluster: a LocalCluster it starts, or a running scheduler.

    Parameters
    ----------
    scheduler : str, optional
        Address of a running Dask scheduler, ``tcp://HOST:PORT`` (also ``tls://``,
        ``inproc://`` or a bare ``HOST:PORT``).  Closing the executor leaves it running.
    local_workers : int, optional
        Start a :class:`distributed.LocalCluster` of this many worker processes (>= 1),
        and stop it on :meth:`close`.  Exactly one of ``scheduler`` and
        ``local_workers`` is given.
    threads_per_worker : int
        Threads of each LocalCluster worker (chunks it runs at once), >= 1.
    retries : int
        How many times a chunk whose function raised is run again before ``map`` fails
        (>= 0).  Lost workers are not counted here (see the module docstring).
    connect_timeout_s : float
        How long to wait for the scheduler to answer, and for its first worker [s] (> 0).
    on_event : callable, optional
        Called with each sentence appended to :attr:`events` (a lost worker, told when
        the ``map`` that lost it ends).

    Attributes
    ----------
    description : str
        ``"dask LocalCluster, 2 workers"`` or ``"dask scheduler tcp://...: 4 workers"``.
    workers : int
        Chunks the cluster runs at once when connected (its worker threads in all).
    events : list of str
        One sentence per worker lost during a ``map``, in order.
    client : distributed.Client
        The client (for diagnostics: ``client.run``, ``client.dashboard_link``).

    Raises
    ------
    ConfigError
        On a bad argument, a missing dask installation, an unreachable scheduler or a
        scheduler without workers, a LocalCluster that failed to start: one line each.

    Notes
    -----
    The LocalCluster's worker processes are started with ``CADEL_ENGINE_THREADS`` set
    to the cores left to each running chunk, ``max(1, cpu_count // (local_workers *
    threads_per_worker))``, unless this process already sets it.  Its own log lines are
    silenced (``silence_logs=logging.CRITICAL``) while it runs: a lost worker is told
    through :attr:`events` instead.
    """

    def __init__(
        self,
        *,
        scheduler: str | None = None,
        local_workers: int | None = None,
        threads_per_worker: int = 1,
        retries: int = 2,
        connect_timeout_s: float = 10.0,
        on_event: Callable[[str], None] | None = None,
    ) -> None:
        if (scheduler is None) == (local_workers is None):
            given = "both" if scheduler is not None else "neither"
            raise ConfigError(
                "a dask executor needs exactly one of scheduler (an address) and "
                f"local_workers (a count), got {given}: scheduler={scheduler!r}, "
                f"local_workers={local_workers!r}"
            )
        _check_count("local_workers", local_workers, minimum=1, optional=True)
        _check_count("threads_per_worker", threads_per_worker, minimum=1)
        _check_count("retries", retries, minimum=0)
        if not isinstance(connect_timeout_s, int | float) or not connect_timeout_s > 0:
            raise ConfigError(
                f"connect_timeout_s must be a number of seconds > 0, got {connect_timeout_s!r}"
            )
        distributed = _import_distributed()

        self.retries = retries
        self.events: list[str] = []
        self._on_event = on_event
        self._stack = ExitStack()  # what close() undoes, last first
        self._cluster: LocalCluster | None = None
        try:
            if scheduler is not None:
                address = _check_address(scheduler)
                # our own client's log lines (a scheduler lost mid-run ...) off the terminal
                from distributed.utils import silence_logging_cmgr

                self._stack.enter_context(silence_logging_cmgr(logging.CRITICAL))
                _probe_scheduler(address, float(connect_timeout_s))
                self.client = self._connect(distributed, address, float(connect_timeout_s))
                self._stack.callback(self.client.close)
                self._wait_for_a_worker(address, float(connect_timeout_s))
                where = f"dask scheduler {address}:"
            elif local_workers is not None:  # always, as checked above
                self._cluster = self._start_cluster(distributed, local_workers, threads_per_worker)
                self._stack.callback(self._cluster.close)
                self.client = distributed.Client(self._cluster, set_as_default=False)
                self._stack.callback(self.client.close)
                where = "dask LocalCluster,"
        except BaseException:
            self._stack.close()
            raise
        nthreads = self.client.nthreads()
        self.workers = max(1, sum(nthreads.values()))
        threads = "" if self.workers == len(nthreads) else f" ({self.workers} threads)"
        self.description = f"{where} {len(nthreads)} workers{threads}"

    @staticmethod
    def _connect(distributed: ModuleType, address: str, timeout_s: float) -> Client:
        try:
            client: Client = distributed.Client(address, timeout=timeout_s, set_as_default=False)
        except Exception as err:
            raise ConfigError(
                f"scheduler {address}: could not connect a dask client within {timeout_s:g} s "
                f"({_deepest_cause(err)})"
            ) from err
        return client

    def _wait_for_a_worker(self, address: str, timeout_s: float) -> None:
        try:
            self.client.wait_for_workers(1, timeout=timeout_s)
        except TimeoutError as err:
            raise ConfigError(
                f"scheduler {address} has no worker (none joined within {timeout_s:g} s); "
                f"start one with `CADEL_ENGINE_THREADS=1 dask worker {address}`"
            ) from err

    @staticmethod
    def _start_cluster(
        distributed: ModuleType, local_workers: int, threads_per_worker: int
    ) -> LocalCluster:
        engine_threads = os.environ.get(ENGINE_THREADS_ENV) or str(
            max(1, (os.cpu_count() or 1) // (local_workers * threads_per_worker))
        )
        try:
            cluster: LocalCluster = distributed.LocalCluster(
                n_workers=local_workers,
                threads_per_worker=threads_per_worker,
                processes=True,
                dashboard_address=None,
                # the scheduler's HTTP server on a free port (None still takes 8787, and
                # warns when another cluster has it)
                scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                silence_logs=logging.CRITICAL,
                env={ENGINE_THREADS_ENV: engine_threads},
            )
        except Exception as err:
            raise ConfigError(
                f"local_workers={local_workers}: could not start a dask LocalCluster "
                f"({_deepest_cause(err)}); a script that starts one must run it under "
                "`if __name__ == '__main__':` (its workers re-import the main module)"
            ) from err
        return cluster

    def map(
        self, fn: Callable[[T], R], items: Iterable[T], *, progress: Progress | None = None
    ) -> list[R]:
        """Run ``fn`` on every item on the cluster; the results in item order.

        Parameters
        ----------
        fn : callable
            ``fn(item) -> result``, importable by the workers (a top-level function of
            an installed module, or a :func:`functools.partial` of one).
        items : iterable
            The chunk tasks, picklable.
        progress : callable, optional
            ``progress(done, total)`` each time a chunk finishes (in finishing order).

        Returns
        -------
        list
            ``[fn(item) for item in items]``.

        Raises
        ------
        ConfigError
            If a chunk still fails after ``retries`` (its own exception) or after its
            workers died more than the scheduler's ``allowed-failures`` times; names the
            chunk and the cause.  The chunks not yet finished are cancelled.
        """
        from dask.utils import funcname
        from distributed import as_completed
        from distributed.scheduler import KilledWorker

        tasks = list(items)
        if not tasks:
            return []
        token = uuid.uuid4().hex
        # readable in the dashboard: the prefix (the function's name) groups the chunks
        keys = [f"{funcname(fn)}-{index}-{token}" for index in range(len(tasks))]
        index_of = {key: index for index, key in enumerate(keys)}
        futures: list[Future] = self.client.map(
            fn, tasks, key=keys, pure=False, retries=self.retries
        )
        results: list[Any] = [None] * len(tasks)
        done = 0
        given_up: str | None = None  # the chunk the scheduler stopped rescheduling
        try:
            for future, result in as_completed(
                futures, loop=self.client.loop, with_results=True, raise_errors=False
            ):
                index = index_of[future.key]
                if future.status == "error":
                    exc = future.exception()
                    if isinstance(exc, KilledWorker):
                        given_up = future.key
                        cause = (
                            f"the workers running it died {exc.allowed_failures + 1} times "
                            f"(distributed.scheduler.allowed-failures = {exc.allowed_failures}), "
                            f"the last {exc.last_worker.address}; check its memory and logs"
                        )
                    else:
                        cause = f"{_cause(exc)} (after {self.retries} retries)"
                    raise _chunk_failed(index, len(tasks), cause) from exc
                if future.cancelled():
                    raise _chunk_failed(index, len(tasks), "cancelled on the cluster")
                results[index] = result
                # the client holds the result now: a worker lost later costs nothing done
                future.release()
                done += 1
                if progress is not None:
                    progress(done, len(tasks))
        finally:
            pending = [future for future in futures if not future.done()]
            if pending:
                self.client.cancel(pending)
            try:
                self._report_lost_workers(index_of, given_up)
            except Exception:  # noqa: BLE001 - a courtesy: never mask the map's own outcome
                pass  # (the scheduler itself may be gone)
            for future in futures:
                future.release()
        return results

    def _report_lost_workers(self, index_of: dict[str, int], given_up: str | None) -> None:
        """One event per worker whose loss touched these chunks, from the scheduler's log.

        ``given_up`` is the chunk the scheduler stopped rescheduling (KilledWorker), if
        any: the last loss that touched it did not reschedule it.
        """
        losses = []
        for _timestamp, message in self.client.get_events("all"):
            if message.get("action") != "remove-worker" or message.get("expected"):
                continue
            touched = {
                key
                for key in (
                    *message.get("processing-tasks", ()),
                    *message.get("lost-computed-tasks", ()),
                )
                if key in index_of
            }
            if touched:
                losses.append((str(message.get("worker", "?")), touched))
        last_touching_given_up = max(
            (n for n, (_worker, touched) in enumerate(losses) if given_up in touched),
            default=None,
        )
        for n, (worker, touched) in enumerate(losses):
            dropped = {given_up} if n == last_touching_given_up else set()
            rescheduled = sorted(index_of[key] for key in touched - dropped)
            parts = [f"{_chunks(rescheduled)} rescheduled"] if rescheduled else []
            parts += [f"{_chunks([index_of[key]])} given up" for key in dropped if key]
            self._event(f"worker {worker} lost; {', '.join(parts)}")

    def _event(self, sentence: str) -> None:
        self.events.append(sentence)
        if self._on_event is not None:
            self._on_event(sentence)

    def close(self) -> None:
        """Close the client, and the LocalCluster if this executor started it."""
        self._stack.close()


def _chunks(indices: list[int]) -> str:
    """``"chunk 3"`` or ``"chunks 2, 4"``."""
    return f"chunk{'s' if len(indices) != 1 else ''} {', '.join(map(str, indices))}"


def _check_count(name: str, value: object, *, minimum: int, optional: bool = False) -> None:
    if optional and value is None:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")


def open_executor(
    *,
    scheduler: str | None = None,
    local_workers: int | None = None,
    threads_per_worker: int = 1,
    retries: int = 2,
    connect_timeout_s: float = 10.0,
    on_event: Callable[[str], None] | None = None,
) -> Executor:
    """The executor a study's options ask for.

    Parameters
    ----------
    scheduler, local_workers, threads_per_worker, retries, connect_timeout_s, on_event
        As for :class:`DaskExecutor`; with neither ``scheduler`` nor ``local_workers``
        the others are unused.

    Returns
    -------
    Executor
        :class:`LocalExecutor` when both ``scheduler`` and ``local_workers`` are None,
        else a :class:`DaskExecutor`.
    """
    if scheduler is None and local_workers is None:
        return LocalExecutor()
    return DaskExecutor(
        scheduler=scheduler,
        local_workers=local_workers,
        threads_per_worker=threads_per_worker,
        retries=retries,
        connect_timeout_s=connect_timeout_s,
        on_event=on_event,
    )
