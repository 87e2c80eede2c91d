"""Synthetic work past one machine: tasks on a dask.distributed cluster, or here by default.

A pool's participants (and a fit's simulations) are embarrassingly parallel: each task is
complete in itself (its seed and settings are its arguments, it writes only into a folder of
its own and returns its result), so it can run anywhere the same swarm-study is installed.
:func:`map_tasks` runs them in worker processes of this machine
(:func:`core.fanout.map_tasks`) or, given a scheduler address (``tcp://host:8786``), on the
workers of that dask.distributed cluster (docs/design.md section 12): the results come back
in task order, the first error is raised with its task named, and on an error or Ctrl+C the
tasks not yet done are cancelled. A worker that dies (killed, out of memory, its machine
gone) loses nothing: the scheduler runs its tasks again on the others (up to its
``allowed-failures``), and as each task depends only on its arguments the results are the
same, so a pool built on a cluster is byte for byte the pool built here.

Here rather than in :mod:`core.fanout`: ``core`` imports nothing heavy (an import-linter
contract in ``pyproject.toml``), and dask is imported only when a scheduler is given, so
``swarm-study power`` without one never loads it.
"""

from __future__ import annotations

import logging
import re
import socket
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

from core import fanout
from core.errors import ConfigError

log = logging.getLogger(__name__)

R = TypeVar("R")

CONNECT_TIMEOUT_S = 30.0
# protocol://host:port as dask.distributed takes it (tcp, tls, ws, wss, inproc, ucx).
_ADDRESS = re.compile(r"^(tcp|tls|ws|wss|inproc|ucx)://[^\s/]+(:\d{1,5})?/?$")


def check_scheduler(address: str) -> str:
    """``address`` if it reads as a scheduler address (``tcp://host:8786``); a ConfigError
    naming the form otherwise."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ConfigError(
            "scheduler", f"expected an address such as tcp://host:8786, got {address!r}"
        )
    return address.strip()


def map_tasks(
    fn: Callable[..., R],
    tasks: Iterable[Sequence[Any]],
    *,
    workers: int,
    scheduler: str | None = None,
    progress: fanout.Progress | None = None,
    names: Sequence[str] | None = None,
) -> list[R]:
    """``[fn(*args) for args in tasks]``: on ``workers`` processes here (``scheduler`` None),
    or on the dask.distributed cluster whose scheduler is at ``scheduler`` (``workers`` is
    then the cluster's business). ``fn`` must be importable on the workers (a module-level
    function of this package) and its arguments and result picklable."""
    if scheduler is None:
        return fanout.map_tasks(fn, tasks, workers=workers, progress=progress, names=names)
    client = connect(scheduler)
    try:
        executor = client.get_executor(pure=False)
        try:
            return fanout.map_tasks(
                fn, tasks, workers=0, progress=progress, names=names, executor=executor
            )
        except BaseException:
            executor.shutdown(wait=False)  # cancels the tasks still queued or running
            raise
    finally:
        client.close()


def connect(scheduler: str) -> Any:
    """A dask.distributed ``Client`` of the scheduler at ``scheduler``; a ConfigError when
    the package is missing or the scheduler cannot be reached."""
    address = check_scheduler(scheduler)
    try:
        from distributed import Client
    except ImportError:
        raise ConfigError(
            "scheduler", "running on a cluster needs the 'distributed' package"
        ) from None
    _reachable(address)
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ConfigError("scheduler", f"cannot reach {address}: {exc}") from None
    log.info("dask scheduler %s: %d worker(s)", address, len(client.nthreads()))
    return client


def _reachable(address: str) -> None:
    """For ``tcp://host:port``: a ConfigError at once when nothing listens there (a Client
    would wait its whole timeout and leave its event-loop thread behind)."""
    m = re.match(r"^tcp://(\[[^\]]+\]|[^:/]+):(\d+)/?$", address)
    if m is None:
        return
    host, port = m.group(1).strip("[]"), int(m.group(2))
    try:
        with socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise ConfigError("scheduler", f"cannot reach {address}: {exc}") from None
