"""Provenance of a run: what determines it, as digests, and the hash a campaign resumes by.

A campaign reuses a finished run file only when :func:`scenario_hash` is
unchanged: the scenario (but ``runs`` and ``converged_n``), the terrain's data
(:func:`terrain_digest`, by contents and by the class's published name, never by
the file it was read from or the module the class lives in), every option object
and the package version.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
from typing import TYPE_CHECKING, Any

import numpy as np

from .._moved import published_name
from ..estimation.estimators import estimator_name, planning_set_rule
from .options import ClosedLoopOptions

if TYPE_CHECKING:
    from ..world.terrain import Terrain

__all__ = ["scenario_hash", "run_provenance", "terrain_digest", "scenario_terrain",
           "record_dict", "dependency_versions", "NUMERIC_DEPENDENCIES", "version_changes"]

#: the packages whose versions can move a run's numbers (recorded in every run file)
NUMERIC_DEPENDENCIES = ("numpy", "scipy", "cvxpy", "osqp", "clarabel", "numba")


def scenario_terrain(sc: Any) -> Terrain:
    """The scenario's terrain model, ``sc.terrain_model()`` (loaded once, cached).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    Terrain
    """
    return sc.terrain_model()


def record_dict(sc: Any) -> dict[str, Any]:
    """``sc.to_dict()`` with ``estimator`` and ``planning_set`` resolved (``"auto"``: the
    dynamics' estimator, the estimator's rule), as hashed and recorded: a resolved name
    and its ``"auto"`` spelling fly the same run."""
    return {**sc.to_dict(), "estimator": estimator_name(sc), "planning_set": planning_set_rule(sc)}


def terrain_digest(terrain: Terrain) -> str:
    """A hash of what a terrain model computes from: its class and its public data.

    Grid maps are hashed by their arrays (``x``, ``y``, ``z``: the heights read
    from the file, not the file's name), analytic maps by their parameters.

    Parameters
    ----------
    terrain : Terrain

    Returns
    -------
    str
        16 hex digits.
    """
    key = id(terrain)
    hit = _DIGESTS.get(key)
    if hit is not None and hit[0] is terrain:
        return hit[1]
    # the class by its published name (``sqp_tan.terrain.DefaultTerrain``), not by the
    # module it lives in: moving a class to another file must not make runs stale
    h = hashlib.sha256(published_name(type(terrain)).encode())
    _feed(h, {k: v for k, v in vars(terrain).items()
              if not k.startswith("_") and k != "source"}, depth=0)
    digest = h.hexdigest()[:16]
    if len(_DIGESTS) > 32:
        _DIGESTS.clear()
    _DIGESTS[key] = (terrain, digest)
    return digest


_DIGESTS: dict[int, tuple[Any, str]] = {}


def _feed(h: hashlib._Hash, v: object, depth: int) -> None:
    """Feed a plain value, array or container into hash ``h`` (type-tagged)."""
    if isinstance(v, np.ndarray):
        h.update(f"<a {v.dtype.str} {v.shape}>".encode())
        h.update(np.ascontiguousarray(v).tobytes())
    elif isinstance(v, dict):
        h.update(b"<d>")
        for k in sorted(v, key=str):
            h.update(str(k).encode())
            _feed(h, v[k], depth + 1)
    elif isinstance(v, (list, tuple)):
        h.update(f"<l {len(v)}>".encode())
        for x in v:
            _feed(h, x, depth + 1)
    elif v is None or isinstance(v, (bool, int, float, str, np.generic)):
        h.update(f"<{type(v).__name__} {v!r}>".encode())
    elif hasattr(v, "__dict__") and depth < 3:
        h.update(f"<o {type(v).__qualname__}>".encode())
        _feed(h, {k: x for k, x in vars(v).items() if not k.startswith("_")}, depth + 1)
    else:
        h.update(f"<{type(v).__qualname__}>".encode())


def run_provenance(sc: Any, options: ClosedLoopOptions | None = None) -> dict[str, str]:
    """Digests of everything that determines run ``r`` of a scenario.

    Parameters
    ----------
    sc : Scenario
    options : ClosedLoopOptions, optional
        Default ``ClosedLoopOptions()``.

    Returns
    -------
    dict
        ``scenario`` (every field but ``runs`` and ``converged_n``: neither changes
        run ``r``, so a campaign can be extended and resumed), ``terrain``
        (:func:`terrain_digest` of the loaded map), ``options`` (the closed-loop
        options and the defaults of the SCP, trust-region and filter options) and
        ``version`` (the package version).
    """
    from .. import __version__

    d = record_dict(sc)
    d.pop("runs", None)
    d.pop("converged_n", None)  # a campaign option: the runs do not depend on it
    try:
        digest = terrain_digest(scenario_terrain(sc))
    except Exception:  # noqa: BLE001 - the hash must not fail where the terrain does
        digest = "unloadable:" + str(sc.terrain)
    opts = {"closed_loop": dataclasses.asdict(options or ClosedLoopOptions()),
            **_option_defaults()}

    def sha(obj: object) -> str:
        text = json.dumps(obj, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    return {"scenario": sha(d), "terrain": digest, "options": sha(opts),
            "version": str(__version__)}


#: the fixed values the SCP fields a scenario sets take in the hash of the SCP
#: defaults (they are hashed with the scenario itself): the defaults the hash was
#: defined with, so the hash of a run does not change with the defaults of those
#: fields and finished runs resume
_SCENARIO_SET_SCP: dict[str, Any] = dict(solver="osqp", fisher_model="hessian", max_iter=30,
                                         seeded_starts=False)


@functools.cache
def _option_defaults() -> dict[str, str]:
    """The defaults of the option classes a run uses but the scenario does not set."""
    from ..estimation.filter import FilterOptions
    from ..planning.options import SCPOptions

    return {"scp_defaults": _repr_without(SCPOptions(**_SCENARIO_SET_SCP), _ADDED_NOOP),
            "filter_defaults": _repr_without(FilterOptions(), _ADDED_FILTER_NOOP)}


#: option fields added after the hash was defined, with the value at which they change
#: nothing: left out of the hashed text at that value, so that old runs still resume
#: (``metric`` is a field of the nested ``TrustRegionOptions``)
_ADDED_NOOP = {"polish": None, "metric": "control"}
#: the same for the filter options (the regularisation alternatives of issue 24)
_ADDED_FILTER_NOOP = {"bandwidth": "global", "local_k": 64, "move": "jitter", "mh_steps": 1}


def _repr_without(options: Any, noop: dict[str, Any]) -> str:
    """The dataclass ``repr`` of ``options`` without the fields at their no-op value
    (nested option dataclasses likewise)."""
    def text(v: object) -> str:
        return _repr_without(v, noop) if dataclasses.is_dataclass(v) else repr(v)

    parts = [f"{f.name}={text(getattr(options, f.name))}" for f in dataclasses.fields(options)
             if f.repr and not (f.name in noop and getattr(options, f.name) == noop[f.name])]
    return f"{type(options).__name__}({', '.join(parts)})"


def scenario_hash(sc: Any, options: ClosedLoopOptions | None = None) -> str:
    """A short hash of everything that determines a single run's result.

    The hash of :func:`run_provenance`: the scenario (except ``runs``), the
    terrain's data, the options and the package version. A campaign reuses a run
    file only when this hash is unchanged.

    Parameters
    ----------
    sc : Scenario
    options : ClosedLoopOptions, optional

    Returns
    -------
    str
        16 hex digits.
    """
    text = json.dumps(run_provenance(sc, options), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


@functools.cache
def dependency_versions() -> dict[str, str | None]:
    """The versions that can move a run's numbers: the numerical packages, Python, platform.

    Read from the installed distributions' metadata (nothing is imported).

    Returns
    -------
    dict
        ``numpy``, ``scipy``, ``cvxpy``, ``osqp``, ``clarabel``, ``numba`` (None when not
        installed), ``python`` (``3.11.7``) and ``platform`` (``Linux-x86_64``).
    """
    import platform
    from importlib import metadata

    out: dict[str, str | None] = {}
    for name in NUMERIC_DEPENDENCIES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    out["python"] = platform.python_version()
    out["platform"] = f"{platform.system()}-{platform.machine()}"
    return out


def version_changes(recorded: dict, current: dict | None = None) -> dict[str, tuple]:
    """``name -> (recorded, current)`` for every recorded version that differs now.

    Parameters
    ----------
    recorded : dict
        A run file's ``versions`` (empty for a file that recorded none: no change
        can be told, and none is reported).
    current : dict, optional
        Default :func:`dependency_versions`.

    Returns
    -------
    dict
    """
    current = dependency_versions() if current is None else current
    return {k: (v, current.get(k)) for k, v in (recorded or {}).items()
            if current.get(k) != v}
