"""Names of the SCP variants, in a module with no heavy imports.

:mod:`sqp_tan.scenario` validates against these without importing CVXPY (the
Fisher models have their own registry, :mod:`sqp_tan.fisher_models`).
"""

#: solvers that bypass CVXPY (see :mod:`sqp_tan.qp_osqp`); QP models only
RAW_SOLVERS = ("osqp-raw",)
