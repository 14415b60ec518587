"""Stage 1, the world: what the drone flies over and how it moves and measures.

Vehicle dynamics (:mod:`.dynamics`, checked by :mod:`.derivative_check`), the
altimeter (:mod:`.measurement`), terrain models and maps (:mod:`.terrain`,
:mod:`.dem` with its B-splines :mod:`.bspline`, :mod:`.grid_files`,
:mod:`.raster`, :mod:`.terrain_io`), the geo-referenced local frame (:mod:`.geo`),
the information map (:mod:`.infomap`), the figure style (:mod:`.style`) and the
world part of a scenario (:mod:`.model`).

May import: the package's base modules (``errors``, ``registry``, ``_validation``,
``_io``, ``_progress``) only. Nothing here knows about filters, planners or loops.
"""

from .._lazy import lazy_attributes

# submodules load on first use, so that importing the stage stays cheap
_NAMES = {"model": ("WorldModel", "WORLD_LIMITS")}
_MODULES = (
    "dynamics", "measurement", "terrain", "dem", "bspline", "raster", "grid_files",
    "terrain_io", "geo", "infomap", "model", "style", "derivative_check", "symbolic",
    "fixed_wing",
)
# the names of the flat layout's module ``sqp_tan.world``, which this package replaces
__all__ = ["WorldModel", "WORLD_LIMITS"]

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
