"""A campaign as one labelled array: :func:`open_campaign` returns an ``xarray.Dataset``.

The run files of a campaign (``<out>/runs/<policy>_<r>.npz``, written by
:func:`~sqp_tan.experiments.run_campaign`) become one Dataset, so that a
statistic is one line of xarray instead of a loop over files::

    ds = sqp_tan.open_campaign("sqp_tan_out")
    err_h = ds.error.sel(state=["x1", "x2"])
    rmse_h = np.sqrt((err_h ** 2).sum("state").mean("run"))   # (policy, k)

Dimensions:

* ``policy`` (e.g. ``fisher``, ``straight``), ``run`` (the run index ``r``);
* ``k = 0..T``: the filter's steps (measurement ``z[k]``, estimate after it);
* ``l = 0..T-1``: the receding steps (the control applied between ``k = l``
  and ``k = l + 1``, and the SCP solve that chose it);
* ``state``: the components of the model's state layout
  (:class:`~sqp_tan.world.state_layout.StateLayout`, recorded in the run files):
  ``x1, x2, x3, v1, v2, v3`` for the 6-state models (or the run records' declared
  layout, if any: :func:`~sqp_tan.campaign.cf.state_layout`); ``control = u1, u2, u3``;
  ``event``;
* ``component = x1, x2, horizontal`` and ``interval = low, high`` (the statistics).

Coordinates besides the dimensions: ``time`` over ``k`` (``k dt``, seconds),
``control_time`` over ``l``, ``state_units`` (UDUNITS) and ``state_long_name`` over
``state``; for a geo-referenced terrain ``lon``, ``lat``, ``x``, ``y`` over
``(policy, run, k)`` (the true positions).

Variables (a missing ``(policy, run)`` pair is NaN, -1, ``False`` or ``""``;
``present`` says which pairs exist): ``x_true``, ``x_est``, ``error``
(``x_est - x_true``), ``P_diag`` (the estimate's covariance diagonal),
``pcrb_std`` (the filter-conditioned bound ``sqrt(diag(J^-1))``), ``z``,
``measured``, ``ess``, ``ess_final``, ``nees``, ``resampled``,
``tempering_stages``, ``collapse_detected`` over ``k``;
``u``, ``scp_nit``, ``scp_success``, ``scp_status``, ``scp_cost``,
``scp_time``, ``solver_time``, ``step_time``, ``seeded``, ``fallback`` over
``l``; ``events`` (counts), ``wall_time``, ``target``, ``target_miss``; the
statistics of ``summary.json`` (``rmse``, ``pcrb_mc_std``, the intervals, the
ratios: :func:`~sqp_tan.campaign.cf.statistics_variables`); for a geo-referenced
terrain ``crs``, ``lon_est``, ``lat_est``, ``target_lon``, ``target_lat``.
Attributes: ``Conventions`` (``CF-1.10``), ``history``, ``scenario`` (the
scenario as JSON text), ``scenario_hash``, ``sqp_tan_version`` (of the package
that opened the campaign), ``interval_*`` (the bootstrap's settings) and, when
``summary.json`` describes the run files, ``summary_sqp_tan_version`` (of the one
that wrote it). Every variable and coordinate has CF attributes
(:mod:`sqp_tan.campaign.cf`); the file layout is in ``docs/contracts.md``.

xarray is the optional extra ``sqp_tan[analysis]``; the command
``sqp-tan export OUT --netcdf campaign.nc`` writes the same Dataset to netCDF
(:func:`write_netcdf`).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable, Sequence
from operator import attrgetter
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from .._typing import PathLike
from ..errors import ParameterError
from ..world.state_layout import POSITION_VELOCITY_LAYOUT

if TYPE_CHECKING:
    from types import ModuleType

    import xarray

    from ..loop.record import RunResult
    from ..world.state_layout import StateLayout
    from .cf import StateComponent

    #: a Dataset variable or coordinate: ``(dims, data, attrs)``
    _Variable = tuple[str | tuple[str, ...], Any, dict[str, Any]]
    #: ``get(fn)``: the ``(policy, run, ...)`` array of ``fn(record)`` over the runs
    _Getter = Callable[[Callable[[RunResult], Any]], np.ndarray]
    #: ``var(fn, dims, attrs)``: the variable of ``fn(record)`` over ``(policy, run, *dims)``
    _VarBuilder = Callable[[Callable[[RunResult], Any], tuple[str, ...], dict[str, Any]],
                           _Variable]

__all__ = ["open_campaign", "write_netcdf", "check_netcdf_target", "check_export_target",
           "default_engine",
           "STATE_NAMES", "CONTROL_NAMES", "CONTROL_UNITS"]

#: the first bytes of a netCDF-3 and of a netCDF-4 (HDF5) file
_NETCDF_MAGIC = (b"CDF\x01", b"CDF\x02", b"CDF\x05", b"\x89HDF\r\n\x1a\n")

#: labels of the ``state`` dimension of the 6-state models (positions in m, velocities
#: in m/s); another model's come from its layout
STATE_NAMES = POSITION_VELOCITY_LAYOUT.names
#: labels of the ``control`` dimension (accelerations, m/s^2)
CONTROL_NAMES = ("u1", "u2", "u3")
#: their units (UDUNITS)
CONTROL_UNITS = "m s-2"

#: the run-record arrays over the filter's steps ``k`` and the receding steps ``l``
#: that become variables (their meaning and unit come from the record's schema)
_K_NAMES = ("x_true", "x_est", "z", "measured", "ess", "ess_final", "nees", "resampled",
            "tempering_stages", "collapse_detected")
_L_NAMES = ("u", "scp_nit", "scp_success", "scp_status", "scp_cost", "scp_time",
            "solver_time", "step_time", "seeded", "fallback")


def _variables(names: Iterable[str]) -> dict[str, tuple[tuple[Any, ...], str, str]]:
    """``field -> (dims after (policy, run), meaning, unit)`` from the run-record schema."""
    from ..loop.record import RUN_FIELDS

    out = {}
    for name in names:
        f = RUN_FIELDS[name]
        inner = ({"n_x": ("state",), 3: ("control",)}.get(f.shape[1], ())
                 if len(f.shape) > 1 else ())
        out[name] = ((f.axis, *inner), f.meaning, f.unit)
    return out


def _layout(records: Sequence[RunResult], runs_dir: Path) -> StateLayout:
    """The state layout the records share (refused when they differ)."""
    layouts = {json.dumps(r.layout.to_dict(), sort_keys=True): r.layout for r in records}
    if len(layouts) > 1:
        names = " and ".join(", ".join(lay.names) for lay in layouts.values())
        raise ParameterError(f"{runs_dir} holds runs of different state layouts ({names})")
    return next(iter(layouts.values()))


def _udunits(unit: str) -> str:
    """A layout's unit (``"m/s"``, ``"rad/s^2"``) as UDUNITS (``"m s-1"``, ``"rad s-2"``)."""
    if "/" not in unit:
        return unit
    num, den = unit.split("/", 1)
    base, _, power = den.partition("^")
    return f"{num} {base}-{power or 1}"


