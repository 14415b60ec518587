"""The options of the SCP (:func:`sqp_tan.scp.solve_scp`), in a module with no heavy imports.

:class:`SCPOptions` is also the SCP part of a :class:`~sqp_tan.scenario.Scenario`
(``sc.scp``), so it is built and validated without importing CVXPY: a solver
installed with the package (``osqp``, ``clarabel``) is found by its module, and
CVXPY is asked only about any other solver name.

Its defaults are the closed loop's: ``solve_scp(ocp, u0)`` solves as a campaign does.

>>> SCPOptions().solver, SCPOptions().seeded_starts, SCPOptions().max_iter
('osqp-raw', True, 50)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np

from .._validation import positive, positive_int, short
from ..errors import ParameterError, ShapeError
from .fisher_models import FISHER_MODELS
from .polish import POLISH_METHODS, check_polish_available
from .solvers import SOLVERS, check_solver
from .trust_region import TrustRegionOptions

__all__ = ["SCPOptions"]

#: CVXPY's own keywords of ``Problem.solve`` that may be passed in ``solver_options``
_CVXPY_KEYWORDS = ("verbose", "ignore_dpp", "enforce_dpp", "canon_backend")


@dataclass(frozen=True)
class SCPOptions:
    """Options of :func:`~sqp_tan.scp.solve_scp` (all keyword arguments; unknown names are a
    TypeError).

    The defaults are those of the closed loop (and of a
    :class:`~sqp_tan.scenario.Scenario`): ``osqp-raw``, seeded starts, 50 iterations.

    Attributes
    ----------
    solver : str
        ``"osqp-raw"`` (OSQP called directly on the condensed QP, bypassing CVXPY,
        ``sqp_tan._qp_osqp``; the same QPs and iterates as ``"osqp"``),
        ``"osqp"``, ``"clarabel"`` or any installed CVXPY solver name.
    fisher_model : str
        A registered Fisher model (:func:`~sqp_tan.fisher_models.fisher_model_names`).
    max_iter : int
        Iteration cap (one subproblem solve per iteration); the scenario key
        ``scp_max_iter``. 50: the paper campaigns' longest first solves need 31-41
        iterations (the cap was 30 before; a campaign with ``scp_max_iter = 30``
        reproduces and resumes the earlier runs).
    tol_grad : float
        Stop when the projected gradient's inf-norm is below
        ``tol_grad * max(1, |cost|) / u_max`` (first-order stationarity, in the
        cost's own scale; also checked at the start, so a warm start that is
        already stationary costs no subproblem).
    tol_pred : float
        Stop when the predicted decrease is below ``tol_pred * max(1, |cost|)``.
    tol_step : float
        Stop when an accepted step's inf-norm is below ``tol_step * u_max``.
    seeded_starts : bool
        Also start from lateral detours to either side of the straight line and keep
        the best converged result (about three times the work of one start).
    starts : tuple
        Extra starting sequences ``(n, 3)`` to try.
    trust_region : TrustRegionOptions
    solver_options : dict
        Extra options passed to the solver (override :data:`sqp_tan.solvers.SOLVERS`
        defaults).
    max_solver_retries : int
        Consecutive solver failures (each shrinking the radius) before giving up.
    raise_on_failure : bool
        Raise :class:`~sqp_tan.errors.SolverFailure` instead of returning a failed result.
    polish : {None, "ipopt"}
        ``"ipopt"``: finish from the SCP answer with IPOPT (exact Hessian) on the same
        problem (:mod:`sqp_tan.compare`; needs the ``[compare]`` extra, i.e. CasADi)
        and keep whichever of the two answers has the lower true cost
        (:attr:`~sqp_tan.scp.SCPResult.polish` says which). Default ``None``: no polish.
    """

    solver: str = "osqp-raw"
    fisher_model: str = "hessian"
    max_iter: int = 50
    tol_grad: float = 1e-6
    tol_pred: float = 1e-12
    tol_step: float = 1e-7
    seeded_starts: bool = True
    starts: tuple = ()
    trust_region: TrustRegionOptions = field(default_factory=TrustRegionOptions)
    solver_options: dict = field(default_factory=dict)
    max_solver_retries: int = 4
    raise_on_failure: bool = False
    polish: str | None = None

    def __post_init__(self) -> None:
        s = object.__setattr__
        if not isinstance(self.solver, str) or not self.solver:
            raise ParameterError(f"solver must be a solver name; got {short(self.solver)}")
        s(self, "solver", self.solver.lower())
        model = FISHER_MODELS.get(self.fisher_model)  # UnknownNameError listing the names
        check_solver(self.solver, socp=model.socp, model=self.fisher_model)
        s(self, "max_iter", positive_int("max_iter", self.max_iter))
        positive("tol_grad", self.tol_grad, allow_zero=True)
        positive("tol_pred", self.tol_pred, allow_zero=True)
        positive("tol_step", self.tol_step, allow_zero=True)
        positive_int("max_solver_retries", self.max_solver_retries)
        if isinstance(self.trust_region, dict):
            s(self, "trust_region", TrustRegionOptions(**self.trust_region))
        if not isinstance(self.trust_region, TrustRegionOptions):
            raise ParameterError(
                "trust_region must be a TrustRegionOptions or a dict of its fields; got "
                f"{short(self.trust_region)}")
        if isinstance(self.starts, np.ndarray) and self.starts.ndim == 2:
            raise ShapeError(
                "starts must be a sequence of control sequences of shape (n, 3); got one "
                f"array of shape {self.starts.shape}: pass [u] for a single extra start")
        try:
            s(self, "starts", tuple(self.starts))
        except TypeError:
            raise ParameterError("starts must be a sequence of control sequences (n, 3); "
                                 f"got {short(self.starts)}") from None
        for name in ("seeded_starts", "raise_on_failure"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ParameterError(
                    f"{name} must be True or False; got {short(getattr(self, name))}")
            s(self, name, bool(getattr(self, name)))
        _check_solver_options(self.solver, self.solver_options)
        _check_polish(self.polish)


@functools.cache
def _solver_option_names(solver: str) -> frozenset | None:
    """The valid ``solver_options`` names of ``solver`` (``None``: not checked).

    OSQP's settings for ``"osqp-raw"``; the solver's settings plus CVXPY's own
    solve keywords for ``"osqp"`` and ``"clarabel"``; other CVXPY solvers are
    not checked.

    Parameters
    ----------
    solver : str

    Returns
    -------
    frozenset or None
    """
    module = SOLVERS.get(solver).module if solver in SOLVERS else None
    if module == "osqp":
        import osqp

        names = {a for a in dir(osqp.OSQP().ext.OSQPSettings()) if not a.startswith("_")}
        names.add("polish")
    elif module == "clarabel":
        import clarabel

        names = {a for a in dir(clarabel.DefaultSettings())
                 if not a.startswith("_") and a != "default"}
    else:
        return None
    if SOLVERS.get(solver).via_cvxpy:
        names.update(_CVXPY_KEYWORDS)
    return frozenset(names)


def _check_solver_options(solver: str, options: object) -> None:
    if not isinstance(options, dict):
        raise ParameterError(f"solver_options must be a dict; got {short(options)}")
    if not options:  # nothing to check: the solver's module need not be imported
        return
    valid = _solver_option_names(solver)
    if valid is None:
        return
    unknown = sorted(short(k, 40) for k in options if k not in valid)
    if unknown:
        raise ParameterError(
            f"unknown solver_options for solver {solver!r}: {', '.join(unknown[:10])}; "
            f"valid names: {', '.join(sorted(valid))}")


def _check_polish(polish: str | None) -> None:
    if polish is None:
        return
    if polish not in POLISH_METHODS:
        raise ParameterError(
            f"polish must be None or one of {', '.join(map(repr, POLISH_METHODS))}; "
            f"got {short(polish)}")
    check_polish_available(polish)
