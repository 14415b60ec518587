"""The result of one comparison method on one instance (imported by every method)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validation import compact_repr

__all__ = ["MethodResult"]


@dataclass(frozen=True)
class MethodResult:
    """What one method returns on one instance.

    Attributes
    ----------
    u : array (n, 3)
        The answer (clipped to the bounds before it is scored).
    cost : float
        True cost ``ocp.cost(u)``.
    time_s : float
        Wall time of the call (s).
    nit : int
        Iterations as the method counts them (SCP: subproblem solves of the winning
        start; IPOPT and scipy: their iteration counters).
    success : bool
        The method's own success flag.
    message : str
        Status or stopping reason.
    build_s : float
        One-off construction time excluded from ``time_s`` (CasADi graph and
        ``nlpsol``); 0 for methods that build nothing.
    """

    u: np.ndarray
    cost: float
    time_s: float
    nit: int
    success: bool
    message: str = ""
    build_s: float = 0.0

    def __repr__(self) -> str:
        return compact_repr(self)
