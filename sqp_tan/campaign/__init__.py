"""Stage 5, campaigns: many runs, their configuration, summary, analysis and figures.

The campaign part of a scenario (:mod:`.config`), scenarios (:mod:`.scenario`),
the campaign runner (:mod:`.runner`), ``summary.json`` (:mod:`.summary`) with its
paired bootstrap intervals (:mod:`.intervals`), parameter sweeps (:mod:`.sweep`),
the xarray view (:mod:`.analysis`) with its CF metadata (:mod:`.cf`), the GeoJSON
export (:mod:`.gis`) and the figures (:mod:`.plots`).

May import: every stage below (:mod:`sqp_tan.loop`, :mod:`sqp_tan.planning`,
:mod:`sqp_tan.estimation`, :mod:`sqp_tan.world`) and the base modules; only the
command line (:mod:`sqp_tan.cli`) and :mod:`sqp_tan.compare` sit above it.
"""

from .._lazy import lazy_attributes

# submodules load on first use, so that importing the stage stays cheap
_NAMES = {"config": ("Campaign", "HORIZONS")}
_MODULES = ("config", "scenario", "runner", "summary", "intervals", "sweep", "analysis",
            "cf", "gis", "plots", "terrain_paths", "toml_file")
# the names of the flat layout's module ``sqp_tan.campaign``, which this package replaces
__all__ = ["Campaign", "HORIZONS"]

__getattr__, __dir__ = lazy_attributes(__name__, _NAMES, _MODULES, __all__, globals())