def _components(layout: StateLayout, record: RunResult) -> tuple[StateComponent, ...]:
    """The CF description of the state components: a 6-state record's declared layout
    or :data:`~sqp_tan.campaign.cf.DEFAULT_STATE_LAYOUT`; another model's from its
    :class:`~sqp_tan.world.state_layout.StateLayout` (units in UDUNITS)."""
    from .cf import StateComponent, state_layout

    if layout.is_default():
        return state_layout(record, n=layout.n_x)
    return tuple(StateComponent(n, _udunits(u), ln)
                 for n, u, ln in zip(layout.names, layout.units, layout.labels, strict=True))


def _xarray() -> ModuleType:
    try:
        import xarray as xr
    except ImportError as exc:
        raise ImportError(
            "open_campaign needs xarray, the optional extra 'analysis': "
            "pip install 'sqp_tan[analysis]' (or pip install xarray)") from exc
    return xr


def _fill(dtype: np.dtype) -> float | int | bool | str:
    if dtype.kind == "f":
        return np.nan
    if dtype.kind in "iu":
        return -1
    if dtype.kind == "b":
        return False
    return ""


def _grid(values: dict[tuple[str, int], np.ndarray], policies: list[str], runs: list[int],
          shape_dtype: tuple[tuple[int, ...], np.dtype]) -> np.ndarray:
    """A ``(policy, run, ...)`` array from ``{(p, r): array}`` (missing pairs filled)."""
    shape, dtype = shape_dtype
    if dtype.kind in "US":
        dtype = np.dtype(object)
    out = np.full((len(policies), len(runs), *shape), _fill(dtype), dtype=dtype)
    for (p, r), v in values.items():
        out[policies.index(p), runs.index(r)] = v
    if dtype.kind == "O":
        out = out.astype(str)
    return out


