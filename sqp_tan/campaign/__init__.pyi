"""Type information for the names this package loads on first use (written by
``python tests/test_typing.py --write-stubs`` from ``_NAMES`` and
``_MODULES``; a test checks it is current)."""

from . import analysis as analysis
from . import cf as cf
from . import config as config
from . import gis as gis
from . import intervals as intervals
from . import plots as plots
from . import runner as runner
from . import scenario as scenario
from . import summary as summary
from . import sweep as sweep
from . import terrain_paths as terrain_paths
from . import toml_file as toml_file
from .config import HORIZONS as HORIZONS
from .config import Campaign as Campaign

__all__ = [
    "Campaign",
    "HORIZONS",
]
