"""Scenarios: every parameter of a closed-loop study, as composed frozen parts.

A :class:`Scenario` is composed of five frozen parts, each validated once, in
its own class, and each owned by the module that uses it:

==============  =============================================  ==================================
part            class                                          keys
==============  =============================================  ==================================
``world``       :class:`~sqp_tan.world.WorldModel`             dt, R, m0, P0, Q, sigma_a, terrain,
                                                               start, target_xy, start_lonlat,
                                                               target_lonlat, dynamics, drag
``costs``       :class:`~sqp_tan.problem.Costs`                alpha, beta, gamma, target, u_max,
                                                               fisher_weights, fisher_cost
``filter``      :class:`~sqp_tan.filter.FilterOptions`         resampling, ess_threshold,
                                                               regularize
``scp``         :class:`~sqp_tan.scp_options.SCPOptions`       solver, fisher_model,
                                                               scp_max_iter (its ``max_iter``),
                                                               seeded_starts
``campaign``    :class:`~sqp_tan.campaign.Campaign`            T, N, Ns, seed, runs, horizon,
                                                               receding_window, planning_set,
                                                               estimator
==============  =============================================  ==================================

The defaults are the parts' own. A scenario is built, read and written with the
flat keys (the TOML keys of docs/contracts.md, SI units): ``Scenario(T=6,
beta=1e-3)``, ``sc.beta``, ``sc.replace(N=500)``, :meth:`Scenario.to_dict`.

>>> sc = Scenario.default()
>>> sc.T, sc.dt, sc.N
(20, 10.0, 2000)
>>> sc2 = sc.replace(beta=1e-3, N=500)
>>> sc2.beta, sc.beta == sc2.beta, sc2.costs.beta, sc2.campaign.N
(0.001, False, 0.001, 500)
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import short, state_vector
from ..errors import ParameterError, ShapeError, TerrainFileError
from ..estimation.filter import FilterOptions
from ..planning.options import SCPOptions
from ..planning.problem import COST_LIMITS, FISHER_COSTS, Costs
from ..world.model import WORLD_LIMITS, WorldModel, implausible_speed
from ..world.state_layout import state_layout
from .config import HORIZONS, Campaign
from .toml_file import read_toml, toml_value
from .toml_file import resolve_relative_paths as _resolve_relative_paths
from .toml_file import terrain_for_toml as _terrain_for_toml

if TYPE_CHECKING:
    from .._typing import PathLike
    from ..world.dynamics import Dynamics
    from ..world.state_layout import StateLayout
    from ..world.terrain import Terrain

__all__ = ["Scenario", "load_scenario", "FISHER_COSTS", "HORIZONS", "KEYS", "RECORDED_KEYS"]

#: physically plausible ranges ``(low, high, unit)`` of the scalar keys (those of
#: the world and of the costs)
LIMITS: dict[str, tuple[float, float, str]] = {**WORLD_LIMITS, **COST_LIMITS}

#: the parts of a scenario: attribute -> class
PARTS: dict[str, type] = {"world": WorldModel, "costs": Costs, "filter": FilterOptions,
                          "scp": SCPOptions, "campaign": Campaign}

#: the flat keys of a scenario (keyword arguments, attributes, TOML keys, the keys
#: of :meth:`Scenario.to_dict`), in file order -> ``(part, field of the part)``
KEYS: dict[str, tuple[str, str]] = {
    "dt": ("world", "dt"), "T": ("campaign", "T"), "N": ("campaign", "N"),
    "Ns": ("campaign", "Ns"), "alpha": ("costs", "alpha"), "beta": ("costs", "beta"),
    "gamma": ("costs", "gamma"), "seed": ("campaign", "seed"), "runs": ("campaign", "runs"),
    "R": ("world", "R"), "m0": ("world", "m0"), "P0": ("world", "P0"), "Q": ("world", "Q"),
    "sigma_a": ("world", "sigma_a"), "target": ("costs", "target"),
    "u_max": ("costs", "u_max"), "terrain": ("world", "terrain"), "start": ("world", "start"),
    "target_xy": ("world", "target_xy"), "start_lonlat": ("world", "start_lonlat"),
    "target_lonlat": ("world", "target_lonlat"),
    "fisher_weights": ("costs", "fisher_weights"), "fisher_cost": ("costs", "fisher_cost"),
    "fisher_model": ("scp", "fisher_model"), "solver": ("scp", "solver"),
    "horizon": ("campaign", "horizon"), "receding_window": ("campaign", "receding_window"),
    "planning_set": ("campaign", "planning_set"), "dynamics": ("world", "dynamics"),
    "drag": ("world", "drag"), "resampling": ("filter", "resampling"),
    "ess_threshold": ("filter", "ess_threshold"), "regularize": ("filter", "regularize"),
    "bandwidth_scale": ("filter", "bandwidth_scale"),
    "scp_max_iter": ("scp", "max_iter"), "seeded_starts": ("scp", "seeded_starts"),
    "estimator": ("campaign", "estimator"), "converged_n": ("campaign", "converged_n"),
}

#: keys a run record and ``summary.json`` add to a scenario's keys (what was flown,
#: not parameters): :func:`load_scenario` accepts and ignores them
RECORDED_KEYS = ("terrain_source", "scenario_hash", "terrain_georef", "terrain_paths")
#: the TOML table that holds a sweep's grid (``[sweep]``, read by ``sqp-tan sweep``);
#: :func:`load_scenario` ignores it, so one file serves ``run`` and ``sweep``
SWEEP_TABLE = "sweep"


@dataclass(frozen=True, eq=False, init=False)
class Scenario:
    """All parameters of a study, as five frozen parts (use :meth:`replace` for variants).

    Built from parts, from flat keys, or both (a key wins over its part's value);
    each part validates its own keys, the scenario only the rules that join parts
    (``target_xy`` places the costs' target; ``estimator = "mpf"`` needs linear
    dynamics). Every key reads as an attribute, ``sc.beta`` being
    ``sc.costs.beta`` (read-only).

    Parameters
    ----------
    world : WorldModel, optional
        Time step, dynamics, noise, prior, terrain and start placement
        (:class:`~sqp_tan.world.WorldModel`).
    costs : Costs, optional
        Cost weights, target, control bound, Fisher cost
        (:class:`~sqp_tan.problem.Costs`).
    filter : FilterOptions, optional
        The estimator's options (:class:`~sqp_tan.filter.FilterOptions`); a scenario
        sets and records ``resampling``, ``ess_threshold``, ``regularize`` and
        ``bandwidth_scale`` only,
        the others must keep their defaults.
    scp : SCPOptions, optional
        The planner's SCP options (:class:`~sqp_tan.scp_options.SCPOptions`); a
        scenario sets and records ``solver``, ``fisher_model``, ``max_iter`` (key
        ``scp_max_iter``) and ``seeded_starts`` only, the others must keep their
        defaults.
    campaign : Campaign, optional
        Steps, particles, runs, seed, horizon mode, planning set, estimator
        (:class:`~sqp_tan.campaign.Campaign`).
    **keys
        Flat keys (:data:`KEYS`), e.g. ``T=6, beta=1e-3, solver="clarabel"``; see the
        parts for their meaning, units and defaults.

    Raises
    ------
    TypeError
        An unknown keyword.
    ParameterError, ShapeError, UnknownNameError
        A value its part refuses.
    """

    world: WorldModel
    costs: Costs
    filter: FilterOptions
    scp: SCPOptions
    campaign: Campaign

    def __init__(self, *, world: WorldModel | None = None, costs: Costs | None = None,
                 filter: FilterOptions | None = None,  # noqa: A002 - the part's name
                 scp: SCPOptions | None = None, campaign: Campaign | None = None,
                 **keys: Any) -> None:
        given: dict[str, Any] = {"world": world, "costs": costs, "filter": filter, "scp": scp,
                                 "campaign": campaign}
        part: Any
        unknown = [k for k in keys if k not in KEYS]
        if unknown:
            raise TypeError(f"Scenario() got unexpected keyword argument(s) "
                            f"{', '.join(short(k, 40) for k in unknown[:10])}; valid keys: "
                            f"{', '.join(KEYS)} (or the parts {', '.join(PARTS)})")
        by_part: dict[str, dict[str, Any]] = {name: {} for name in PARTS}
        for key, value in keys.items():
            part, name = KEYS[key]
            by_part[part][name] = value
        for name, cls in PARTS.items():
            part = given[name]
            if part is None:
                part = cls(**by_part[name])
            elif not isinstance(part, cls):
                raise ParameterError(
                    f"{name} must be a {cls.__name__}; got {type(part).__name__}")
            elif by_part[name]:
                part = dataclasses.replace(part, **by_part[name])  # type: ignore[type-var]
            _only_keyed_fields(name, part)
            object.__setattr__(self, name, part)
        self._join()

    def _join(self) -> None:
        """The rules that join parts."""
        w = self.world
        lay = self.layout
        for name in ("target", "fisher_weights"):
            got = np.shape(getattr(self.costs, name))
            if got != (lay.n_x,):
                where = ("" if lay.is_default() else
                         f" (dynamics {w.dynamics!r}: state {', '.join(lay.names)})")
                raise ShapeError(f"{name} must have shape ({lay.n_x}); got shape {got}{where}")
        if not lay.is_default():
            state_vector("target", self.costs.target, lay.units)
        hor = list(lay.horizontal)
        if w.target_xy is not None and tuple(self.costs.target[hor]) != w.target_xy:
            target = np.array(self.costs.target)
            target[hor] = w.target_xy
            object.__setattr__(self, "costs", dataclasses.replace(self.costs, target=target))
        if self.campaign.estimator == "mpf" and not lay.is_default():
            raise ParameterError(
                f"estimator 'mpf' needs the 6-state position-velocity layout; dynamics "
                f"{w.dynamics!r} has the state {', '.join(lay.names)}: use estimator 'pf'")
        if self.campaign.estimator == "mpf" and not bool(  # ("auto" picks pf for these)
                getattr(w.dynamics_model(), "is_linear", False)):
            raise ParameterError(
                f"estimator 'mpf' needs linear dynamics; dynamics {w.dynamics!r} is not "
                "linear: use estimator 'pf'")

    def __getattr__(self, name: str) -> Any:
        # the flat keys: sc.beta is sc.costs.beta (called only for names not found)
        try:
            part, field_name = KEYS[name]
        except KeyError:
            raise AttributeError(
                f"'Scenario' object has no attribute {name!r}") from None
        return getattr(object.__getattribute__(self, part), field_name)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Scenario):
            return NotImplemented
        return all(getattr(self, n) == getattr(other, n) for n in PARTS)

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True, default=str))

    def __repr__(self) -> str:
        default = Scenario.default()
        changed = [f"{k}={short(v)}" for k, v in self.to_dict().items()
                   if default.to_dict().get(k) != v]
        return f"Scenario({', '.join(changed)})"

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The flat keys, in file order (:data:`KEYS`).

        Returns
        -------
        tuple of str
        """
        return tuple(KEYS)

    # ------------------------------------------------------------------ presets
    @classmethod
    def default(cls, **overrides: Any) -> Scenario:
        """The embedded default: analytic hilly map, a few quick runs (``sqp-tan run``)."""
        return cls(**overrides)

    @classmethod
    def paper(cls, **overrides: Any) -> Scenario:
        """The paper's size: T=20, dt=10 s, N=10^4, N_s=100, 50 runs, with the jitter's
        bandwidth at half Silverman's (``bandwidth_scale = 0.5``: at N = 10^4 it keeps
        the filter closer to the exact posterior and lowers the fisher/straight ratio
        on two sets of worlds; at the default N = 2000 it is over-confident,
        ``docs/results.md``). The same as ``examples/paper.toml``."""
        kw: dict[str, Any] = dict(T=20, dt=10.0, N=10_000, Ns=100, runs=50, bandwidth_scale=0.5)
        kw.update(overrides)
        return cls(**kw)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some keys (or whole parts) changed, validated again.

        Parameters
        ----------
        **changes
            Flat keys (``beta=1e-3``) or parts (``world=WorldModel(...)``).

        Returns
        -------
        Scenario
        """
        parts = {name: changes.pop(name, getattr(self, name)) for name in PARTS}
        return Scenario(**parts, **changes)

    # ------------------------------------------------------------------ models
    def dynamics_model(self) -> Dynamics:
        """The :class:`~sqp_tan.dynamics.Dynamics` of this scenario: ``self.world.dynamics_model()``
        (the factory registered under ``dynamics`` gets the world)."""
        return self.world.dynamics_model()

    @property
    def layout(self) -> StateLayout:
        """The :class:`~sqp_tan.world.state_layout.StateLayout` of the dynamics model."""
        return state_layout(self.world.dynamics_model())

    def terrain_model(self) -> Terrain:
        """The :class:`~sqp_tan.terrain.Terrain` of this scenario (loaded once, cached).

        A raster file read with rasterio is read only over the window the flight
        can reach once start and target are placed (:func:`sqp_tan.geo.terrain_window`).
        """
        from ..world.geo import terrain_window
        from ..world.terrain_io import load_terrain
        from .terrain_cache import cached_terrain

        window = terrain_window(self)
        if window is None:
            return cached_terrain(self.terrain, load_terrain)
        return cached_terrain((self.terrain, window),
                               lambda key: load_terrain(key[0], window=key[1]))

    def horizon_length(self, l: int) -> int:
        """:meth:`Campaign.horizon_length <sqp_tan.campaign.Campaign.horizon_length>`."""
        return self.campaign.horizon_length(l)

    def fisher_steps(self, l: int) -> int | None:
        """:meth:`Campaign.fisher_steps <sqp_tan.campaign.Campaign.fisher_steps>`."""
        return self.campaign.fisher_steps(l)

    # ------------------------------------------------------------------ I/O
    def to_dict(self) -> dict[str, Any]:
        """Plain-Python dict of every key (lists for arrays), as in ``summary.json``.

        Keys added after campaigns were recorded (``start_lonlat``, ``target_lonlat``,
        ``converged_n``, ``bandwidth_scale``) appear only when they differ from the value
        those campaigns flew (unset, or 1.0), so their scenario hash is what it was.
        """
        out: dict[str, Any] = {}
        for key, (part, name) in KEYS.items():
            v = getattr(getattr(self, part), name)
            if key in _ADDED_KEYS and _same(v, _ADDED_KEYS[key]):
                continue
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = list(v)
            out[key] = v
        return out

    def to_toml(self, path: PathLike | None = None) -> str:
        """TOML text of this scenario; written to ``path`` when given.

        The file holds the parameters a user sets, so that editing one means what
        it says: ``Q`` is written only when it is not the one derived from
        ``sigma_a`` (so editing ``sigma_a`` changes the process noise). ``start``
        and ``target_xy``, when set, override ``m0[0:2]`` and ``target[0:2]``
        in the file as in the scenario. A terrain file is
        written relative to ``path``'s folder (absolute without ``path``), as
        :func:`load_scenario` reads it. Loading the file gives back an equal
        scenario.

        Parameters
        ----------
        path : path-like, optional
            Write the text there.

        Returns
        -------
        str
            The TOML text.
        """
        lines = ["# sqp_tan scenario (SI units)"]
        skip = set()
        if np.array_equal(self.Q, self.world.derived_Q()):
            skip.add("Q")
        for key, v in self.to_dict().items():
            if v is None or key in skip:
                continue
            if key == "terrain":
                v = _terrain_for_toml(v, path)
            lines.append(f"{key} = {toml_value(v)}")
        text = "\n".join(lines) + "\n"
        if path is not None:
            from .._io import atomic_write

            # UTF-8 whatever the locale: TOML files are UTF-8 (read_toml reads them so)
            atomic_write(path, lambda fh: fh.write(text.encode("utf-8")), binary=True,
                         suffix=".toml")
        return text

    def check_on_map(self, terrain: Terrain | None = None) -> Scenario:
        """Refuse a flight off its map or too low or high for an altimeter; return ``self``.

        The rules are :mod:`sqp_tan.campaign.map_checks`: start and target on the
        map, a map as wide as the prior, the region the flight covers mostly on the
        map (a warning when a quarter of it is off), and a start above the ground
        and at most 15 km above it.

        Parameters
        ----------
        terrain : Terrain, optional
            Default :meth:`terrain_model`. A terrain without an ``extent``
            (an analytic map, defined everywhere) accepts any position.

        Returns
        -------
        Scenario

        Raises
        ------
        ParameterError
            A point off the map, a map narrower than the prior, a flight mostly off
            the map, a start in the ground or beyond an altimeter's range.
        """
        from .map_checks import check_on_map

        check_on_map(self, self.terrain_model() if terrain is None else terrain)
        return self

    def implausible_speed(self) -> str | None:
        """Why the flight asks for an implausible speed, or ``None``.

        The straight line from the start to the target in ``T dt`` (the speed the
        placed geometry flies) and the initial speed must not exceed
        :data:`MAX_CRUISE`, the speed of sound: faster than a drone flies, and the
        sign of a start, target, ``T`` or ``dt`` that is not what was meant.

        Returns
        -------
        str or None
        """
        return implausible_speed(self.m0, self.target, self.T, self.dt, self.layout)

    def placed_on(self, terrain: Terrain) -> Scenario:
        """Start and target placed from a map's extent (unless given explicitly).

        Start 10% of the width in from the west edge, target 10% in from the east
        edge, both on the middle row; the initial velocity flies the straight line
        in ``T dt``; altitude 500 m above the highest point of the map. A dynamics
        model with ``from_position_velocity`` (the fixed-wing aircraft) gets that
        state converted into its own (airspeed, heading, flight-path angle).
        """
        ext = getattr(terrain, "extent", None)
        if ext is None:
            return self
        x0, x1, y0, y1 = ext
        w = x1 - x0
        ym = 0.5 * (y0 + y1)
        start = self.start if self.start is not None else (x0 + 0.1 * w, ym)
        tgt = self.target_xy if self.target_xy is not None else (x1 - 0.1 * w, ym)
        vel = (np.asarray(tgt) - np.asarray(start)) / (self.T * self.dt)
        lay = self.layout
        zmax = (float(np.max(terrain.z)) if hasattr(terrain, "z")
                else float(self.m0[lay.height]))
        # a model whose state is not (position, velocity) converts (e.g. fixed-wing)
        convert = getattr(self.dynamics_model(), "from_position_velocity", None)
        if lay.is_default() or convert is not None:
            m0 = np.array([start[0], start[1], zmax + 500.0, vel[0], vel[1], 0.0])
            target = np.array([tgt[0], tgt[1], zmax + 500.0, vel[0], vel[1], 0.0])
            if convert is not None:
                m0, target = convert(m0), convert(target)
        else:   # another layout: the position placed, the other components kept
            m0, target = np.array(self.m0), np.array(self.target)
            for x, xy in ((m0, start), (target, tgt)):
                x[list(lay.horizontal)] = xy
                x[lay.height] = zmax + 500.0
            vel_idx = [lay.names.index(v) for v in ("v1", "v2") if v in lay.names]
            if len(vel_idx) == 2:
                m0[vel_idx] = vel
                target[vel_idx] = vel
        return self.replace(m0=m0, target=target, start=tuple(start), target_xy=tuple(tgt))


#: default instances of the parts whose fields a scenario records only in part
_DEFAULT_PARTS: dict[str, Any] = {}


def _only_keyed_fields(name: str, part: Any) -> None:
    """Refuse a part whose fields without a scenario key differ from their defaults
    (the scenario's files, ``to_dict`` and hash would silently lose them)."""
    keyed = {f for p, f in KEYS.values() if p == name}
    fields = [f.name for f in dataclasses.fields(part) if f.name not in keyed]
    if not fields:
        return
    if name not in _DEFAULT_PARTS:
        _DEFAULT_PARTS[name] = PARTS[name]()
    default = _DEFAULT_PARTS[name]
    changed = [f for f in fields if not _same(getattr(part, f), getattr(default, f))]
    if changed:
        raise ParameterError(
            f"a Scenario records only the keyed fields of its {name} part "
            f"({', '.join(sorted(keyed))}); {', '.join(changed)} differ from the "
            f"defaults of {type(part).__name__} and would be lost in its files and hash: "
            f"pass such options to the {type(part).__name__} users directly")


def _same(a: object, b: object) -> bool:
    try:
        return bool(a == b)
    except ValueError:  # arrays inside
        return False


#: keys added after campaigns were written -> the value every earlier campaign flew;
#: :meth:`Scenario.to_dict` leaves a key out at that value (so those campaigns' scenario
#: hash is what it was): ``None`` (unset) for the optional ones
_ADDED_KEYS: dict[str, Any] = {"start_lonlat": None, "target_lonlat": None,
                               "converged_n": None, "bandwidth_scale": 1.0}


_FILE_GEOMETRY_KEYS = ("m0", "target", "start", "target_xy", "start_lonlat", "target_lonlat")


def load_scenario(path: PathLike | None = None, **overrides: Any) -> Scenario:
    """Read a TOML scenario; keyword arguments override its values.

    Parameters
    ----------
    path : str or path-like, optional
        TOML file with the keys of :class:`Scenario` (docs/contracts.md), or a
        campaign's ``summary.json`` (its ``scenario``; a terrain file is found
        relative to the summary first, then by its absolute path, then as given,
        and must hold the heights the campaign recorded:
        :mod:`sqp_tan.campaign.terrain_paths`). ``None`` starts from
        :meth:`Scenario.default`.
    **overrides
        Key values that win over the file (``None`` values are ignored, so a
        command line can pass its unset options through).

    Notes
    -----
    The keys a run adds to its scenario (:data:`RECORDED_KEYS`:
    ``terrain_source``, ``scenario_hash``, ``terrain_georef``) are accepted and
    ignored, in a file as in the overrides, so the ``scenario`` of a
    ``summary.json`` or of a run file reads back as it is:
    ``load_scenario(**summary["scenario"])`` gives the scenario that was flown.
    A ``[sweep]`` table (the grid of ``sqp-tan sweep``) is ignored too.

    A relative terrain file named in the TOML (``terrain = "maps/hills.npz"``)
    is found relative to the TOML file's folder, not to the current directory,
    so a scenario and its map can be moved together. A ``terrain`` override is
    used as given (relative to the current directory).

    Returns
    -------
    Scenario
        When the terrain is a file or a named gridded map (one with an extent,
        e.g. ``"jacksboro"``) and neither the file
        nor the overrides place the start and target (``m0``/``start``,
        ``target``/``target_xy``), they are placed from the map's extent
        (:meth:`Scenario.placed_on`).
    """
    data: dict[str, Any] = {}
    digest = None
    if path is not None:
        p = Path(path)
        if p.is_dir():
            raise ParameterError(f"scenario file {str(p)!r} is a directory, not a TOML file")
        if not p.is_file():
            raise ParameterError(f"scenario file {str(p)!r} does not exist")
    if path is not None and p.suffix.lower() == ".json":
        from .terrain_paths import summary_scenario

        data = summary_scenario(p)
        digest = data.pop("_terrain_digest", None)
    elif path is not None:
        data = read_toml(p)
        _resolve_relative_paths(data, p.parent)
    data.pop(SWEEP_TABLE, None)  # the grid of ``sqp-tan sweep``, not a scenario key
    data.update({k: v for k, v in overrides.items() if v is not None})
    for key in RECORDED_KEYS:  # what a run recorded, not a parameter
        data.pop(key, None)
    unknown = sorted(set(data) - set(KEYS))
    if unknown:
        names = ", ".join(short(k, 40) if not isinstance(k, str) or len(k) > 40 else k
                          for k in unknown[:10])
        more = f" (and {len(unknown) - 10} more)" if len(unknown) > 10 else ""
        raise ParameterError(
            f"unknown scenario key(s) {names}{more}; "
            f"valid keys: {', '.join(sorted(KEYS))}")
    sc = Scenario(**data)
    from ..world.terrain import terrain_names

    # a terrain file or a named gridded map (it has an extent): place start and target
    if sc.terrain not in terrain_names() or sc.terrain_model().extent is not None:
        given = {k for k in _FILE_GEOMETRY_KEYS if k in data}
        if not ({"m0", "start", "start_lonlat"} & given
                and {"target", "target_xy", "target_lonlat"} & given):
            placed = sc.placed_on(sc.terrain_model())
            # keep whatever was given explicitly
            keep: dict[str, Any] = {}
            if {"m0", "start", "start_lonlat"} & given:
                keep.update(m0=sc.m0, start=sc.start)
            if {"target", "target_xy", "target_lonlat"} & given:
                keep.update(target=sc.target, target_xy=sc.target_xy)
            sc = placed.replace(**keep) if keep else placed
        sc.check_on_map()
    if digest is not None:
        _check_digest(sc, digest)
    return sc


def _check_digest(sc: Scenario, digest: str) -> None:
    """The terrain file found for a summary must hold the map it recorded."""
    from ..loop.provenance import terrain_digest

    if terrain_digest(sc.terrain_model()) != digest:
        raise TerrainFileError(f"the terrain file {sc.terrain!r} found for the summary holds "
                               "other heights than the campaign flew over (content digest "
                               "differs)")
