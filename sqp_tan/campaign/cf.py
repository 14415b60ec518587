"""CF-1.10 metadata of a campaign Dataset: time, state components, flags, statistics, CRS.

:func:`~sqp_tan.campaign.analysis.open_campaign` builds its Dataset with these
pieces and :func:`~sqp_tan.campaign.analysis.write_netcdf` encodes it for a file
(:func:`encode_for_file`), so that CF tools (``cf_xarray``, the CF checker,
Panoply, GDAL) read a campaign without knowing sqp_tan:

* a ``time`` coordinate along ``k`` (``k * dt``, seconds; in the file, seconds
  since a conventional reference, :data:`TIME_REFERENCE`) and ``control_time``
  along ``l``;
* the ``state`` components' names, units and long names (:func:`state_layout`:
  what the run record or the scenario declares, else the 6-state
  position/velocity layout), as the auxiliary coordinates ``state_units`` and
  ``state_long_name``;
* booleans and the ``fallback`` code as CF flags (``flag_values``, an integer
  array, and ``flag_meanings``, space-separated words: :func:`flag_attributes`);
* the statistics of ``summary.json``: the RMSE, the Monte Carlo PCRB
  ``pcrb_mc_std`` and the paired bootstrap intervals
  (:func:`statistics_variables`);
* for a geo-referenced terrain, ``lon``/``lat`` (and the local-frame ``x``/``y``)
  auxiliary coordinates of the true positions and a ``crs`` grid-mapping
  variable (:func:`geo_variables`).

>>> [c.units for c in state_layout()]
['m', 'm', 'm', 'm s-1', 'm s-1', 'm s-1']
>>> squared_units("m s-1")
'm2 s-2'
>>> flag_attributes("fallback")["flag_values"].tolist()
[-1, 0, 1, 2, 3]
"""

from __future__ import annotations

import datetime
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike, DTypeLike

from ..errors import ParameterError

if TYPE_CHECKING:
    import xarray

    from ..world.geo import LocalFrame

__all__ = ["CONVENTIONS", "TIME_REFERENCE", "StateComponent", "DEFAULT_STATE_LAYOUT",
           "state_layout", "squared_units", "flag_attributes", "statistics_variables",
           "geo_variables", "history_line", "encode_for_file"]

#: the ``Conventions`` attribute of a campaign Dataset
CONVENTIONS = "CF-1.10"
#: the reference of the file's time units: the runs have no calendar date, so every
#: run's start is put at this conventional instant (``seconds since ...``)
TIME_REFERENCE = "1970-01-01 00:00:00"


@dataclass(frozen=True)
class StateComponent:
    """One component of the state vector, as a file describes it.

    Parameters
    ----------
    name : str
        Label on the ``state`` dimension (``"x1"``).
    units : str or None
        UDUNITS string (``"m s-1"``); None when not declared.
    long_name : str
        What the component is.
    standard_name : str, optional
        Its CF standard name, where one applies.
    """

    name: str
    units: str | None
    long_name: str
    standard_name: str | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise ParameterError(f"a state component needs a name; got {self.name!r}")


#: the 6-state position/velocity layout of the built-in dynamics (positions in the
#: terrain's frame: east and north in a geo-referenced local frame; the altitude in
#: the terrain's vertical datum)
DEFAULT_STATE_LAYOUT = (
    StateComponent("x1", "m", "position x1 (east in a geo-referenced frame)"),
    StateComponent("x2", "m", "position x2 (north in a geo-referenced frame)"),
    StateComponent("x3", "m", "altitude x3 (the terrain heights' datum)"),
    StateComponent("v1", "m s-1", "velocity v1 (along x1)"),
    StateComponent("v2", "m s-1", "velocity v2 (along x2)"),
    StateComponent("v3", "m s-1", "vertical velocity v3"),
)


def _lookup(source: Any, key: str) -> Any:
    """``source[key]`` or ``source.key``, also in a run record's ``scenario`` dict."""
    for obj in (source, getattr(source, "scenario", None)):
        if obj is None:
            continue
        value = obj.get(key) if isinstance(obj, Mapping) else getattr(obj, key, None)
        if value is not None:
            return value
    return None