def _one_campaign(records: Sequence[RunResult], runs_dir: PathLike) -> list[str]:
    """The scenario hash of the records, refused when there are several (naming what
    differs: the scenario, the terrain, the options or the package version)."""
    hashes = sorted({r.scenario_hash for r in records})
    if len(hashes) > 1:
        parts = {"scenario": "the scenario", "terrain": "the terrain's heights",
                 "options": "the closed-loop options", "version": "the sqp_tan version"}
        differ = [text for key, text in parts.items()
                  if len({json.dumps(r.provenance.get(key), sort_keys=True)
                          for r in records}) > 1]
        what = (f"they differ in {' and '.join(differ)}" if differ
                else f"hashes {', '.join(hashes)}")
        raise ParameterError(f"{runs_dir} holds runs of {len(hashes)} different campaigns "
                             f"({what}); open one campaign at a time, or run the campaign "
                             "again there to recompute the others")
    return hashes


def _summary_of(out: Path, records: list[RunResult], scenario_hash: str
                ) -> tuple[dict, bool]:
    """The campaign's ``summary.json`` when it describes exactly these run files (the
    same scenario hash and run indices per policy), else the summary computed from
    them (:func:`~sqp_tan.campaign.summary.summarize`: the same deterministic numbers)."""
    runs: dict[str, set[int]] = {}
    for r in records:
        runs.setdefault(r.policy, set()).add(r.run_index)
    try:
        summary = json.loads((out / "summary.json").read_text())
        if (summary["scenario"]["scenario_hash"] == scenario_hash
                and {p: set(b["run_indices"]) for p, b in summary["policies"].items()} == runs):
            return summary, True
    except (OSError, ValueError, KeyError, TypeError):
        pass
    from .summary import summarize

    return summarize(records), False


def _state_attrs(layout: Sequence[StateComponent], square: bool = False) -> dict[str, Any]:
    """``units`` when every component has the same one, else a pointer to ``state_units``."""
    from .cf import squared_units

    units = {squared_units(c.units) if square else c.units for c in layout}
    if len(units) == 1 and None not in units:
        return {"units": units.pop()}
    return {"comment": "units per state component: the square of the state_units coordinate"
            if square else "units per state component: the state_units coordinate"}


def _record_variables(var: _VarBuilder, layout: Sequence[StateComponent],
                      records: Sequence[RunResult]
                      ) -> tuple[dict[str, _Variable], list[str]]:
    """The Dataset's variables of the run records (``var(get, dims, attrs)`` builds one)."""
    from ..loop.record import RUN_FIELDS
    from .cf import flag_attributes

    data_vars = {}
    state = _state_attrs(layout)
    for name, (dims, desc, units) in {**_variables(_K_NAMES), **_variables(_L_NAMES)}.items():
        attrs = {"long_name": desc}
        if "state" in dims:
            attrs.update(state)
        elif "control" in dims:
            attrs["units"] = CONTROL_UNITS
        field = RUN_FIELDS[name]
        attrs.update(flag_attributes(name, np.int8 if field.dtype == "bool" else field.dtype))
        if units and "flag_values" not in attrs and not {"state", "control"} & set(dims):
            attrs["units"] = units
        data_vars[name] = var(attrgetter(name), dims, attrs)
    data_vars["error"] = var(lambda rec: rec.error, ("k", "state"),
                             {"long_name": "estimation error x_est - x_true", **state})
    data_vars["P_diag"] = var(lambda rec: np.diagonal(rec.P, axis1=1, axis2=2),
                              ("k", "state"),
                              {"long_name": "diagonal of the particle covariance",
                               **_state_attrs(layout, square=True)})
    data_vars["pcrb_std"] = var(lambda rec: rec.pcrb_std, ("k", "state"),
                                {"long_name": "filter-conditioned bound sqrt(diag(J^-1)) "
                                              "(not the PCRB: see pcrb_mc_std)", **state})
    events = sorted({e for rec in records for e in rec.events})
    data_vars["events"] = var(lambda rec: np.array([int(rec.events.get(e, 0))
                                                    for e in events], dtype=np.int64),
                              ("event",), {"long_name": "event counts of the run",
                                           "units": "1"})
    data_vars["wall_time"] = var(lambda rec: rec.wall_time, (),
                                 {"long_name": "wall time of the run", "units": "s"})
    data_vars["target"] = var(lambda rec: rec.target, ("state",),
                              {"long_name": "target state", **state})
    data_vars["target_miss"] = var(lambda rec: rec.target_miss, (),
                                   {"long_name": "3-D distance of the true final position "
                                                 "to the target", "units": "m"})
    return data_vars, events


