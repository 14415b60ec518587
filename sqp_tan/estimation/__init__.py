"""Stage 2, estimation: what the drone knows about where it is.

Particle filters (:mod:`.filter`, :mod:`.mpf`) with their options
(:mod:`.options`), weights and resampling schemes (:mod:`._weights`,
:mod:`.resampling`), the planner's particle set
(:mod:`.planning_set`), the estimator registry (:mod:`.estimators`), Fisher
information and its control derivatives (:mod:`.fisher`), the posterior
Cramér-Rao bound (:mod:`.pcrb`) and the exact Kalman filter (:mod:`.kalman`).

May import: :mod:`sqp_tan.world` and the base modules.
"""

from .._lazy import lazy_attributes

# submodules load on first use, so that importing the stage stays cheap
_NAMES: dict = {}
_MODULES = ("options", "filter", "mpf", "resampling", "planning_set", "estimators", "fisher",
            "pcrb", "kalman")
__all__: list = []

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