def _component(c: StateComponent | Mapping[str, Any] | Sequence[Any]) -> StateComponent:
    if isinstance(c, StateComponent):
        return c
    if isinstance(c, Mapping):
        return StateComponent(name=c["name"], units=c.get("units"),
                              long_name=c.get("long_name", c["name"]),
                              standard_name=c.get("standard_name"))
    name, units, *rest = c
    return StateComponent(name, units, *(rest or [name]))


def _declared_layout(source: Any) -> tuple[StateComponent, ...] | None:
    layout = _lookup(source, "state_layout")
    if layout is not None:
        return tuple(_component(c) for c in layout)
    names = _lookup(source, "state_names")
    if names is None:
        return None
    names = list(names)
    units = list(_lookup(source, "state_units") or [None] * len(names))
    longs = list(_lookup(source, "state_long_names") or names)
    if not len(units) == len(longs) == len(names):
        raise ParameterError(f"state_names, state_units and state_long_names differ in length "
                             f"({len(names)}, {len(units)}, {len(longs)})")
    return tuple(StateComponent(n, u, ln) for n, u, ln in zip(names, units, longs, strict=True))


def state_layout(source: Any = None, n: int | None = None) -> tuple[StateComponent, ...]:
    """Names, units and long names of the state components.

    Parameters
    ----------
    source : RunResult, Scenario, dict, dynamics model or None
        Where a layout may be declared: a ``state_layout`` (a sequence of
        :class:`StateComponent`, of dicts with ``name``, ``units``, ``long_name``
        and optionally ``standard_name``, or of ``(name, units[, long_name])``),
        or ``state_names`` with ``state_units`` (and optionally
        ``state_long_names``), as a key, an attribute or in a run record's
        ``scenario``.
    n : int, optional
        The number of components the arrays have: a declared layout of another
        length is refused; without a declaration, 6 gives
        :data:`DEFAULT_STATE_LAYOUT` and any other ``n`` the generic names
        ``s1..sn`` without units.

    Returns
    -------
    tuple of StateComponent

    Raises
    ------
    ParameterError
        A declared layout whose length is not ``n``.
    """
    declared = _declared_layout(source)
    if declared is not None:
        if n is not None and len(declared) != n:
            raise ParameterError(f"the declared state layout has {len(declared)} components "
                                 f"({', '.join(c.name for c in declared)}); the arrays have {n}")
        return declared
    if n is None or n == len(DEFAULT_STATE_LAYOUT):
        return DEFAULT_STATE_LAYOUT
    return tuple(StateComponent(f"s{i + 1}", None, f"state component {i + 1}")
                 for i in range(n))


_UNIT_TOKEN = re.compile(r"^([A-Za-z]+)(-?\d+)?$")


def squared_units(units: str | None) -> str | None:
    """The UDUNITS string of the square of ``units`` (``"m s-1"`` -> ``"m2 s-2"``).

    Parameters
    ----------
    units : str or None

    Returns
    -------
    str or None
        ``None`` for ``None``; ``"(u)^2"`` for a string that is not a product of
        powers of plain symbols.
    """
    if units is None or units == "1":
        return units
    parts = []
    for tok in units.split():
        m = _UNIT_TOKEN.match(tok)
        if m is None:
            return f"({units})^2"
        parts.append(f"{m.group(1)}{2 * int(m.group(2) or 1)}")
    return " ".join(parts)


#: flag meanings of the boolean variables (``flag_values`` 0 1)
_BOOL_MEANINGS = {
    "measured": "not_used used",
    "resampled": "not_resampled resampled",
    "collapse_detected": "no_collapse collapse_detected",
    "scp_success": "no_success success",
    "seeded": "not_seeded seeded",
    "present": "no_run_file run_file",
}
#: the ``fallback`` codes (-1: the pair has no run file)
_FALLBACK = ((-1, "no_run_file"), (0, "planned_control"), (1, "previous_plan_shifted"),
             (2, "straight_guidance"), (3, "zero_acceleration"))


def flag_attributes(name: str, dtype: DTypeLike = np.int8) -> dict[str, Any]:
    """CF flag attributes of a variable: ``flag_values`` (an integer array of
    ``dtype``) and ``flag_meanings`` (space-separated words); ``{}`` if it has none.

    Parameters
    ----------
    name : str
        A boolean run-record field (``measured``, ``resampled``,
        ``collapse_detected``, ``scp_success``, ``seeded``), ``present`` or
        ``fallback``.
    dtype : dtype
        The integer type the variable has in the file (booleans: int8).

    Returns
    -------
    dict
    """
    if name == "fallback":
        return {"flag_values": np.array([v for v, _ in _FALLBACK], dtype=dtype),
                "flag_meanings": " ".join(w for _, w in _FALLBACK)}
    if name in _BOOL_MEANINGS:
        return {"flag_values": np.array([0, 1], dtype=dtype),
                "flag_meanings": _BOOL_MEANINGS[name]}
    return {}