def _coords(policies: Sequence[str], runs: Sequence[int], T: int, dt: float,
            layout: Sequence[StateComponent], events: Sequence[str]) -> dict[str, _Variable]:
    """The coordinates, each with its attributes."""
    k, l = np.arange(T + 1), np.arange(T)
    return {
        "policy": ("policy", list(policies), {"long_name": "policy"}),
        "run": ("run", np.array(runs, dtype=np.int64),
                {"long_name": "run index r (run r of every policy flies the same world)",
                 "units": "1"}),
        "k": ("k", k, {"long_name": "filter step k (measurement z[k], estimate after it)",
                       "units": "1"}),
        "l": ("l", l, {"long_name": "receding step l (the control between k = l and "
                                    "k = l + 1)", "units": "1"}),
        "time": ("k", k * dt, {"standard_name": "time", "axis": "T", "units": "s",
                               "long_name": "time of step k since the start of the run"}),
        "control_time": ("l", l * dt, {"units": "s", "long_name": "time of the start of "
                                       "receding step l since the start of the run"}),
        "state": ("state", [c.name for c in layout], {"long_name": "state component"}),
        "state_units": ("state", [c.units or "" for c in layout],
                        {"long_name": "units of the state component (UDUNITS)"}),
        "state_long_name": ("state", [c.long_name for c in layout],
                            {"long_name": "what the state component is"}),
        "control": ("control", list(CONTROL_NAMES),
                    {"long_name": "control component (acceleration)"}),
        "event": ("event", list(events), {"long_name": "event name"}),
        "component": ("component", ["x1", "x2", "horizontal"],
                      {"long_name": "error component of the statistics (horizontal: "
                                    "x1 and x2 together)"}),
        "interval": ("interval", ["low", "high"], {"long_name": "end of the interval"}),
    }


def _add_geo(data_vars: dict[str, _Variable], coords: dict[str, _Variable],
             attrs: dict[str, Any], records: Sequence[RunResult], get: _Getter,
             hor: Any = slice(0, 2)) -> None:
    """lon/lat coordinates and the ``crs`` grid mapping, for a geo-referenced terrain
    (``hor``: the horizontal position's index in the state)."""
    import warnings

    from ..errors import SqpTanError, SqpTanWarning
    from ..world.geo import scenario_frame
    from .cf import geo_variables

    frame = scenario_frame(records[0].scenario)
    if frame is None:
        return
    try:
        c, d, a = geo_variables(frame, get(lambda r: r.x_true[..., hor]),
                                get(lambda r: r.x_est[..., hor]),
                                get(lambda r: r.target[..., hor]),
                                (records[0].scenario.get("terrain_georef") or {}).get("crs"))
    except SqpTanError as exc:   # pyproj missing: the Dataset without lon/lat
        warnings.warn(f"no lon/lat coordinates: {exc}", SqpTanWarning, stacklevel=3)
        return
    coords.update(c)
    data_vars.update(d)
    attrs.update(a)
    for name, (dims, _, vattrs) in data_vars.items():
        if dims[:3] == ("policy", "run", "k") or name in ("target", "target_lon",
                                                           "target_lat"):
            vattrs["grid_mapping"] = "crs"


