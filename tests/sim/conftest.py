"""Fixtures of the Dask tests: one 2-worker LocalCluster per test module that asks."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from sim.dask_support import SAFETY_NET_S  # tests/ is on sys.path (its conftest.py)

from cadel.sim.executors import DaskExecutor


@pytest.fixture(scope="module")
def cluster() -> Iterator[tuple[DaskExecutor, list[str]]]:
    pytest.importorskip("distributed")
    heard: list[str] = []
    executor = DaskExecutor(local_workers=2, connect_timeout_s=SAFETY_NET_S, on_event=heard.append)
    yield executor, heard
    executor.close()


@pytest.fixture
def dask_executor(cluster: tuple[DaskExecutor, list[str]]) -> DaskExecutor:
    """The module's executor with both workers up (a killed one is restarted by its nanny)."""
    executor, _heard = cluster
    executor.client.wait_for_workers(2, timeout=SAFETY_NET_S)
    return executor
