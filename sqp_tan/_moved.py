"""The module paths of earlier releases, kept importable (internal).

Until release 0.2 the package was flat (``sqp_tan.scp``, ``sqp_tan.filter``, ...).
The modules now live in one subpackage per stage of the method (``world``,
``estimation``, ``planning``, ``loop``, ``campaign``). :data:`MOVED` maps each old
module name to its new home; :class:`_OldPathFinder`, installed on
``import sqp_tan``, makes ``import sqp_tan.scp`` (and ``from sqp_tan.scp import
solve_scp``) return the very module object of ``sqp_tan.planning.scp``, so
scripts written against the old layout, pickles that name old paths and
monkeypatches of module attributes keep working. The package's own code imports
only the new paths (a test holds that).

The table is also the stable *published* name of a class for content hashes
(:func:`published_name`): the digest of a terrain must not change because its
class moved to another file.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.util
import sys
from collections.abc import Sequence
from importlib.machinery import ModuleSpec
from types import ModuleType

__all__ = ["MOVED", "install", "published_name"]

#: old module name (under ``sqp_tan``) -> its module now
MOVED: dict[str, str] = {
    # world
    "dynamics": "world.dynamics", "measurement": "world.measurement", "terrain": "world.terrain",
    "dem": "world.dem", "raster": "world.raster", "grid_files": "world.grid_files",
    "terrain_io": "world.terrain_io", "geo": "world.geo", "infomap": "world.infomap",
    "world": "world.model",
    # estimation
    "filter": "estimation.filter", "mpf": "estimation.mpf", "_weights": "estimation._weights",
    "resampling": "estimation.resampling", "planning_set": "estimation.planning_set",
    "estimators": "estimation.estimators", "fisher": "estimation.fisher",
    "pcrb": "estimation.pcrb", "kalman": "estimation.kalman",
    # planning
    "problem": "planning.problem", "fisher_models": "planning.fisher_models",
    "scp": "planning.scp", "scp_options": "planning.options",
    "trust_region": "planning.trust_region", "subproblem": "planning.subproblem",
    "_qp_osqp": "planning._qp_osqp", "solvers": "planning.solvers",
    "policies": "planning.policies",
    # loop
    "closed_loop": "loop.closed_loop", "loop_parts": "loop.parts", "run_record": "loop.record",
    "fixed_flight": "loop.fixed_flight",
    # campaign
    "campaign": "campaign.config", "scenario": "campaign.scenario",
    "experiments": "campaign.runner", "campaign_summary": "campaign.summary",
    "analysis": "campaign.analysis", "plots": "campaign.plots",
}

_OLD_OF = {new: old for old, new in MOVED.items()}


class _OldPathFinder(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Resolves ``sqp_tan.<old>`` to the module ``sqp_tan.<new>`` (the same object)."""

    def find_spec(self, fullname: str, path: Sequence[str] | None = None,
                  target: ModuleType | None = None) -> ModuleSpec | None:
        head, _, old = fullname.partition(".")
        if head != "sqp_tan" or old not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def __init__(self) -> None:
        self._specs: dict[str, ModuleSpec | None] = {}

    def create_module(self, spec: ModuleSpec) -> ModuleType:
        module = importlib.import_module(f"sqp_tan.{MOVED[spec.name.partition('.')[2]]}")
        # the import system sets __spec__ on what this returns: keep the real one
        self._specs.setdefault(module.__name__, module.__spec__)
        return module

    def exec_module(self, module: ModuleType) -> None:
        module.__spec__ = self._specs[module.__name__]


#: ``campaign`` and ``world`` are packages now (the finder comes after the path
#: finder, which finds them first); their ``__init__`` re-exports the old names
_FINDER = _OldPathFinder()


def install() -> None:
    """Put the finder on ``sys.meta_path`` (once)."""
    if _FINDER not in sys.meta_path:
        sys.meta_path.append(_FINDER)


def published_name(cls: type) -> str:
    """``module.qualname`` of a class under the path it was first published at.

    For the package's own classes that is the module path of the flat layout
    (``sqp_tan.terrain.DefaultTerrain``), whatever file the class lives in now;
    for any other class, its actual module path.
    """
    module = cls.__module__
    if module.startswith("sqp_tan."):
        module = "sqp_tan." + _OLD_OF.get(module[len("sqp_tan."):], module[len("sqp_tan."):])
    return f"{module}.{cls.__qualname__}"
