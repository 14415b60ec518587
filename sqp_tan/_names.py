"""Names of the SCP variants, in a module with no heavy imports.

:mod:`sqp_tan.scenario` validates against these, and the command line lists
them in ``--help``, without importing CVXPY.
"""

#: SCP models of the Fisher term
FISHER_MODELS = ("linear", "gauss-newton", "hessian", "exact", "bfgs", "inv-pos")

#: solvers that bypass CVXPY (see :mod:`sqp_tan.qp_osqp`); QP models only
RAW_SOLVERS = ("osqp-raw",)