def open_campaign(out_dir: PathLike) -> xarray.Dataset:
    """The run files of a campaign as one ``xarray.Dataset``.

    Parameters
    ----------
    out_dir : path-like
        The campaign's output directory (the ``--out`` of ``sqp-tan run``, the
        ``out`` of :func:`~sqp_tan.experiments.run_campaign`): its complete run
        files ``runs/*.npz`` are read, and its ``summary.json`` when it describes
        those files (else the summary is computed from them).

    Returns
    -------
    xarray.Dataset
        Dimensions ``policy``, ``run``, ``k``, ``l``, ``state``, ``control``,
        ``event``, ``component``, ``interval``; the variables and attributes
        listed in :mod:`sqp_tan.analysis` (CF-1.10 metadata:
        :mod:`sqp_tan.campaign.cf`).

    Raises
    ------
    ImportError
        xarray is not installed (``pip install 'sqp_tan[analysis]'``).
    ParameterError
        No complete run file in ``out_dir/runs``, or run files of different
        scenarios.
    """
    xr = _xarray()
    from .. import __version__
    from ..loop.record import load_run_files
    from .cf import (
        CONVENTIONS,
        flag_attributes,
        history_line,
        statistics_variables,
    )

    out = Path(out_dir)
    runs_dir = out / "runs"
    # an incomplete, damaged or foreign file is not part of the campaign: skipped with
    # a warning naming it (the verdict every reader of run files shares)
    records = load_run_files(sorted(runs_dir.glob("*.npz")) if runs_dir.is_dir() else [])
    if not records:
        raise ParameterError(f"no complete run file in {runs_dir}; run a campaign there "
                             "first (sqp-tan run --out ...)")
    hashes = _one_campaign(records, runs_dir)
    policies = sorted({r.policy for r in records})
    runs = sorted({r.run_index for r in records})
    T = records[0].T
    if any(r.T != T for r in records):
        raise ParameterError(f"{runs_dir}: runs of different lengths T")
    by_key = {(r.policy, r.run_index): r for r in records}
    layout = _layout(records, runs_dir)

    def get(fn: Callable[[RunResult], Any]) -> np.ndarray:
        vals = {key: np.asarray(fn(rec)) for key, rec in by_key.items()}
        first = next(iter(vals.values()))
        return _grid(vals, policies, runs, (first.shape, first.dtype))

    def var(fn: Callable[[RunResult], Any], dims: tuple[str, ...], attrs: dict[str, Any]
            ) -> tuple[tuple[str, ...], np.ndarray, dict[str, Any]]:
        return (("policy", "run", *dims), get(fn), attrs)

    components = _components(layout, records[0])
    data_vars, events = _record_variables(var, components, records)
    present = np.zeros((len(policies), len(runs)), dtype=bool)
    for p, r in by_key:
        present[policies.index(p), runs.index(r)] = True
    data_vars["present"] = (("policy", "run"), present,
                            {"long_name": "this (policy, run) has a run file",
                             **flag_attributes("present")})
    summary, from_file = _summary_of(out, records, hashes[0])
    stats, stat_attrs = statistics_variables(summary, policies, T + 1)
    data_vars.update(stats)
    attrs = {
        "Conventions": CONVENTIONS,
        "title": "sqp_tan campaign",
        "history": history_line(f"open_campaign({str(out)!r})"),
        "source": str(out.resolve()),
        "scenario": json.dumps(records[0].scenario, sort_keys=True),
        "scenario_hash": hashes[0],
        "sqp_tan_version": __version__,
        **stat_attrs,
    }
    if from_file:
        attrs["summary_sqp_tan_version"] = str(summary.get("sqp_tan_version", "unknown"))
    coords = _coords(policies, runs, T, float(records[0].scenario["dt"]), components,
                     events)
    _add_geo(data_vars, coords, attrs, records, get, layout.horizontal_index)
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def _is_netcdf(path: Path) -> bool:
    try:
        with open(path, "rb") as fh:
            head = fh.read(8)
    except OSError:
        return False
    return any(head.startswith(m) for m in _NETCDF_MAGIC)


def _inside(path: Path, folder: Path) -> bool:
    try:
        path.relative_to(folder)
    except ValueError:
        return False
    return True


def check_export_target(path: PathLike, campaign: PathLike | None = None, *,
                        label: str = "netCDF", example: str = "campaign.nc",
                        recognise: Callable[[Path], bool] | None = None) -> Path:
    """Refuse an export target that cannot be written or would replace a file that
    is not an earlier export of the same kind; create its folder; return the path.

    Parameters
    ----------
    path : path-like
        The target file.
    campaign : path-like, optional
        The campaign folder being exported: nothing in its ``runs/`` folder, its
        ``summary.json`` or its lock file may be the target.
    label : str
        The kind of file, for the messages (``"netCDF"``, ``"GeoJSON"``).
    example : str
        A file name to suggest.
    recognise : callable, optional
        ``recognise(path) -> bool``: whether an existing file is an earlier export
        (which may be replaced); default: a netCDF file.

    Raises
    ------
    ParameterError
        An empty path, an existing folder, a device, a campaign file, or an existing
        file that is not of this kind (it is left as it is).
    OutputDirError
        The folder of ``path`` cannot be created or written.
    """
    from .._io import LOCK_NAME, check_output_dir

    recognise = recognise or _is_netcdf
    if not isinstance(path, (str, Path)) or not str(path).strip():
        raise ParameterError(f"the {label} target must be a file path; got {path!r}")
    p = Path(path)
    shown = str(p)
    if p.is_dir():
        raise ParameterError(f"the {label} target {shown!r} is a folder; give a file name "
                             f"such as {example}")
    if os.path.lexists(p) and not p.is_file():
        raise ParameterError(f"the {label} target {shown!r} exists and is not a regular file")
    if campaign is not None:
        camp = Path(campaign).resolve()
        real = p.resolve()
        if _inside(real, camp / "runs") or real in (camp / "summary.json", camp / LOCK_NAME):
            raise ParameterError(f"the {label} target {shown!r} is a file of the campaign "
                                 f"{str(campaign)!r}; choose another name, e.g. "
                                 f"{str(Path(campaign) / example)!r}")
    if p.is_file() and not recognise(p):
        raise ParameterError(f"the {label} target {shown!r} exists and is not a {label} file; "
                             "it is not replaced: remove it or choose another name")
    check_output_dir(p.parent if str(p.parent) else Path("."), subdirs=())
    return p


