"""The convex solvers of the SCP subproblems, in one registry.

A :class:`Solver` says how a subproblem reaches the solver (through CVXPY, or
directly), whether it solves QPs only (and so refuses an SOCP Fisher model),
which Python module it needs, and the default options :func:`sqp_tan.scp.solve_scp`
passes to it. The registered solvers are the package's own dependencies; any
other solver CVXPY has installed is accepted too, with CVXPY's defaults.

This module imports no heavy package: building a scenario and ``sqp-tan --help``
check solver names without importing CVXPY.

>>> from sqp_tan.solvers import solver_names, get_solver
>>> solver_names()
['clarabel', 'osqp', 'osqp-raw']
>>> get_solver("osqp-raw").via_cvxpy, get_solver("osqp-raw").qp_only
(False, True)
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

from .._validation import short
from ..errors import ParameterError, UnknownNameError
from ..registry import Registry

__all__ = ["Solver", "SOLVERS", "register_solver", "solver_names", "get_solver",
           "check_solver", "solver_defaults"]


@dataclass(frozen=True)
class Solver:
    """A convex solver of the SCP subproblems.

    Attributes
    ----------
    name : str
        The name given as ``SCPOptions(solver=...)``, ``Scenario(solver=...)`` or
        ``--solver``.
    via_cvxpy : bool
        The subproblem is a compiled CVXPY problem solved by CVXPY's interface to
        this solver; ``False``: the solver is called directly on the condensed QP
        (``sqp_tan._qp_osqp``).
    qp_only : bool
        Solves QPs only, so it refuses the SOCP Fisher models (``inv-pos``).
    module : str
        The Python module the solver needs (checked without importing it).
    defaults : mapping
        Options passed to the solver unless ``solver_options`` overrides them.
    description : str
        One line for the documentation.
    """

    name: str
    via_cvxpy: bool
    qp_only: bool
    module: str
    defaults: Any = field(default_factory=dict)
    description: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "defaults", MappingProxyType(dict(self.defaults)))

    def installed(self) -> bool:
        """Whether the solver's module can be imported."""
        return importlib.util.find_spec(self.module) is not None


#: Registry ``name -> Solver`` of the solvers with tuned defaults.
SOLVERS = Registry("solver", hint="(or another solver CVXPY has installed)")


def register_solver(solver: Solver) -> Solver:
    """Add a :class:`Solver` to :data:`SOLVERS` under ``solver.name``.

    Parameters
    ----------
    solver : Solver

    Returns
    -------
    Solver
        ``solver`` unchanged.
    """
    if not isinstance(solver, Solver):
        raise TypeError("register_solver expects a Solver")
    return SOLVERS.register(solver.name, solver)


def solver_names() -> list[str]:
    """Names of the registered solvers, sorted (the choices of ``--solver``)."""
    return SOLVERS.names()


def _cvxpy_installed() -> list[str]:
    import cvxpy as cp

    return [n.lower() for n in cp.installed_solvers()]


def get_solver(name: str) -> Solver:
    """The solver ``name``: a registered one, else any solver CVXPY has installed.

    A registered solver's module is checked without importing CVXPY; only an
    unregistered name imports CVXPY to ask it.

    Parameters
    ----------
    name : str
        Case-insensitive.

    Returns
    -------
    Solver

    Raises
    ------
    UnknownNameError
        The solver is neither registered and installed nor installed in CVXPY; the
        message lists the installed ones.
    """
    if not isinstance(name, str) or not name:
        raise ParameterError(f"solver must be a solver name; got {short(name)}")
    key = name.lower()
    if key in SOLVERS and SOLVERS.get(key).installed():
        return SOLVERS.get(key)
    installed = _cvxpy_installed()
    if key in installed:
        return Solver(key, via_cvxpy=True, qp_only=False, module="cvxpy",
                      description="a CVXPY solver (CVXPY's default options)")
    direct = [n for n, s in SOLVERS.items() if not s.via_cvxpy and s.installed()]
    raise UnknownNameError(
        f"solver {short(name)} is not installed; installed CVXPY solvers: "
        f"{', '.join(installed)} (or {', '.join(direct)})")


def check_solver(name: str, *, socp: bool = False, model: str = "") -> Solver:
    """The solver ``name``, refused when it cannot solve the subproblem class.

    Parameters
    ----------
    name : str
    socp : bool
        The Fisher model's subproblem is an SOCP.
    model : str
        The Fisher model's name, for the message.

    Returns
    -------
    Solver

    Raises
    ------
    UnknownNameError
        See :func:`get_solver`.
    ParameterError
        An SOCP model with a QP-only solver.
    """
    solver = get_solver(name)
    if socp and solver.qp_only:
        raise ParameterError(
            f"fisher_model {model!r} is an SOCP and solver {solver.name!r} solves QPs only: "
            "use solver='clarabel' or another fisher_model")
    return solver


def solver_defaults(name: str) -> dict[str, Any]:
    """The default options of solver ``name`` (empty for an unregistered one).

    Parameters
    ----------
    name : str

    Returns
    -------
    dict
        A fresh dict (safe to update).
    """
    key = name.lower() if isinstance(name, str) else name
    return dict(SOLVERS.get(key).defaults) if key in SOLVERS else {}


_OSQP_TIGHT = dict(eps_abs=1e-9, eps_rel=1e-9, max_iter=50_000)

register_solver(Solver(
    "osqp-raw", via_cvxpy=False, qp_only=True, module="osqp", defaults=_OSQP_TIGHT,
    description="OSQP called directly on the condensed QP (the same QPs and iterates as "
                "'osqp', less overhead)"))
register_solver(Solver(
    "osqp", via_cvxpy=True, qp_only=True, module="osqp", defaults=_OSQP_TIGHT,
    description="OSQP through CVXPY"))
register_solver(Solver(
    "clarabel", via_cvxpy=True, qp_only=False, module="clarabel",
    defaults=dict(tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10),
    description="Clarabel (interior point, QPs and SOCPs) through CVXPY"))
