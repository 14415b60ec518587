"""Stage 3, planning: the deterministic problem ``P_CF^l`` and its SCP.

The particle OCP and its costs (:mod:`.problem`), the SCP models of the Fisher
term (:mod:`.fisher_models`), the trust-region SCP driver (:mod:`.scp`) with its
options (:mod:`.options`), trust region (:mod:`.trust_region`), convex
subproblems (:mod:`.subproblem`, :mod:`._qp_osqp`), solver registry
(:mod:`.solvers`), statuses (:mod:`.status`), the optional polish
(:mod:`.polish`) and the closed loop's planners (:mod:`.policies`).

May import: :mod:`sqp_tan.estimation`, :mod:`sqp_tan.world` and the base modules.
"""

from .._lazy import lazy_attributes

# submodules load on first use, so that importing the stage stays cheap
_NAMES: dict = {}
_MODULES = (
    "problem", "fisher_models", "scp", "options", "trust_region", "subproblem", "solvers",
    "policies", "status", "polish",
)
__all__: list = []

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
