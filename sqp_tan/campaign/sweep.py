"""Parameter sweeps: one paired campaign per point of a grid over scenario keys.

:func:`run_sweep` flies the campaign of every point of a grid (the product of
the values given for each swept key) in its own subfolder of ``out``, with the
same seed everywhere, so every point flies the same worlds (common random
numbers: run ``r`` draws the same normal variates at every point, scaled by that
point's noise levels). Each point is an ordinary campaign: it resumes, locks and
``--fresh`` s as :func:`~sqp_tan.campaign.runner.run_campaign` does, so an
interrupted sweep resumes point by point and run by run. The sweep writes

- ``sweep.json``: the grid, and per point its folder, its fisher/straight ratios
  and each policy's time-averaged RMSE, with their paired 95% intervals;
- ``sweep.csv``: the same, one row per point;
- ``sweep.png`` (:func:`plot_sweep`): the ratio against each swept key, with bands;

and :func:`open_sweep` reads it back as an ``xarray.Dataset`` with one
dimension per swept key.

>>> parse_grid(["beta=1e-3,1e-2", "R=49"])
{'beta': [0.001, 0.01], 'R': [49]}
>>> point_folder({"beta": 0.001, "R": 49})
'beta=0.001__R=49'
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import logging
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import atomic_write
from .._progress import advance, progress_bar
from ..errors import ParameterError

if TYPE_CHECKING:
    import xarray
    from distributed import Client
    from matplotlib.figure import Figure

    from .._typing import PathLike
    from ..loop.options import ClosedLoopOptions
    from .runner import CampaignResult
    from .scenario import Scenario

__all__ = ["parse_grid", "check_grid", "sweep_table", "grid_points", "point_folder", "run_sweep",
           "SweepResult", "open_sweep", "plot_sweep", "UNSWEEPABLE"]

logger = logging.getLogger(__name__)

#: scenario keys a sweep may not vary: every point must fly the same worlds
UNSWEEPABLE = ("seed", "runs")
_SAFE = re.compile(r"[^A-Za-z0-9.+\-=_]")


# ----------------------------------------------------------------------------- the grid
def _value(text: str) -> Any:
    """``"1e-3"`` -> 0.001, ``"49"`` -> 49, ``"true"`` -> True, else the text."""
    from .toml_file import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_grid(specs: Sequence[str]) -> dict[str, list]:
    """``["beta=1e-3,1e-2", "R=49,100"]`` -> ``{"beta": [0.001, 0.01], "R": [49, 100]}``.

    Parameters
    ----------
    specs : sequence of str
        ``KEY=V1,V2,...`` each; values are read as TOML scalars (numbers,
        ``true``/``false``, quoted strings) or else as plain words.

    Returns
    -------
    dict
        ``key -> values``, in the order given (not yet checked: :func:`check_grid`).

    Raises
    ------
    ParameterError
        A spec without ``=``, or a key given twice.
    """
    grid: dict[str, list] = {}
    for spec in specs:
        key, sep, values = str(spec).partition("=")
        key = key.strip()
        if not sep or not key:
            raise ParameterError(f"--grid takes KEY=V1,V2,...; got {spec!r}")
        if key in grid:
            raise ParameterError(f"--grid names {key!r} twice")
        grid[key] = [_value(v) for v in values.split(",") if v.strip()] if values.strip() \
            else []
    return grid


def check_grid(sc: Scenario, grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """Check a grid against a scenario and return its points (before any work).

    Parameters
    ----------
    sc : Scenario
        The base scenario; every point is ``sc.replace(**point)``.
    grid : mapping
        ``key -> values`` (:func:`parse_grid`, or a ``[sweep]`` TOML table).

    Returns
    -------
    list of dict
        The points, the product of the values in the grid's key order.

    Raises
    ------
    ParameterError
        An empty grid, an unknown or unsweepable key, an empty or duplicated value
        list, or a point whose scenario is invalid (named in the message).
    """
    from .scenario import Scenario

    if not isinstance(grid, Mapping) or not grid:
        raise ParameterError("a sweep needs at least one key with values "
                             "(--grid KEY=V1,V2 or a [sweep] table)")
    keys = set(Scenario.keys())
    for key, values in grid.items():
        if key in UNSWEEPABLE:
            raise ParameterError(f"a sweep cannot vary {key!r}: every point flies the same "
                                 "worlds (set it once for the whole sweep)")
        if key not in keys:
            raise ParameterError(f"unknown scenario key {key!r} in the sweep grid; valid "
                                 f"keys: {', '.join(sorted(keys - set(UNSWEEPABLE)))}")
        if isinstance(values, (str, bytes)) or not isinstance(values, Sequence) or not values:
            raise ParameterError(f"sweep key {key!r} needs a non-empty list of values; "
                                 f"got {values!r}")
        seen = [json.dumps(v, sort_keys=True, default=str) for v in values]
        dup = sorted({v for v in seen if seen.count(v) > 1})
        if dup:
            raise ParameterError(f"sweep key {key!r} lists a value twice: {', '.join(dup)}")
    points = grid_points(grid)
    for point in points:
        try:
            sc.replace(**point)
        except (ParameterError, TypeError, ValueError) as exc:
            raise ParameterError(f"sweep point {point_folder(point)}: {exc}") from exc
    return points


def sweep_table(path: PathLike) -> dict[str, list[Any]] | None:
    """The ``[sweep]`` table of a scenario TOML file as a grid (None when it has none).

    A scalar value is a one-value list.
    """
    from .scenario import SWEEP_TABLE
    from .toml_file import read_toml

    table = read_toml(path).get(SWEEP_TABLE)
    if not isinstance(table, dict):
        return None
    return {str(k): (v if isinstance(v, list) else [v]) for k, v in table.items()}


def grid_points(grid: Mapping[str, Sequence]) -> list[dict]:
    """The product of the grid's values, as ``{key: value}`` points."""
    keys = list(grid)
    return [dict(zip(keys, combo, strict=True))
            for combo in itertools.product(*(grid[k] for k in keys))]


