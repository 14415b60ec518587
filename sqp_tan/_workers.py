"""Local worker processes that end with the campaign that started them (internal).

``kill -9`` of a campaign with ``--jobs 2`` used to leave its loky workers alive
(idle, waiting for work that never comes). :func:`parent_marked` puts the campaign's
pid into the environment the workers are spawned with; :func:`watch_parent`, called
by every task in a worker, starts (once) a daemon thread that ends the worker as soon
as that parent is gone (the worker is re-parented: its parent pid changes).
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Iterator

PARENT_ENV = "SQP_TAN_CAMPAIGN_PID"
#: how often a worker looks for its parent (s); an orphan ends within about this
POLL_S = 0.5

_watching = False
_lock = threading.Lock()


@contextlib.contextmanager
def parent_marked() -> Iterator[None]:
    """While in the block, processes spawned by this one know it as their campaign."""
    old = os.environ.get(PARENT_ENV)
    os.environ[PARENT_ENV] = str(os.getpid())
    try:
        yield
    finally:
        if old is None:
            os.environ.pop(PARENT_ENV, None)
        else:
            os.environ[PARENT_ENV] = old


def watch_parent() -> bool:
    """In a worker spawned inside :func:`parent_marked`: end this process when the
    campaign dies. Returns whether a watch runs (``False`` in the campaign itself, or
    where the parent cannot be told)."""
    global _watching
    text = os.environ.get(PARENT_ENV, "")
    if not text.isdigit() or int(text) == os.getpid():
        return False
    parent = int(text)
    if os.getppid() != parent:   # not its direct child (e.g. a process spawned later)
        return False
    with _lock:
        if _watching:
            return True
        _watching = True

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(POLL_S)
        os._exit(1)  # the campaign is gone: nobody will collect this worker's results

    threading.Thread(target=watch, name="sqp_tan-parent-watch", daemon=True).start()
    return True
