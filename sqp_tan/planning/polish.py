"""Polishing an SCP answer with another method (optional): a plug-in point.

``SCPOptions(polish="ipopt")`` finishes the SCP's answer with IPOPT on the same
nonlinear problem and keeps the better of the two (:attr:`SCPResult.polish
<sqp_tan.planning.scp.SCPResult>` says which). The IPOPT formulation lives with
the solver comparison (:mod:`sqp_tan.compare.polish`, CasADi), a stage above
this one; the planning stage names it here as ``"module:function"`` and imports
it only when a polish is asked for, so the layers keep their order.

A polisher is ``fn(ocp, u, f) -> (u, f, record)``: the answer it keeps, its true
cost, and a dict with at least ``kept`` and ``time_s``.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import CasadiUnavailable

if TYPE_CHECKING:
    from .problem import ParticleOCP

__all__ = ["POLISH_METHODS", "POLISHERS", "check_polish_available", "polish_answer"]

#: polish method -> (``"module:function"`` of the polisher, the package it needs)
POLISHERS: dict[str, tuple[str, str]] = {
    "ipopt": ("sqp_tan.compare.polish:ipopt_polish", "casadi"),
}
#: accepted values of ``SCPOptions.polish`` (besides ``None``)
POLISH_METHODS = tuple(POLISHERS)


def check_polish_available(method: str) -> None:
    """Raise :class:`~sqp_tan.errors.CasadiUnavailable` if ``method``'s package is missing."""
    _, package = POLISHERS[method]
    if importlib.util.find_spec(package) is None:
        raise CasadiUnavailable(
            f"polish={method!r} needs CasADi: install the compare extra "
            "(`pip install sqp_tan[compare]`, or `pip install casadi`)")


def polish_answer(ocp: ParticleOCP, u: np.ndarray, f: float,
                  method: str) -> tuple[np.ndarray, float, dict[str, Any]]:
    """Finish ``(u, f)`` with ``method``; returns the better answer, its cost and a record.

    Parameters
    ----------
    ocp : ParticleOCP
    u : ndarray, shape (n, 3)
        The SCP's answer.
    f : float
        Its true cost.
    method : str
        A key of :data:`POLISHERS`.

    Returns
    -------
    tuple
        ``(u, f, record)``; ``record["method"]`` is ``method``.
    """
    target, _ = POLISHERS[method]
    module, _, name = target.partition(":")
    u, f, record = getattr(importlib.import_module(module), name)(ocp, u, f)
    return u, f, {"method": method, **record}
