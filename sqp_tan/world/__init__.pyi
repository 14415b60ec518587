"""Type information for the names this package loads on first use (written by
``python tests/test_typing.py --write-stubs`` from ``_NAMES`` and
``_MODULES``; a test checks it is current)."""

from . import bspline as bspline
from . import dem as dem
from . import derivative_check as derivative_check
from . import dynamics as dynamics
from . import fixed_wing as fixed_wing
from . import geo as geo
from . import grid_files as grid_files
from . import infomap as infomap
from . import measurement as measurement
from . import model as model
from . import raster as raster
from . import style as style
from . import symbolic as symbolic
from . import terrain as terrain
from . import terrain_io as terrain_io
from .model import WORLD_LIMITS as WORLD_LIMITS
from .model import WorldModel as WorldModel

__all__ = [
    "WorldModel",
    "WORLD_LIMITS",
]
