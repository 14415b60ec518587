"""Methods of the comparison: the registry, SCP, scipy and IPOPT entries."""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..registry import Registry
from .results import MethodResult

if TYPE_CHECKING:
    from ..planning.problem import ParticleOCP


@dataclass(frozen=True)
class Method:
    """A named method of the comparison.

    Attributes
    ----------
    name : str
    family : str
        ``"scp"``, ``"ipopt"`` or ``"scipy"`` (used by the plot and the goal summary).
    run : callable ``(ocp, context) -> MethodResult``
        ``context`` is a dict shared by the methods on one instance (earlier answers
        are under ``context["answers"][name]``).
    needs : tuple of str
        Methods that must run first on the same instance.
    optional : str
        Name of an optional dependency (``"casadi"``); the method is skipped with a
        message when it is missing.
    description : str
    """

    name: str
    family: str
    run: Callable
    needs: tuple = ()
    optional: str = ""
    description: str = ""


#: Registry ``name -> Method`` (in registration order).
METHODS = Registry("comparison method", ordered=True)


def register_method(method: Method) -> Method:
    """Add a :class:`Method` to :data:`METHODS` under ``method.name``."""
    if not isinstance(method, Method):
        raise TypeError("register_method expects a Method")
    return METHODS.register(method.name, method)


def method_names() -> list[str]:
    """Names of the registered methods, in registration order."""
    return METHODS.names()


def default_methods() -> list[str]:
    """Every registered method (CasADi ones are skipped at run time if it is missing)."""
    return method_names()


def _get_method(name: str) -> Method:
    return METHODS.get(name)


# ----------------------------------------------------------------------------- SCP
def _scp_method(solver: str, model: str, seeded: bool) -> Callable:
    def run(ocp: ParticleOCP, context: dict[str, Any]) -> MethodResult:
        from ..planning.options import SCPOptions
        from ..planning.scp import solve_scp

        u0 = context["u0"]
        max_iter = context.get("scp_max_iter", SCPOptions().max_iter)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            res = solve_scp(ocp, u0, solver=solver, fisher_model=model,
                            seeded_starts=seeded, max_iter=max_iter)
            wall = time.perf_counter() - t0
        return MethodResult(u=np.asarray(res.u, float), cost=float(res.cost), time_s=wall,
                            nit=int(res.nit), success=bool(res.success),
                            message=f"{res.status} ({res.start})")

    return run


def _scp_solvers() -> list[str]:
    from ..planning.solvers import SOLVERS

    return [name for name in ("osqp", "clarabel", "osqp-raw") if name in SOLVERS]


def _register_scp() -> None:
    for seeded in (False, True):
        for solver in _scp_solvers():
            for model in ("linear", "gauss-newton", "hessian", "inv-pos"):
                if model == "inv-pos" and solver != "clarabel":
                    continue
                name = f"scp-{solver}-{model}" + ("+seeded" if seeded else "")
                register_method(Method(
                    name, "scp", _scp_method(solver, model, seeded),
                    description=f"solve_scp(solver={solver!r}, fisher_model={model!r}, "
                                f"seeded_starts={seeded})"))


# ----------------------------------------------------------------------------- scipy
def _scipy_method(kind: str) -> Callable:
    def run(ocp: ParticleOCP, context: dict[str, Any]) -> MethodResult:
        from scipy.optimize import Bounds, minimize

        u0 = context["u0"].ravel()
        shape = ocp.shape
        bounds = Bounds(np.full(u0.size, -ocp.u_max), np.full(u0.size, ocp.u_max))
        # the same scale for every method: f / |f(u0)| keeps the tolerances relative
        c0 = max(abs(ocp.cost(u0.reshape(shape))), 1e-12)

        def fun(x: np.ndarray) -> tuple[float, np.ndarray]:
            ev = ocp.evaluate(x.reshape(shape), derivatives=True)
            return ev.cost / c0, ev.grad / c0  # type: ignore[operator,return-value]

        opts = (dict(maxiter=1000, ftol=1e-12) if kind == "SLSQP"
                else dict(maxiter=3000, gtol=1e-10, xtol=1e-12))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            res = minimize(fun, u0, jac=True, method=kind, bounds=bounds, options=opts)
            wall = time.perf_counter() - t0
        u = ocp.clip(res.x.reshape(shape))
        return MethodResult(u=u, cost=float(ocp.cost(u)), time_s=wall, nit=int(res.nit),
                            success=bool(res.success), message=str(res.message)[:60])

    return run


def _register_scipy() -> None:
    register_method(Method("slsqp", "scipy", _scipy_method("SLSQP"),
                           description="scipy.optimize.minimize(method='SLSQP'), bounds, "
                                       "analytic gradient"))
    register_method(Method("trust-constr", "scipy", _scipy_method("trust-constr"),
                           description="scipy.optimize.minimize(method='trust-constr'), "
                                       "bounds, analytic gradient, BFGS Hessian"))


def _ipopt_method(formulation: str, hessian: str, start: str | None = None) -> Callable:
    def run(ocp: ParticleOCP, context: dict[str, Any]) -> MethodResult:
        from .casadi_model import build_casadi_problem

        prob = build_casadi_problem(ocp, formulation, hessian)
        u0 = context["u0"] if start is None else context["answers"][start]
        return prob.solve(ocp, u0)

    return run


def _register_ipopt() -> None:
    for form in ("condensed", "lifted"):
        for hess in ("exact", "lbfgs"):
            register_method(Method(
                f"ipopt-{form}-{hess}", "ipopt", _ipopt_method(form, hess), optional="casadi",
                description=f"CasADi + IPOPT, {form} formulation, "
                            f"{'exact Hessian' if hess == 'exact' else 'L-BFGS'}"))
    register_method(Method(
        "ipopt-condensed-exact@scp", "ipopt",
        _ipopt_method("condensed", "exact", start="scp-osqp-hessian"),
        needs=("scp-osqp-hessian",), optional="casadi",
        description="CasADi + IPOPT (condensed, exact Hessian) started from the answer of "
                    "scp-osqp-hessian; its time excludes the SCP's"))


_register_scp()
_register_ipopt()
_register_scipy()
