"""Solver comparison on instances of ``P_CF^l`` (issue 5).

Every method gets the same deterministic problem (a
:class:`~sqp_tan.problem.ParticleOCP`), starts from
:meth:`~sqp_tan.problem.ParticleOCP.straight_guidance` (unless its name says
otherwise) and is scored by the *true* cost ``ocp.cost(u)`` of its answer:

* ``scp-<solver>-<model>[+seeded]``: :func:`sqp_tan.scp.solve_scp` with OSQP,
  Clarabel (and the raw-OSQP fast path ``osqp-raw`` when
  :data:`sqp_tan.solvers.SOLVERS` has it) for each Fisher model;
* ``ipopt-<condensed|lifted>-<exact|lbfgs>``: CasADi + IPOPT on the same
  nonlinear problem, built once per problem shape with particles, weights,
  noise, ``J0``, target and costs as parameters (the terrain written
  symbolically); ``ipopt-condensed-exact@scp`` starts from the answer of
  ``scp-osqp-hessian``;
* ``slsqp``, ``trust-constr``: :func:`scipy.optimize.minimize` with
  ``ocp.cost`` and the analytic ``ocp.gradient`` and box bounds.

:func:`run_comparison` times each method (one untimed warm-up call, then the
median of ``repeats`` calls; CasADi build time is reported apart) and returns
one row per (instance, method); :func:`write_outputs` writes a CSV, a markdown
table and a cost-vs-time plot. Instances of the paper's size come from a
recorded closed-loop flight (:func:`make_instances`) and are saved to ``.npz``
(:func:`save_instances`, :func:`load_instances`) so a comparison can be re-run
on exactly the same problems.

>>> import numpy as np
>>> ocp = small_instance(beta=1e-3, seed=0)
>>> ocp.n, ocp.particles.shape
(5, (10, 6))
>>> rows = run_comparison([ocp], methods=["scp-osqp-hessian", "slsqp"], repeats=1,
...                       progress=False)
>>> [r["method"] for r in rows], all(r["ratio"] >= 1.0 for r in rows)
(['scp-osqp-hessian', 'slsqp'], True)
"""


from .._lazy import lazy_attributes

# names load on first use, so that ``sqp-tan --help`` does not import CVXPY or CasADi
_NAMES = {
    "casadi_model": ("CasadiProblem", "CasadiUnavailable", "build_casadi_problem"),
    "cli": ("add_compare_parser", "compare_command", "main"),
    "instances": ("load_instances", "make_instances", "save_instances", "small_instance"),
    "methods": ("METHODS", "Method", "default_methods", "method_names", "register_method"),
    "results": ("MethodResult",),
    "runner": ("markdown_table", "pivot_markdown", "read_rows", "run_comparison",
               "summarize_goals", "write_outputs"),
}
_MODULES = ("casadi_model", "cli", "instances", "methods", "results", "runner")

__all__ = [
    "MethodResult",
    "Method",
    "METHODS",
    "register_method",
    "method_names",
    "default_methods",
    "CasadiUnavailable",
    "CasadiProblem",
    "build_casadi_problem",
    "small_instance",
    "make_instances",
    "save_instances",
    "load_instances",
    "run_comparison",
    "summarize_goals",
    "write_outputs",
    "read_rows",
    "markdown_table",
    "pivot_markdown",
    "add_compare_parser",
    "compare_command",
    "main",
]

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