# ----------------------------------------------------------------------------- statistics
_COMPONENTS = ("x1", "x2", "horizontal")
_SCALARS = {
    "rmse_horizontal_time_avg": ("time average of the horizontal RMSE over runs", "m"),
    "rmse_horizontal_final": ("horizontal RMSE over runs at k = T", "m"),
    "nees_pooled_mean": ("mean NEES over runs and steps (1 when consistent)", "1"),
}
_RATIOS = {
    "rmse_horizontal_time_avg": "fisher / straight ratio of the time-averaged horizontal RMSE",
    "rmse_horizontal_final": "fisher / straight ratio of the final horizontal RMSE",
    "target_miss_mean": "fisher / straight ratio of the mean target miss",
}


def _dig(block: Any, *keys: str) -> Any:
    for k in keys:
        if not isinstance(block, Mapping) or block.get(k) is None:
            return None
        block = block[k]
    return block


#: ``get(policy block)``: a value of a policy's block of the summary, or None
_Get = Callable[[Mapping[str, Any]], Any]


def _per_policy(summary: Mapping[str, Any], policies: Sequence[str], shape: tuple[int, ...],
                get: _Get) -> np.ndarray:
    """``(policy, *shape)`` float array of ``get(policy block)`` (NaN where missing)."""
    out = np.full((len(policies), *shape), np.nan)
    for i, p in enumerate(policies):
        value = get(_dig(summary, "policies", p) or {})
        if value is not None:
            arr = np.asarray(value, dtype=np.float64)   # a JSON null becomes NaN
            if arr.shape == tuple(shape):
                out[i] = arr
    return out


def _stack(block: Any, keys: Sequence[str], *tail: str) -> np.ndarray | None:
    """``block[key][*tail]`` for each key, stacked on the last axis (None if any missing)."""
    parts = [_dig(block, k, *tail) for k in keys]
    if any(p is None for p in parts):
        return None
    return np.stack([np.asarray(p, dtype=np.float64) for p in parts], axis=-1)


def _key(name: str) -> _Get:
    """The getter ``b -> b.get(name)`` (a policy's scalar)."""
    return lambda b: b.get(name)


def _key_interval(name: str) -> _Get:
    """The getter of a policy's interval of the scalar ``name``."""
    return lambda b: _dig(b, "intervals", name)


def _rmse_interval_end(end: str) -> _Get:
    """The getter of the ``end`` (``low``, ``high``) of a policy's RMSE intervals,
    ``(k, component)``."""
    return lambda b: _stack(_dig(b, "intervals", "rmse"), _COMPONENTS, end)


def _interval_attrs(what: str, units: str, level: float) -> dict[str, str]:
    return {"long_name": f"{100 * float(level):g}% paired bootstrap interval of {what}",
            "units": units}


