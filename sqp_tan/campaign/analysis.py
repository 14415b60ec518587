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
  (:class:`~sqp_tan.world.state_layout.StateLayout`, recorded in the run files),
  ``x1, x2, x3, v1, v2, v3`` for the 6-state models, with the coordinates
  ``state_units`` and ``state_long_name`` per component; ``control = u1, u2, u3``;
  ``event``.

Variables (a missing ``(policy, run)`` pair is NaN, -1, ``False`` or ``""``;
``present`` says which pairs exist): ``x_true``, ``x_est``, ``error``
(``x_est - x_true``), ``P_diag`` (the estimate's covariance diagonal),
``pcrb_std`` (the filter-conditioned bound ``sqrt(diag(J^-1))``), ``z``,
``measured``, ``ess``, ``ess_final``, ``nees``, ``resampled``,
``tempering_stages``, ``collapse_detected`` over ``k``;
``u``, ``scp_nit``, ``scp_success``, ``scp_status``, ``scp_cost``,
``scp_time``, ``solver_time``, ``step_time``, ``seeded``, ``fallback`` over
``l``; ``events`` (counts), ``wall_time``, ``target``, ``target_miss``.
Attributes: ``scenario`` (the scenario as JSON text), ``scenario_hash``,
``sqp_tan_version`` (of the package that opened the campaign) and, when
``summary.json`` is there, ``summary_sqp_tan_version`` (of the one that wrote it).

xarray is the optional extra ``sqp_tan[analysis]``; the command
``sqp-tan export OUT --netcdf campaign.nc`` writes the same Dataset to netCDF.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import ParameterError
from ..world.state_layout import POSITION_VELOCITY_LAYOUT

__all__ = ["open_campaign", "write_netcdf", "check_netcdf_target", "STATE_NAMES",
           "CONTROL_NAMES"]

#: the first bytes of a netCDF-3 and of a netCDF-4 (HDF5) file
_NETCDF_MAGIC = (b"CDF\x01", b"CDF\x02", b"CDF\x05", b"\x89HDF\r\n\x1a\n")

#: labels of the ``state`` dimension of the 6-state models (positions in m, velocities
#: in m/s); another model's come from its layout
STATE_NAMES = POSITION_VELOCITY_LAYOUT.names
#: labels of the ``control`` dimension (accelerations, m/s^2)
CONTROL_NAMES = ("u1", "u2", "u3")

#: the run-record arrays over the filter's steps ``k`` and the receding steps ``l``
#: that become variables (their meaning and unit come from the record's schema)
_K_NAMES = ("x_true", "x_est", "z", "measured", "ess", "ess_final", "nees", "resampled",
            "tempering_stages", "collapse_detected")
_L_NAMES = ("u", "scp_nit", "scp_success", "scp_status", "scp_cost", "scp_time",
            "solver_time", "step_time", "seeded", "fallback")


def _variables(names) -> dict:
    """``field -> (dims after (policy, run), meaning, unit)`` from the run-record schema."""
    from ..loop.record import RUN_FIELDS

    out = {}
    for name in names:
        f = RUN_FIELDS[name]
        inner = ({"n_x": ("state",), 3: ("control",)}.get(f.shape[1], ())
                 if len(f.shape) > 1 else ())
        unit = _STATE_UNITS if f.unit == "state" else f.unit
        out[name] = ((f.axis, *inner), f.meaning, unit)
    return out


#: the ``units`` attribute of a variable over ``state``: each component has its own
_STATE_UNITS = "per component: the state_units coordinate"


def _layout(records, runs_dir):
    """The state layout the records share (refused when they differ)."""
    layouts = {json.dumps(r.layout.to_dict(), sort_keys=True): r.layout for r in records}
    if len(layouts) > 1:
        names = " and ".join(", ".join(lay.names) for lay in layouts.values())
        raise ParameterError(f"{runs_dir} holds runs of different state layouts ({names})")
    return next(iter(layouts.values()))


def _xarray():
    try:
        import xarray as xr
    except ImportError as exc:
        raise ImportError(
            "open_campaign needs xarray, the optional extra 'analysis': "
            "pip install 'sqp_tan[analysis]' (or pip install xarray)") from exc
    return xr


def _fill(dtype: np.dtype):
    if dtype.kind == "f":
        return np.nan
    if dtype.kind in "iu":
        return -1
    if dtype.kind == "b":
        return False
    return ""


def _grid(values: dict, policies, runs, shape_dtype):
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


def _one_campaign(records, runs_dir) -> list[str]:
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


def open_campaign(out_dir):
    """The run files of a campaign as one ``xarray.Dataset``.

    Parameters
    ----------
    out_dir : path-like
        The campaign's output directory (the ``--out`` of ``sqp-tan run``, the
        ``out`` of :func:`~sqp_tan.experiments.run_campaign`): its complete run
        files ``runs/*.npz`` are read.

    Returns
    -------
    xarray.Dataset
        Dimensions ``policy``, ``run``, ``k``, ``l``, ``state``, ``control``,
        ``event``; the variables and attributes listed in :mod:`sqp_tan.analysis`.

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

    def var(get, dims, attrs):
        vals = {key: np.asarray(get(rec)) for key, rec in by_key.items()}
        first = next(iter(vals.values()))
        data = _grid(vals, policies, runs, (first.shape, first.dtype))
        return (("policy", "run", *dims), data, attrs)

    data_vars = {}
    for name, (dims, desc, units) in {**_variables(_K_NAMES), **_variables(_L_NAMES)}.items():
        data_vars[name] = var(lambda rec, n=name: getattr(rec, n), dims,
                              {"long_name": desc, "units": units})
    data_vars["error"] = var(lambda rec: rec.error, ("k", "state"),
                             {"long_name": "estimation error x_est - x_true",
                              "units": _STATE_UNITS})
    data_vars["P_diag"] = var(lambda rec: np.diagonal(rec.P, axis1=1, axis2=2),
                              ("k", "state"),
                              {"long_name": "diagonal of the particle covariance",
                               "units": "per component: the square of state_units"})
    data_vars["pcrb_std"] = var(lambda rec: rec.pcrb_std, ("k", "state"),
                                {"long_name": "filter-conditioned bound sqrt(diag(J^-1)) "
                                              "(not the PCRB: see sqp_tan.pcrb)",
                                 "units": _STATE_UNITS})
    events = sorted({e for rec in records for e in rec.events})
    data_vars["events"] = var(lambda rec: np.array([int(rec.events.get(e, 0))
                                                    for e in events], dtype=np.int64),
                              ("event",), {"long_name": "event counts of the run"})
    data_vars["wall_time"] = var(lambda rec: rec.wall_time, (),
                                 {"long_name": "wall time of the run", "units": "s"})
    data_vars["target"] = var(lambda rec: rec.target, ("state",),
                              {"long_name": "target state", "units": _STATE_UNITS})
    data_vars["target_miss"] = var(lambda rec: rec.target_miss, (),
                                   {"long_name": "3-D distance of the true final position "
                                                 "to the target", "units": "m"})
    present = np.zeros((len(policies), len(runs)), dtype=bool)
    for p, r in by_key:
        present[policies.index(p), runs.index(r)] = True
    data_vars["present"] = (("policy", "run"), present,
                            {"long_name": "this (policy, run) has a run file"})
    attrs = {
        "title": "sqp_tan campaign",
        "source": str(out.resolve()),
        "scenario": json.dumps(records[0].scenario, sort_keys=True),
        "scenario_hash": hashes[0],
        "sqp_tan_version": __version__,
    }
    summary = out / "summary.json"
    if summary.is_file():
        try:
            attrs["summary_sqp_tan_version"] = str(
                json.loads(summary.read_text()).get("sqp_tan_version", "unknown"))
        except (OSError, ValueError):
            pass
    coords = {"policy": list(policies), "run": np.array(runs, dtype=np.int64),
              "k": np.arange(T + 1), "l": np.arange(T), "state": list(layout.names),
              "state_units": ("state", list(layout.units)),
              "state_long_name": ("state", list(layout.labels)),
              "control": list(CONTROL_NAMES), "event": events}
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


def check_netcdf_target(path, campaign=None) -> Path:
    """Refuse a netCDF target that cannot be written or would replace a file that is
    not an earlier netCDF export; create its folder; return the path.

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
    from .._io import LOCK_NAME, check_output_dir

    if not isinstance(path, (str, Path)) or not str(path).strip():
        raise ParameterError(f"the netCDF target must be a file path; got {path!r}")
    p = Path(path)
    shown = str(p)
    if p.is_dir():
        raise ParameterError(f"the netCDF target {shown!r} is a folder; give a file name "
                             "such as campaign.nc")
    if os.path.lexists(p) and not p.is_file():
        raise ParameterError(f"the netCDF target {shown!r} exists and is not a regular file")
    if campaign is not None:
        camp = Path(campaign).resolve()
        real = p.resolve()
        if _inside(real, camp / "runs") or real in (camp / "summary.json", camp / LOCK_NAME):
            raise ParameterError(f"the netCDF target {shown!r} is a file of the campaign "
                                 f"{str(campaign)!r}; choose another name, e.g. "
                                 f"{str(Path(campaign) / 'campaign.nc')!r}")
    if p.is_file() and not _is_netcdf(p):
        raise ParameterError(f"the netCDF target {shown!r} exists and is not a netCDF file; "
                             "it is not replaced: remove it or choose another name")
    check_output_dir(p.parent if str(p.parent) else Path("."), subdirs=())
    return p


def write_netcdf(ds, path, engine: str | None = None) -> Path:
    """Write a Dataset of :func:`open_campaign` to a netCDF file.

    Parameters
    ----------
    ds : xarray.Dataset
        The campaign.
    path : path-like
        Output file (``.nc``).
    engine : str, optional
        xarray's netCDF engine; default ``h5netcdf`` (netCDF-4) when installed,
        else ``scipy`` (netCDF-3, needs nothing beyond SciPy).

    Returns
    -------
    pathlib.Path
        ``path``, written atomically (a temporary file in its folder, then a rename).

    Raises
    ------
    ParameterError, OutputDirError
        A target refused by :func:`check_netcdf_target` (the campaign is the
        Dataset's ``source`` attribute).
    """
    import importlib.util

    check_netcdf_target(path, ds.attrs.get("source"))

    if engine is None:
        engine = "h5netcdf" if importlib.util.find_spec("h5netcdf") else "scipy"
    ds = ds.copy()
    if engine == "scipy":
        # netCDF-3 has no booleans and no 64-bit integers: store them as int8 / int32
        for name, v in ds.variables.items():
            if v.dtype == bool:
                ds[name] = v.astype(np.int8)
                ds[name].attrs.update(v.attrs, flag_values="0, 1")
            elif v.dtype.kind in "iu" and v.dtype.itemsize > 4:
                ds[name] = v.astype(np.int32)
                ds[name].attrs.update(v.attrs)
    from .._io import atomic_save

    # a temporary file, then a rename: a failed write leaves an existing file as it was
    return atomic_save(Path(path), lambda tmp: ds.to_netcdf(tmp, engine=engine), suffix=".nc")
