"""IPOPT as the polish of an SCP answer (``SCPOptions(polish="ipopt")``)."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .casadi_model import build_casadi_problem

if TYPE_CHECKING:
    from ..planning.problem import ParticleOCP

__all__ = ["ipopt_polish"]


def ipopt_polish(ocp: ParticleOCP, u: np.ndarray, f: float
                 ) -> tuple[np.ndarray, float, dict[str, Any]]:
    """Solve ``ocp`` with IPOPT (condensed, exact Hessian) from ``u``; keep the better answer.

    Parameters
    ----------
    ocp : ParticleOCP
    u : ndarray, shape (n, 3)
        The SCP's answer, IPOPT's start.
    f : float
        Its true cost.

    Returns
    -------
    tuple
        ``(u, f, record)`` with ``record`` keys ``kept`` (``"ipopt"`` or ``"scp"``),
        ``scp_cost``, ``ipopt_cost``, ``ipopt_success``, ``ipopt_status``,
        ``ipopt_nit`` and ``time_s``.
    """
    t0 = time.perf_counter()
    prob = build_casadi_problem(ocp, "condensed", "exact")
    ans = prob.solve(ocp, u)
    kept = "ipopt" if ans.cost < f else "scp"
    record = dict(kept=kept, scp_cost=float(f), ipopt_cost=float(ans.cost),
                  ipopt_success=bool(ans.success), ipopt_status=ans.message,
                  ipopt_nit=int(ans.nit), time_s=time.perf_counter() - t0)
    if kept == "ipopt":
        return np.asarray(ans.u, float), float(ans.cost), record
    return u, f, record
