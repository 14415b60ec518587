"""Stage 4, the loop: one closed-loop run of the paper's Algorithm 1.

The run itself (:mod:`.closed_loop`), its options (:mod:`.options`), its random
streams (:mod:`.streams`), its collaborators (:mod:`.parts`), the run record
(:mod:`.record`), provenance and content hashes (:mod:`.provenance`) and an
estimator replayed on a fixed flight (:mod:`.fixed_flight`).

May import: :mod:`sqp_tan.planning`, :mod:`sqp_tan.estimation`,
:mod:`sqp_tan.world` and the base modules.
"""

from .._lazy import lazy_attributes

# submodules load on first use, so that importing the stage stays cheap
_NAMES: dict = {}
_MODULES = ("closed_loop", "options", "streams", "parts", "record", "provenance",
            "fixed_flight")
__all__: list = []

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
