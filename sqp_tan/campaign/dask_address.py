"""What ``dask_address`` (``sqp-tan run --dask``) may be, checked before any work.

- ``"local"`` or ``"local:N"`` (any case): a ``LocalCluster`` of ``N`` single-threaded
  worker processes on this machine (default one per core), bounded like ``--jobs``:
  at most :data:`WORKERS_PER_CORE` workers a core, and no more than the available
  memory holds (a run's estimate plus :data:`WORKER_BASE_BYTES` each).
- A scheduler address ``<scheme>://host:port`` or ``host:port``.
- A ``distributed.Client``.
"""

from __future__ import annotations

import logging
import os
import re
from typing import Any

from .._validation import available_memory, check_memory
from ..errors import ParameterError

__all__ = ["check_dask_address", "local_workers", "local_cluster", "connect",
           "WORKERS_PER_CORE", "WORKER_BASE_BYTES"]

logger = logging.getLogger("sqp_tan.campaign.runner")

#: the most local Dask workers per core: more only queue for the same cores
WORKERS_PER_CORE = 4
#: the memory of an idle Dask worker process (Python, NumPy, distributed), bytes
WORKER_BASE_BYTES = 150 * 10 ** 6

_HOST_PORT = re.compile(r"^(?:\[[0-9A-Fa-f:.]+\]|[^\s:/\[\]]+):(\d{1,5})$")
_WITH_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*://\S+$")


def _is_local(address: str) -> bool:
    return address.strip().lower().split(":")[0] == "local"


def local_workers(address: object, run_memory: float | None = None, *,
                  available: float | None = None) -> int | None:
    """The worker count of a ``"local"`` / ``"local:N"`` address, else ``None``.

    Raises
    ------
    ParameterError
        ``N`` not an integer >= 1, more than :data:`WORKERS_PER_CORE` per core, or
        more workers than the ``available`` memory (default: this machine's) holds,
        each with :data:`WORKER_BASE_BYTES` plus ``run_memory`` (a run's estimate).
    """
    if not isinstance(address, str) or not _is_local(address):
        return None
    text = address.strip()
    n_text = text[len("local:"):] if ":" in text else ""
    cores = os.cpu_count() or 1
    try:
        n = int(n_text) if n_text else cores
    except ValueError:
        n = 0
    if n < 1:
        raise ParameterError(f"dask_address {address!r}: expected 'local' or 'local:N' with "
                             "N >= 1 worker processes")
    most = WORKERS_PER_CORE * cores
    if n > most:
        raise ParameterError(
            f"dask_address {address!r} asks for {n} local worker processes; this machine "
            f"has {cores} core(s), so at most {most} (local:{cores} is one per core)")
    if run_memory is not None:
        each = WORKER_BASE_BYTES + float(run_memory)
        avail = available_memory() if available is None else available
        fit = max(1, int(avail // each)) if avail is not None else n
        check_memory(n * each, f"dask_address {address!r}: {n} local workers",
                     f"use local:{fit} or fewer", avail)
    return n


def check_dask_address(address: object, run_memory: float | None = None) -> None:
    """Refuse a ``dask_address`` that is neither local, a scheduler address nor a
    ``distributed.Client`` (``"localhost"``, a host without its port), before any work."""
    if address is None or local_workers(address, run_memory) is not None:
        return
    if not isinstance(address, str):
        if type(address).__name__ == "Client":
            return
        raise ParameterError(f"dask_address must be an address (str) or a distributed.Client; "
                             f"got {type(address).__name__}")
    text = address.strip()
    if _WITH_SCHEME.match(text):
        return
    m = _HOST_PORT.match(text)
    if m is None or not 1 <= int(m.group(1)) <= 65535:
        raise ParameterError(
            f"dask_address {address!r} is not a scheduler address: give "
            f"'tcp://HOST:PORT' (e.g. 'tcp://{text.split(':')[0] or 'localhost'}:8786'), or "
            "'local' / 'local:N' to start a local cluster")


def local_cluster(distributed: Any, address: object) -> Any:
    """A process ``LocalCluster`` for ``address = "local"`` or ``"local:N"``, else ``None``."""
    n = local_workers(address)  # bounded by the cores (and, up front, the memory)
    if n is None:
        return None
    logger.info("starting a Dask LocalCluster of %d worker process(es)", n)
    return distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                    dashboard_address=None)


def connect(distributed: Any, cluster: Any, address: object) -> Any:
    """A Dask client of ``cluster`` or of the scheduler at ``address``; an unreachable
    scheduler is a :class:`~sqp_tan.errors.ParameterError` that says so (not a disk
    error: the connection failure is an ``OSError`` too)."""
    try:
        return distributed.Client(cluster if cluster is not None else address)
    except (OSError, ValueError, TypeError) as exc:
        raise ParameterError(f"cannot reach the Dask scheduler at {address!r}: {exc}; check "
                             "the address and that the scheduler runs") from exc