def statistics_variables(summary: dict[str, Any], policies: Sequence[str], nk: int
                         ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The statistics of a campaign's summary as Dataset variables.

    Parameters
    ----------
    summary : dict
        The content of ``summary.json`` (:func:`~sqp_tan.campaign.summary.summarize`).
    policies : sequence of str
        The Dataset's ``policy`` labels.
    nk : int
        ``T + 1``.

    Returns
    -------
    (dict, dict)
        The data variables (``name -> (dims, data, attrs)``: ``rmse``,
        ``rmse_interval``, ``pcrb_mc_std`` over ``(policy, k, component)``,
        ``rmse_over_pcrb_horizontal_interval``, the per-policy scalars
        ``rmse_horizontal_time_avg``, ``rmse_horizontal_final``,
        ``nees_pooled_mean`` with their ``_interval``, and, with both ``fisher``
        and ``straight``, the ``ratio_*`` scalars with theirs) and the global
        attributes of the interval method (``interval_*``). Missing values are NaN.
    """
    meta = summary.get("intervals") or {}
    level = meta.get("confidence_level", 0.95)
    dv: dict[str, Any] = {}
    dv["rmse"] = (("policy", "k", "component"),
                  _per_policy(summary, policies, (nk, 3),
                              lambda b: _stack(_dig(b, "rmse"), _COMPONENTS)),
                  {"long_name": "RMSE over runs of the position error", "units": "m",
                   "ancillary_variables": "rmse_interval"})
    dv["rmse_interval"] = (("policy", "k", "component", "interval"), np.stack(
        [_per_policy(summary, policies, (nk, 3), _rmse_interval_end(e))
         for e in ("low", "high")], axis=-1), _interval_attrs("the RMSE", "m", level))
    dv["pcrb_mc_std"] = (("policy", "k", "component"),
                         _per_policy(summary, policies, (nk, 3),
                                     lambda b: _stack(_dig(b, "pcrb_mc_std"), _COMPONENTS)),
                         {"long_name": "Monte Carlo posterior CRB sqrt(diag J^-1) over the "
                                       "runs' true states: the bound on the RMSE",
                          "units": "m"})
    dv["rmse_over_pcrb_horizontal_interval"] = (("policy", "k", "interval"), _per_policy(
        summary, policies, (nk, 2),
        lambda b: _stack(_dig(b, "intervals", "rmse_over_pcrb_horizontal"), ("low", "high"))),
        _interval_attrs("the horizontal RMSE over pcrb_mc_std (the PCRB held at its value)",
                        "1", level))
    for name, (what, units) in _SCALARS.items():
        dv[name] = (("policy",), _per_policy(summary, policies, (), _key(name)),
                    {"long_name": what, "units": units,
                     "ancillary_variables": f"{name}_interval"})
        dv[f"{name}_interval"] = (("policy", "interval"), _per_policy(
            summary, policies, (2,), _key_interval(name)),
            _interval_attrs(what, units, level))
    comp = summary.get("comparison")
    if comp:
        for name, what in _RATIOS.items():
            ci = _dig(comp, "intervals", name)
            dv[f"ratio_{name}"] = ((), np.float64(np.nan if comp.get(name) is None
                                                  else comp[name]),
                                   {"long_name": what, "units": "1",
                                    "ancillary_variables": f"ratio_{name}_interval"})
            dv[f"ratio_{name}_interval"] = (("interval",), np.asarray(
                ci if ci is not None else [np.nan, np.nan], dtype=np.float64),
                _interval_attrs(what, "1", level))
    attrs = {f"interval_{k}": v for k, v in meta.items()
             if k in ("method", "confidence_level", "n_resamples", "seed", "definition")}
    return dv, attrs


# ----------------------------------------------------------------------------- geo
def _lonlat(frame: LocalFrame, xy: np.ndarray) -> np.ndarray:
    """``(lon, lat)`` on a new last axis of positions ``xy[..., 2]`` (NaN stays NaN)."""
    out = np.full(xy.shape, np.nan)
    ok = np.all(np.isfinite(xy), axis=-1)
    if ok.any():
        out[ok] = frame.to_lonlat(xy[ok, 0], xy[ok, 1]).T
    return out


def geo_variables(frame: LocalFrame, x_true: ArrayLike, x_est: ArrayLike, target: ArrayLike,
                  crs_source: str | None = None
                  ) -> tuple[dict[str, Any], dict[str, Any], dict[str, str]]:
    """Longitude/latitude coordinates and the ``crs`` grid mapping of a campaign.

    Parameters
    ----------
    frame : LocalFrame
        The terrain's local frame (:func:`~sqp_tan.geo.scenario_frame`).
    x_true, x_est : arrays (policy, run, T+1, >= 2)
        True and estimated states (positions first, metres of the frame).
    target : array (policy, run, >= 2)
    crs_source : str, optional
        The raster's own CRS (recorded as the attribute ``terrain_crs``).

    Returns
    -------
    (coords, data_vars, attrs)
        Coordinates ``lon``, ``lat`` (degrees, WGS 84) and ``x``, ``y``
        (``projection_x_coordinate``, metres of the frame) of the true positions
        over ``(policy, run, k)``; data variables ``crs`` (its attributes:
        ``pyproj.CRS.to_cf()`` of the frame), ``lon_est``, ``lat_est``,
        ``target_lon``, ``target_lat``; global attributes naming the frame.
    """
    dims = ("policy", "run", "k")
    X = np.asarray(x_true, dtype=np.float64)
    ll_true = _lonlat(frame, X[..., :2])
    ll_est = _lonlat(frame, np.asarray(x_est, dtype=np.float64)[..., :2])
    ll_tgt = _lonlat(frame, np.asarray(target, dtype=np.float64)[..., :2])
    deg = ({"units": "degrees_east", "standard_name": "longitude"},
           {"units": "degrees_north", "standard_name": "latitude"})
    coords = {
        "lon": (dims, ll_true[..., 0], {**deg[0], "long_name": "longitude of the true position"}),
        "lat": (dims, ll_true[..., 1], {**deg[1], "long_name": "latitude of the true position"}),
        "x": (dims, X[..., 0], {"standard_name": "projection_x_coordinate", "units": "m",
                                "long_name": "true position east in the local frame (x1)"}),
        "y": (dims, X[..., 1], {"standard_name": "projection_y_coordinate", "units": "m",
                                "long_name": "true position north in the local frame (x2)"}),
    }
    cf = {k: v for k, v in frame.crs().to_cf().items() if v is not None}
    data_vars = {
        "crs": ((), np.int32(0), cf),
        "lon_est": (dims, ll_est[..., 0], {"units": "degrees_east",
                                           "long_name": "longitude of the estimate"}),
        "lat_est": (dims, ll_est[..., 1], {"units": "degrees_north",
                                           "long_name": "latitude of the estimate"}),
        "target_lon": (("policy", "run"), ll_tgt[..., 0],
                       {"units": "degrees_east", "long_name": "longitude of the target"}),
        "target_lat": (("policy", "run"), ll_tgt[..., 1],
                       {"units": "degrees_north", "long_name": "latitude of the target"}),
    }
    attrs = {"local_frame": frame.proj4}
    if crs_source:
        attrs["terrain_crs"] = str(crs_source)
    return coords, data_vars, attrs


# ----------------------------------------------------------------------------- file
def history_line(what: str) -> str:
    """One line of the ``history`` attribute: a UTC time stamp, the package and ``what``."""
    from .. import __version__

    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
    return f"{now}: sqp_tan {__version__} {what}"


_TIME_COORDS = ("time", "control_time")


def encode_for_file(ds: xarray.Dataset, engine: str) -> xarray.Dataset:
    """A copy of a campaign Dataset as it goes into a netCDF file.

    The time coordinates get their CF units (``seconds since`` :data:`TIME_REFERENCE`,
    proleptic Gregorian calendar: xarray reads them back as dates, or as seconds
    with ``decode_times=False``); for netCDF-3 (``engine="scipy"``) booleans become
    int8 and 64-bit integers int32 (their ``flag_values`` with them); the write is
    added to ``history``.

    Parameters
    ----------
    ds : xarray.Dataset
    engine : str
        The xarray engine that writes the file.

    Returns
    -------
    xarray.Dataset
    """
    ds = ds.copy()
    for name in _TIME_COORDS:
        if name in ds.coords:
            ds[name].attrs.update(units=f"seconds since {TIME_REFERENCE}",
                                  calendar="proleptic_gregorian",
                                  comment="seconds since the start of the run; the runs have "
                                          "no calendar date, so the start is put at the "
                                          "reference instant")
    for v in ds.variables.values():
        if v.dtype.kind in "UO":
            # strings as UTF-8 character arrays, which every netCDF reader knows
            # (variable-length strings are netCDF-4 only, and some CF tools refuse them)
            v.encoding["dtype"] = "S1"
    if engine == "scipy":
        # netCDF-3 has no booleans and no 64-bit integers: store them as int8 / int32
        for key, v in list(ds.variables.items()):
            if v.dtype == bool:
                ds[key] = v.astype(np.int8)
                ds[key].attrs.update(v.attrs)
            elif v.dtype.kind in "iu" and v.dtype.itemsize > 4:
                ds[key] = v.astype(np.int32)
                ds[key].attrs.update(v.attrs)
                if "flag_values" in v.attrs:
                    ds[key].attrs["flag_values"] = np.asarray(v.attrs["flag_values"], np.int32)
    line = history_line(f"write_netcdf (engine {engine})")
    old = ds.attrs.get("history")
    ds.attrs["history"] = line + ("\n" + old if old else "")
    return ds