def point_folder(point: Mapping) -> str:
    """The subfolder of a point: ``key=value`` pairs joined by ``__`` (file-name safe)."""
    def text(v: object) -> str:
        return repr(v) if isinstance(v, float) else str(v)

    return "__".join(_SAFE.sub("-", f"{k}={text(v)}") for k, v in point.items())


# ----------------------------------------------------------------------------- running
@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out : pathlib.Path
    grid : dict
        ``key -> values``.
    points : list of dict
        One entry per point, as in ``sweep.json`` (``point``, ``folder``,
        ``computed``, ``reused``, ``comparison``, ``policies``).
    """

    out: Path
    grid: dict
    points: list

    @property
    def computed(self) -> int:
        """Runs computed over the whole sweep."""
        return sum(p["computed"] for p in self.points)

    @property
    def reused(self) -> int:
        """Finished runs found on disk and kept."""
        return sum(p["reused"] for p in self.points)

    def __repr__(self) -> str:
        return (f"SweepResult(out={str(self.out)!r}, grid={self.grid}, points={len(self.points)}, "
                f"computed={self.computed}, reused={self.reused})")


def _point_record(point: dict[str, Any], folder: str, res: CampaignResult) -> dict[str, Any]:
    summ = res.summary
    pols = {}
    for name, p in summ["policies"].items():
        ivl = p.get("intervals") or {}
        pols[name] = {"rmse_horizontal_time_avg": p["rmse_horizontal_time_avg"],
                      "rmse_horizontal_time_avg_interval": ivl.get("rmse_horizontal_time_avg"),
                      "rmse_horizontal_final": p["rmse_horizontal_final"],
                      "rmse_horizontal_final_interval": ivl.get("rmse_horizontal_final"),
                      "nees_pooled_mean": p["nees"]["pooled_mean"],
                      "runs": p["runs"]}
    cmp_ = summ.get("comparison")
    comparison = None
    if cmp_:
        ivl = cmp_.get("intervals") or {}
        comparison = {k: cmp_[k] for k in ("rmse_horizontal_time_avg", "rmse_horizontal_final",
                                           "target_miss_mean")}
        comparison.update({f"{k}_interval": ivl.get(k) for k in list(comparison)})
    return {"point": point, "folder": folder, "computed": res.computed, "reused": res.reused,
            "comparison": comparison, "policies": pols}


def run_sweep(sc: Scenario, grid: Mapping[str, Sequence[Any]],
              policies: str | Sequence[str] = ("fisher", "straight"),
              out: PathLike = "sqp_tan_sweep", *, jobs: int = 1,
              dask_address: str | Client | None = None, resume: bool = True,
              progress: bool | None = None, options: ClosedLoopOptions | None = None,
              accept_versions: bool = False) -> SweepResult:
    """Fly the campaign of every point of ``grid`` and write the sweep's tables.

    Parameters
    ----------
    sc : Scenario
        The base scenario (its seed and runs are every point's).
    grid : mapping
        ``key -> values`` over scenario keys (:func:`parse_grid`).
    policies : str or sequence of str
    out : path-like
        The sweep's folder: one campaign subfolder per point (:func:`point_folder`),
        plus ``sweep.json`` and ``sweep.csv``.
    jobs, dask_address, resume, options, accept_versions
        As :func:`~sqp_tan.campaign.runner.run_campaign`, for every point.
    progress : bool or None
        A bar over the points (``None``: when stderr is a terminal).

    Returns
    -------
    SweepResult

    Raises
    ------
    ParameterError
        A bad grid (:func:`check_grid`), before any work.
    """
    from .._io import check_output_dir
    from .._validation import flag
    from .runner import check_fisher_beta, run_campaign

    flag("resume", resume), flag("accept_versions", accept_versions)  # before any folder
    points = check_grid(sc, grid)
    for point in points:
        try:
            check_fisher_beta(policies, sc.replace(**point))
        except ParameterError as exc:
            raise ParameterError(f"sweep point {point_folder(point)}: {exc}") from None
    out = check_output_dir(out)
    bar = progress_bar(len(points), progress, desc="sweep points", unit="point")
    records = []
    try:
        for i, point in enumerate(points):
            folder = point_folder(point)
            logger.info("sweep point %d of %d: %s", i + 1, len(points), folder)
            res = run_campaign(sc.replace(**point), policies, out / folder, jobs=jobs,
                               dask_address=dask_address, resume=resume, progress=False,
                               options=options, accept_versions=accept_versions)
            records.append(_point_record(point, folder, res))
            advance(bar)
    finally:
        if bar is not None:
            bar.close()
    result = SweepResult(out=out, grid={k: list(v) for k, v in grid.items()}, points=records)
    _write_tables(result, sc)
    return result


def _csv_text(result: SweepResult) -> str:
    keys = list(result.grid)
    cols = ["rmse_horizontal_time_avg", "rmse_horizontal_final", "target_miss_mean"]
    pols = sorted({p for rec in result.points for p in rec["policies"]})
    head = keys + [f"ratio_{c}{s}" for c in cols for s in ("", "_low", "_high")]
    head += [f"{p}_rmse_horizontal_time_avg{s}" for p in pols for s in ("", "_low", "_high")]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["folder"] + head)
    for rec in result.points:
        row = [rec["folder"]] + [rec["point"][k] for k in keys]
        c = rec["comparison"] or {}
        for col in cols:
            ivl = c.get(f"{col}_interval") or [None, None]
            row += [c.get(col), *ivl]
        for p in pols:
            q = rec["policies"].get(p, {})
            ivl = q.get("rmse_horizontal_time_avg_interval") or [None, None]
            row += [q.get("rmse_horizontal_time_avg"), *ivl]
        w.writerow(["" if v is None else v for v in row])
    return buf.getvalue()


def _write_tables(result: SweepResult, sc: Scenario) -> None:
    from .. import __version__
    from .intervals import CONFIDENCE_LEVEL, METHOD, N_RESAMPLES, SEED

    doc = {"grid": result.grid, "base_scenario": sc.to_dict(), "points": result.points,
           "intervals": {"method": METHOD, "confidence_level": CONFIDENCE_LEVEL,
                         "n_resamples": N_RESAMPLES, "seed": SEED},
           "common_random_numbers": "every point flies the same worlds (the base seed)",
           "sqp_tan_version": __version__}
    text = json.dumps(doc, indent=2, default=_json_default, allow_nan=False) + "\n"
    atomic_write(result.out / "sweep.json", lambda fh: fh.write(text), binary=False,
                 suffix=".json")
    csv_text = _csv_text(result)
    atomic_write(result.out / "sweep.csv", lambda fh: fh.write(csv_text), binary=False,
                 suffix=".csv")


def _json_default(v: object) -> Any:
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


# ----------------------------------------------------------------------------- reading
def _load(out: PathLike) -> dict[str, Any]:
    path = Path(out) / "sweep.json"
    if not path.is_file():
        raise ParameterError(f"{str(out)!r} holds no sweep.json (not a finished sweep)")
    return json.loads(path.read_text(encoding="utf-8"))


def open_sweep(out: PathLike) -> xarray.Dataset:
    """A finished sweep as an ``xarray.Dataset`` with one dimension per swept key.

    Parameters
    ----------
    out : path-like
        The sweep's folder (``sweep.json``).

    Returns
    -------
    xarray.Dataset
        Variables ``ratio_<name>`` with ``ratio_<name>_low`` / ``_high`` for the
        fisher/straight ratios (``rmse_horizontal_time_avg``,
        ``rmse_horizontal_final``, ``target_miss_mean``), and
        ``rmse_horizontal_time_avg`` (with ``_low`` / ``_high``) over a ``policy``
        dimension; NaN where a point has no value.
    """
    from .analysis import _xarray

    xr = _xarray()
    doc = _load(out)
    grid = doc["grid"]
    keys = list(grid)
    shape = tuple(len(grid[k]) for k in keys)
    pols = sorted({p for rec in doc["points"] for p in rec["policies"]})

    def idx(point: Mapping[str, Any]) -> tuple[int, ...]:
        return tuple(grid[k].index(point[k]) for k in keys)

    data = {}
    for col in ("rmse_horizontal_time_avg", "rmse_horizontal_final", "target_miss_mean"):
        arrs = [np.full(shape, np.nan) for _ in range(3)]
        for rec in doc["points"]:
            c = rec.get("comparison") or {}
            ivl = c.get(f"{col}_interval") or [np.nan, np.nan]
            for a, v in zip(arrs, (c.get(col), *ivl), strict=True):
                a[idx(rec["point"])] = np.nan if v is None else v
        for suffix, a in zip(("", "_low", "_high"), arrs, strict=True):
            data[f"ratio_{col}{suffix}"] = (keys, a, {"long_name": f"fisher / straight {col}"
                                                             f"{suffix.replace('_', ' ')}"})
    arrs = [np.full((len(pols), *shape), np.nan) for _ in range(3)]
    for rec in doc["points"]:
        for j, p in enumerate(pols):
            q = rec["policies"].get(p)
            if q is None:
                continue
            ivl = q.get("rmse_horizontal_time_avg_interval") or [np.nan, np.nan]
            for a, v in zip(arrs, (q["rmse_horizontal_time_avg"], *ivl), strict=True):
                a[(j, *idx(rec["point"]))] = np.nan if v is None else v  # type: ignore[syntax]
    for suffix, a in zip(("", "_low", "_high"), arrs, strict=True):
        data[f"rmse_horizontal_time_avg{suffix}"] = (["policy", *keys], a, {"units": "m"})
    coords = {k: grid[k] for k in keys}
    coords["policy"] = pols
    return xr.Dataset(data, coords=coords, attrs={"sqp_tan_version": doc["sqp_tan_version"],
                                                  "intervals": json.dumps(doc["intervals"])})


def plot_sweep(out: PathLike, path: PathLike | None = None) -> Figure:
    """The fisher/straight time-averaged ratio against each swept key, with 95% bands.

    One panel per swept key; with several keys, one line per combination of the
    others. A log axis for keys whose positive values span a factor of 10 or more.

    Parameters
    ----------
    out : path-like
        The sweep's folder.
    path : path-like, optional
        Save the figure there (PNG).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    from ..world.style import finish_figure

    doc = _load(out)
    grid = doc["grid"]
    keys = list(grid)
    fig = Figure(figsize=(5 * len(keys), 3.8), layout="constrained")
    axes = fig.subplots(1, len(keys), squeeze=False)[0]
    for ax, key in zip(axes, keys, strict=True):
        others = [k for k in keys if k != key]
        groups: dict[tuple, list] = {}
        for rec in doc["points"]:
            tag = tuple(rec["point"][k] for k in others)
            groups.setdefault(tag, []).append(rec)
        order = sorted(groups, key=lambda tag: [grid[k].index(v)
                                                for k, v in zip(others, tag, strict=True)])
        for i, tag in enumerate(order):
            recs = groups[tag]
            recs.sort(key=lambda r: grid[key].index(r["point"][key]))
            x = [r["point"][key] for r in recs]
            numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in x)
            xs = np.asarray(x, float) if numeric else np.arange(len(x))
            c = [r["comparison"] or {} for r in recs]
            y = np.array([np.nan if v.get("rmse_horizontal_time_avg") is None
                          else v["rmse_horizontal_time_avg"] for v in c])
            lo = np.array([(v.get("rmse_horizontal_time_avg_interval") or [np.nan])[0]
                           for v in c], float)
            hi = np.array([(v.get("rmse_horizontal_time_avg_interval") or [np.nan, np.nan])[1]
                           for v in c], float)
            label = ", ".join(f"{k}={v}" for k, v in zip(others, tag, strict=True)) or None
            line = ax.plot(xs, y, "-o", ms=4, color=f"C{i}", label=label)[0]
            ok = np.isfinite(lo) & np.isfinite(hi)
            if ok.any():
                ax.fill_between(xs[ok], lo[ok], hi[ok], color=line.get_color(), alpha=0.2, lw=0)
            if not numeric:
                ax.set_xticks(xs, [str(v) for v in x])
            elif np.all(xs > 0) and xs.max() / xs.min() >= 10:
                ax.set_xscale("log")
        ax.axhline(1.0, color="0.5", lw=0.8, ls="--")
        ax.set_xlabel(key)
        ax.set_ylabel("fisher / straight RMSE_h (time-avg)")
        ax.grid(True, alpha=0.3)
        if others:
            ax.legend(fontsize=8)
    fig.suptitle("ratio with its paired 95% interval (below 1: fisher better)", fontsize=10)
    return finish_figure(fig, path)
