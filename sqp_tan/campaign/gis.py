"""A geo-referenced campaign's trajectories for GIS: GeoJSON in WGS 84 lon/lat.

``sqp-tan export OUT --geojson runs.geojson`` (or :func:`write_geojson`) writes
an RFC 7946 FeatureCollection: one Feature per run and policy, whose geometry
is a GeometryCollection of, in this order,

1. the true trajectory (LineString, ``k = 0..T``),
2. the estimated trajectory (LineString; steps without a finite estimate left out),
3. the start (Point: the true position at ``k = 0``),
4. the target (Point),

positions ``[longitude, latitude]`` in degrees of WGS 84 (no altitude: the
altitude's datum is the terrain's, not the ellipsoid RFC 7946 prescribes). The
feature's properties: ``policy``, ``run``, ``seed`` and ``spawn_key`` (the world
of the run is ``numpy.random.SeedSequence(seed, spawn_key=(spawn_key,))``),
``rmse_horizontal_m`` (the run's RMS horizontal error over its steps),
``error_horizontal_final_m``, ``target_miss_m``, ``target_miss_horizontal_m``,
``nees_mean``, ``T``, ``dt``, ``wall_time_s``, ``scenario_hash`` and
``members`` (``"true estimated start target"``). The collection carries a
``bbox`` and, as a foreign member ``sqp_tan``, the local frame (its PROJ
string, to map the positions back to the run files' metres), the raster's CRS
and the package version.

Only campaigns flown on a geo-referenced terrain (a raster with a CRS, whose
run files record ``terrain_georef``) can be exported; others are refused with
:class:`~sqp_tan.errors.ParameterError`. A flight across the antimeridian is
not cut (RFC 7946 section 3.1.9 asks for it). Needs pyproj (the ``geo`` extra).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ParameterError

if TYPE_CHECKING:
    from .._typing import PathLike
    from ..loop.record import RunResult
    from ..world.geo import LocalFrame

__all__ = ["campaign_geojson", "write_geojson", "check_geojson_target", "is_geojson",
           "GEOMETRY_MEMBERS"]

#: the geometries of a feature, in order
GEOMETRY_MEMBERS = ("true", "estimated", "start", "target")


def is_geojson(path: PathLike) -> bool:
    """Whether ``path`` holds a GeoJSON FeatureCollection (an earlier export)."""
    try:
        with open(path, encoding="utf-8") as fh:
            data = json.load(fh)
    except (OSError, ValueError):
        return False
    return isinstance(data, dict) and data.get("type") == "FeatureCollection"


def check_geojson_target(path: PathLike, campaign: PathLike | None = None) -> Path:
    """Refuse a GeoJSON target as :func:`~sqp_tan.campaign.analysis.check_export_target`
    refuses a netCDF one (a campaign file, a folder, a device, an existing file that
    is not GeoJSON); create its folder; return the path.

    Parameters
    ----------
    path : path-like
    campaign : path-like, optional
        The campaign folder being exported.

    Returns
    -------
    pathlib.Path
    """
    from .analysis import check_export_target

    return check_export_target(path, campaign, label="GeoJSON", example="runs.geojson",
                               recognise=is_geojson)


def _positions(frame: LocalFrame, xy: ArrayLike) -> list[list[float]]:
    """``[[lon, lat], ...]`` of the finite rows of ``xy`` (n, 2)."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    xy = xy[np.all(np.isfinite(xy), axis=1)]
    if not len(xy):
        return []
    lon, lat = frame.to_lonlat(xy[:, 0], xy[:, 1])
    return [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]


def _number(v: float) -> float | None:
    v = float(v)
    return v if math.isfinite(v) else None


