"""A Ctrl-C that lands inside a QP solve is a ``KeyboardInterrupt``, not a failed subproblem.

OSQP replaces the SIGINT handler while it iterates and reports the status
``OSQP_SIGINT`` instead of letting Python raise. These tests send SIGINT
repeatedly, from a thread, until the solve returns: wherever the first one
lands (before, inside or after OSQP's own loop), the solve must end in
``KeyboardInterrupt``. The QP is built so that it cannot finish on its own in any
reasonable time (no termination check, an iteration cap of 10^9), so the outcome does not
depend on the machine's speed.
"""

from __future__ import annotations

import signal
import sys
import threading

import numpy as np
import pytest

from sqp_tan.planning._qp_osqp import OSQP_SIGINT, RawOSQPSubproblem, raise_if_interrupted
from sqp_tan.planning.subproblem import ConvexSubproblem

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals")

P_DIM = 200
ENDLESS = dict(max_iter=10**9, check_termination=0)  # never checks convergence


def endless_values(p: int = P_DIM) -> dict:
    rng = np.random.default_rng(3)
    return dict(P=rng.normal(size=(p, p)), q=rng.normal(size=p), c=np.zeros(p),
                lo=-np.ones(p), hi=np.ones(p))


def interrupted(solve) -> bool:
    """Run ``solve()`` while SIGINT is sent every 20 ms; True if it raised KeyboardInterrupt.

    Our own handler raises only while armed, so a signal still in flight after
    the solve has returned cannot escape the test.
    """
    armed = threading.Event()
    stop = threading.Event()

    def handler(signum, frame):
        if armed.is_set():
            raise KeyboardInterrupt

    def sender():
        import os

        while not stop.wait(0.02):
            os.kill(os.getpid(), signal.SIGINT)

    old = signal.signal(signal.SIGINT, handler)
    thread = threading.Thread(target=sender, daemon=True)
    armed.set()
    try:
        thread.start()
        try:
            solve()
        except KeyboardInterrupt:
            return True
        return False
    finally:
        armed.clear()
        stop.set()
        thread.join()
        signal.signal(signal.SIGINT, old)


def test_status_check():
    raise_if_interrupted(1)
    raise_if_interrupted(None)
    with pytest.raises(KeyboardInterrupt):
        raise_if_interrupted(OSQP_SIGINT)


def test_osqp_constant_matches_the_library():
    osqp = pytest.importorskip("osqp")
    status = getattr(osqp, "SolverStatus", None)
    if status is None:  # pragma: no cover - OSQP < 1.0
        pytest.skip("osqp has no SolverStatus")
    assert int(status.OSQP_SIGINT) == OSQP_SIGINT


def test_raw_osqp_solve_raises_on_ctrl_c():
    sub = RawOSQPSubproblem(P_DIM)
    assert interrupted(lambda: sub.solve(endless_values(), "osqp-raw", ENDLESS))


def test_cvxpy_osqp_solve_raises_on_ctrl_c():
    sub = ConvexSubproblem(P_DIM, P_DIM)
    assert interrupted(lambda: sub.solve(endless_values(), "osqp", ENDLESS))