def check_netcdf_target(path: PathLike, campaign: PathLike | None = None) -> Path:
    """Refuse a netCDF target that cannot be written or would replace a file that is
    not an earlier netCDF export; create its folder; return the path
    (:func:`check_export_target` for netCDF).

    Parameters
    ----------
    path : path-like
        The target ``.nc`` file.
    campaign : path-like, optional
        The campaign folder being exported: nothing in its ``runs/`` folder, its
        ``summary.json`` or its lock file may be the target.

    Raises
    ------
    ParameterError
        An empty path, an existing folder, a device, a campaign file, or an existing
        file that is not netCDF (it is left as it is).
    OutputDirError
        The folder of ``path`` cannot be created or written.
    """
    return check_export_target(path, campaign)


def default_engine() -> Literal["h5netcdf", "scipy"]:
    """``"h5netcdf"`` (netCDF-4) when h5netcdf and h5py are installed, else ``"scipy"``
    (netCDF-3, needs nothing beyond SciPy)."""
    import importlib.util

    return ("h5netcdf" if all(importlib.util.find_spec(m) for m in ("h5netcdf", "h5py"))
            else "scipy")


def write_netcdf(ds: xarray.Dataset, path: PathLike,
                 engine: Literal["netcdf4", "scipy", "h5netcdf"] | None = None) -> Path:
    """Write a Dataset of :func:`open_campaign` to a CF-1.10 netCDF file.

    Parameters
    ----------
    ds : xarray.Dataset
        The campaign.
    path : path-like
        Output file (``.nc``).
    engine : str, optional
        xarray's netCDF engine; default :func:`default_engine` (``h5netcdf``,
        netCDF-4, when installed, else ``scipy``, netCDF-3).

    Returns
    -------
    pathlib.Path
        ``path``, written atomically (a temporary file in its folder, then a rename).

    Raises
    ------
    ParameterError, OutputDirError
        A target refused by :func:`check_netcdf_target` (the campaign is the
        Dataset's ``source`` attribute).

    Notes
    -----
    The file is the Dataset as :func:`~sqp_tan.campaign.cf.encode_for_file`
    encodes it: the time coordinates in ``seconds since`` a reference (read back
    as dates by xarray; ``decode_times=False`` gives the seconds), booleans as
    int8 flags, and a ``history`` line for the write.
    """
    import io

    from .._io import atomic_save, atomic_write
    from .cf import encode_for_file

    check_netcdf_target(path, ds.attrs.get("source"))
    engine = engine or default_engine()
    ds = encode_for_file(ds, engine)
    # encoded in memory, then written as plain bytes: a write error of the disk (full,
    # a file-size limit) is an OSError of Python's own write, never one inside HDF5
    buf = io.BytesIO()
    try:
        ds.to_netcdf(buf, engine=engine)
        data = buf.getvalue()
    except (ValueError, TypeError):
        if engine != "h5netcdf":
            raise
        data = b""
    if engine == "h5netcdf" and not data.startswith(_NETCDF_MAGIC[-1]):
        # an xarray before 2025.07 writes a file-like object with scipy whatever the
        # engine (or refuses it): netCDF-4 then goes straight to the temporary file
        return atomic_save(Path(path), lambda tmp: ds.to_netcdf(tmp, engine=engine),
                           suffix=".nc")
    # a temporary file, then a rename: a failed write leaves an existing file as it was
    return atomic_write(Path(path), lambda fh: fh.write(data), binary=True, suffix=".nc")