def _feature(rec: RunResult, frame: LocalFrame) -> dict[str, Any]:
    hor = rec.layout.horizontal_index        # the horizontal position in the state
    true = _positions(frame, rec.x_true[:, hor])
    est = _positions(frame, rec.x_est[:, hor])
    e = rec.error[:, hor]
    sq = e[:, 0] ** 2 + e[:, 1] ** 2
    sc = rec.scenario
    geoms = [{"type": "LineString", "coordinates": true},
             {"type": "LineString", "coordinates": est},
             {"type": "Point", "coordinates": true[0]},
             {"type": "Point", "coordinates": _positions(frame, rec.target[hor])[0]}]
    props = {
        "policy": rec.policy, "run": int(rec.run_index),
        "seed": sc.get("seed"), "spawn_key": int(rec.run_index),
        "rmse_horizontal_m": _number(np.sqrt(np.mean(sq))),
        "error_horizontal_final_m": _number(np.sqrt(sq[-1])),
        "target_miss_m": _number(rec.target_miss),
        "target_miss_horizontal_m": _number(rec.target_miss_horizontal),
        "nees_mean": _number(np.mean(rec.nees)),
        "T": int(rec.T), "dt": sc.get("dt"), "wall_time_s": _number(rec.wall_time),
        "scenario_hash": rec.scenario_hash, "members": " ".join(GEOMETRY_MEMBERS),
    }
    return {"type": "Feature", "id": f"{rec.policy}_{rec.run_index:04d}",
            "geometry": {"type": "GeometryCollection", "geometries": geoms},
            "properties": props}


def _bbox(features: Sequence[Mapping[str, Any]]) -> list[float]:
    pts = np.array([p for f in features for g in f["geometry"]["geometries"]
                    for p in (g["coordinates"] if g["type"] == "LineString"
                              else [g["coordinates"]])])
    return [float(pts[:, 0].min()), float(pts[:, 1].min()),
            float(pts[:, 0].max()), float(pts[:, 1].max())]


def campaign_geojson(out_dir: PathLike) -> dict[str, Any]:
    """The trajectories of a geo-referenced campaign as a GeoJSON FeatureCollection.

    Parameters
    ----------
    out_dir : path-like
        The campaign's output directory (its complete run files ``runs/*.npz``).

    Returns
    -------
    dict
        The FeatureCollection (see the module's description), ready for
        :func:`json.dumps`.

    Raises
    ------
    ParameterError
        No complete run file, run files of different campaigns, or a campaign
        whose terrain is not geo-referenced.
    TerrainFileError
        pyproj is not installed (``pip install 'sqp_tan[geo]'``).
    """
    from .. import __version__
    from ..loop.record import load_run_files
    from ..world.geo import scenario_frame
    from .analysis import _one_campaign

    runs_dir = Path(out_dir) / "runs"
    records = load_run_files(sorted(runs_dir.glob("*.npz")) if runs_dir.is_dir() else [])
    if not records:
        raise ParameterError(f"no complete run file in {runs_dir}; run a campaign there "
                             "first (sqp-tan run --out ...)")
    _one_campaign(records, runs_dir)
    frame = scenario_frame(records[0].scenario)
    if frame is None:
        terrain = records[0].scenario.get("terrain_source", records[0].scenario.get("terrain"))
        raise ParameterError(
            f"the campaign in {str(out_dir)!r} is not geo-referenced (its terrain {terrain!r} "
            "has no coordinate reference system), so it has no longitude/latitude: GeoJSON "
            "needs a campaign flown on a raster with a CRS (e.g. a GeoTIFF); --netcdf "
            "exports any campaign")
    records.sort(key=lambda r: (r.policy, r.run_index))
    features = [_feature(r, frame) for r in records]
    georef = records[0].scenario.get("terrain_georef") or {}
    return {"type": "FeatureCollection", "bbox": _bbox(features), "features": features,
            "sqp_tan": {"local_frame": frame.to_dict(), "terrain_crs": georef.get("crs"),
                        "scenario_hash": records[0].scenario_hash,
                        "members": list(GEOMETRY_MEMBERS), "sqp_tan_version": __version__}}


def write_geojson(out_dir: PathLike, path: PathLike) -> Path:
    """Write :func:`campaign_geojson` of a campaign to ``path``, atomically.

    Parameters
    ----------
    out_dir : path-like
        The campaign's output directory.
    path : path-like
        The ``.geojson`` file; refused as :func:`check_geojson_target` refuses it
        (never one of the campaign's own files).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    ParameterError, OutputDirError
        A refused target, or a campaign :func:`campaign_geojson` refuses.
    """
    from .._io import atomic_write

    check_geojson_target(path, out_dir)
    text = json.dumps(campaign_geojson(out_dir), allow_nan=False) + "\n"
    return atomic_write(Path(path), lambda fh: fh.write(text), binary=False,
                        suffix=".geojson")
