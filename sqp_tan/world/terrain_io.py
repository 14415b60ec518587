"""Terrain files and named maps: ``.npz``, ESRI ASCII ``.asc``, GeoTIFF, ``"jacksboro"``.

:func:`load_terrain` accepts a registered name (``"default"``, ``"flat"``,
``"jacksboro"``, ...; see :func:`sqp_tan.terrain.terrain_names`) or a path to a
regular grid in metres, and returns a :class:`~sqp_tan.terrain.Terrain`
(a :class:`~sqp_tan.dem.GridTerrain` for files). The writers make small files
for tests and examples.

>>> import os, tempfile
>>> from sqp_tan.world.grid_files import save_terrain_asc
>>> import numpy as np
>>> x, y = np.arange(6) * 50.0, np.arange(5) * 50.0
>>> z = 100.0 + 0.1 * x[None, :] + 0.0 * y[:, None]
>>> path = os.path.join(tempfile.mkdtemp(), "ramp.asc")
>>> save_terrain_asc(path, x, y, z)
>>> ter = load_terrain(path)
>>> ter.extent, ter.spacing
((0.0, 250.0, 0.0, 200.0), (50.0, 50.0))
>>> g = ter.gradient([125.0, 80.0]).round(12) + 0.0   # + 0.0: no signed zero in the output
>>> round(float(ter.height([125.0, 80.0])), 9), g.tolist()
(112.5, [0.1, 0.0])

**Formats.**

``.npz``
    Arrays ``x`` (nx,), ``y`` (ny,) strictly increasing and regular, ``z``
    (ny, nx), metres. Loaded with ``allow_pickle=False``: object arrays are
    refused.
``.asc``
    ESRI ASCII grid: header keys ``ncols nrows xllcorner|xllcenter
    yllcorner|yllcenter cellsize [NODATA_value]`` (case-insensitive, any order;
    GDAL's ``dx``/``dy`` in place of ``cellsize`` are accepted too), then
    ``nrows`` rows of ``ncols`` heights from **north to south**; the rows are
    flipped so that ``y`` increases. ``*llcorner`` is the outer corner of the
    south-west cell, ``*llcenter`` its centre; grid nodes are cell centres.
    NODATA cells (holes) are refused with their count and position.
``.tif`` / ``.tiff`` and other GDAL rasters (``.img``, ``.vrt``, ``.hgt``, ...)
    Read with rasterio and pyproj (``pip install sqp_tan[geo]``) by
    :func:`sqp_tan.raster.load_raster`: any projected or geographic CRS is
    transformed into a local east-north frame in metres (azimuthal equidistant,
    centred on the file), voids are filled or refused by a documented policy,
    and a ``window`` reads only part of a large tile; the result's ``georef``
    records the CRS, the frame and the source. A raster whose units cannot be
    established (no CRS) is refused unless ``units="m"``, ``crs=`` or, without
    any georeferencing, ``cellsize=`` states them. An ``.asc`` with a ``.prj``
    sidecar is read the same way.

    **Fallback** without rasterio, **deprecated** (a :class:`DeprecationWarning`
    says to install the ``geo`` extra): GeoTIFF through ``tifffile``
    (:func:`load_geotiff`, ``pip install sqp_tan[geotiff]``), first band only,
    without CRS support. The georeferencing is read from the
    ``ModelPixelScale`` and ``ModelTiepoint`` tags (``PixelIsArea`` or
    ``PixelIsPoint``); without them pass ``cellsize=`` (and optionally
    ``origin=(x0, y0)``, the centre of the south-west pixel, default ``(0, 0)``).
    Only north-up rasters in a projected CRS with metre units are accepted;
    geographic (lon/lat) rasters, non-metre linear units and rotated
    ``ModelTransformation`` rasters are refused. The ``GDAL_NODATA`` tag and NaN
    cells mark holes, which are refused.

**Units.** ``.npz`` grids are metres by definition. An ``.asc`` without
``.prj`` is taken as metres unless its header reads like degrees (cells of at
most 0.1 and coordinates within longitude/latitude ranges): that is refused
unless ``units="m"`` states metres.
"""

from __future__ import annotations

import functools
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .._typing import PathLike
from .._validation import CLI_GEOREF_HINT, HEIGHT_RANGE, as_array, short
from ..errors import ParameterError, TerrainFileError
from .dem import GridTerrain
from .geo import RASTER_SUFFIXES
from .grid_files import (
    GEOTIFF_FALLBACK_DEPRECATION,
    TerrainFileNotFoundError,
    load_asc,
    load_geotiff,  # noqa: F401 - re-exported (sqp_tan.terrain_io.load_geotiff)
    load_npz,
    read_geotiff_fallback,
)
from .raster import DEFAULT_MAX_VOID_CELLS, load_raster
from .terrain import Terrain, named_terrain, register_terrain, terrain_names

__all__ = [
    "load_terrain",
    "jacksboro_terrain",
    "SUPPORTED_SUFFIXES",
    "EARTH_RADIUS_M",
]

#: File name endings understood by :func:`load_terrain` (case-insensitive).
SUPPORTED_SUFFIXES = (".npz", ".asc") + RASTER_SUFFIXES

#: Mean Earth radius (IUGG, m) of the local equirectangular projections.
EARTH_RADIUS_M = 6371008.8


# ---------------------------------------------------------------------------- loading
def load_terrain(path_or_name: PathLike, *, off_map: str = "clamp",
                 cellsize: float | tuple[float, float] | None = None,
                 origin: tuple[float, float] | None = None,
                 height_range: tuple[float, float] | None = HEIGHT_RANGE,
                 window: tuple[float, float, float, float] | None = None, crs: Any = None,
                 units: str | None = None, voids: str | None = None,
                 max_void_cells: int = DEFAULT_MAX_VOID_CELLS) -> Terrain:
    """Load a named terrain or a terrain file.

    Parameters
    ----------
    path_or_name : str or os.PathLike
        A registered terrain name (:func:`~sqp_tan.terrain.terrain_names`) or a
        path to a ``.npz``, ``.asc``, ``.tif`` or ``.tiff`` file.
    off_map : {"clamp", "raise", "nan"}
        Off-map policy of a gridded terrain (:class:`~sqp_tan.dem.GridTerrain`).
        Analytic named maps are defined everywhere and accept only the default.
    cellsize : float or (float, float), optional
        GeoTIFF without georeferencing tags only: the pixel size (m), one value
        or ``(dx, dy)``.
    origin : (float, float), optional
        GeoTIFF without georeferencing tags only: position (m) of the centre of
        the south-west pixel; default ``(0, 0)``.
    height_range : (float, float) or None
        Plausible heights (m) of a terrain file; a file with a height outside is
        refused (default: deeper than any trench or higher than any peak on
        Earth). ``None`` accepts any finite height.
    window : (float, float, float, float), optional
        Rasters read with rasterio only: ``(xmin, xmax, ymin, ymax)`` (m, local
        frame) to read instead of the whole file (:func:`sqp_tan.raster.load_raster`).
    crs : optional
        Rasters read with rasterio only: the CRS to assume for a file without one.
    units : {"m"}, optional
        States that a grid without a CRS is in metres: needed for a raster with a
        geotransform but no CRS, and for an ``.asc`` whose header looks like
        degrees.
    voids : {"fill", "refuse"}, optional
        Void policy (:mod:`sqp_tan.geo`); default ``"fill"`` for rasters read
        with rasterio. ``.npz``, ``.asc`` without ``.prj`` and the tifffile
        fallback refuse voids.
    max_void_cells : int
        Largest void filled by ``voids="fill"``.

    Returns
    -------
    Terrain
        The terrain; files give a :class:`~sqp_tan.dem.GridTerrain` whose
        ``source`` is the path (and, read with rasterio, whose ``georef`` is a
        :class:`~sqp_tan.geo.GeoReference`).

    Raises
    ------
    TerrainFileError
        Missing file (:class:`TerrainFileNotFoundError`), unsupported suffix,
        malformed content or holes in the heights.
    ParameterError
        Options that do not apply (``cellsize`` for an ``.npz`` file, ...).
    """
    if isinstance(path_or_name, str) and path_or_name in terrain_names():
        if cellsize is not None or origin is not None:
            raise ParameterError("cellsize and origin apply only to GeoTIFF files")
        if window is not None or crs is not None or units is not None or voids is not None:
            raise ParameterError("window, crs, units and voids apply only to terrain files")
        ter = named_terrain(path_or_name)
        if isinstance(ter, GridTerrain):
            return ter if off_map == ter.off_map else ter.with_off_map(off_map)
        if off_map != "clamp":
            raise ParameterError(
                f"terrain {path_or_name!r} is analytic and defined everywhere; "
                "off_map applies only to gridded terrains")
        return ter
    try:
        path = Path(os.fspath(path_or_name))
    except TypeError:
        raise TerrainFileError(
            f"terrain must be a name or a file path; got {type(path_or_name).__name__}") from None
    suffix = path.suffix.lower()
    if suffix not in SUPPORTED_SUFFIXES:
        what = f"unsupported terrain file type {path.suffix!r}" if suffix else "no file suffix"
        raise TerrainFileError(
            f"cannot load terrain {str(path)!r}: {what}; supported formats: "
            ".npz (arrays x, y, z), .asc (ESRI ASCII grid), .tif/.tiff (GeoTIFF) and "
            f"other GDAL rasters ({', '.join(RASTER_SUFFIXES[2:])}); "
            f"or a terrain name: {', '.join(terrain_names())}")
    if not path.is_file():
        raise TerrainFileNotFoundError(
            f"terrain file not found: {str(path)!r}"
            + (" (it is a directory)" if path.is_dir() else ""))
    if height_range is not None:
        lo, hi = as_array("height_range", height_range, (2,))
        if not lo < hi:
            raise ParameterError(f"height_range must be (low, high) with low < high; got "
                                 f"{short(height_range)}")
        height_range = (float(lo), float(hi))
    ter = _load_file(path, suffix, off_map, cellsize, origin, window, crs, units, voids,
                     max_void_cells)
    _check_plausible(ter, path, height_range)
    return ter


def _load_file(path: Path, suffix: str, off_map: str,
               cellsize: float | tuple[float, float] | None,
               origin: tuple[float, float] | None,
               window: tuple[float, float, float, float] | None, crs: Any,
               units: str | None, voids: str | None, max_void_cells: int) -> GridTerrain:
    """Dispatch on the file's suffix (see :func:`load_terrain`)."""
    geo_kw = dict(window=window, crs=crs, units=units, voids=voids or "fill",
                  max_void_cells=max_void_cells, off_map=off_map)
    sidecar_prj = suffix == ".asc" and path.with_suffix(".prj").is_file()
    if suffix in RASTER_SUFFIXES or sidecar_prj:
        if _has_rasterio() or suffix not in (".tif", ".tiff"):
            return load_raster(path, cellsize=cellsize, origin=origin, **geo_kw)
        if window is not None or crs is not None or units is not None or voids == "fill":
            raise ParameterError(
                "window, crs, units and voids='fill' need rasterio and pyproj: "
                "pip install sqp_tan[geo]")
        import warnings

        warnings.warn(GEOTIFF_FALLBACK_DEPRECATION, DeprecationWarning, stacklevel=3)
        return read_geotiff_fallback(path, cellsize=cellsize, origin=origin, off_map=off_map)
    if window is not None or crs is not None or voids == "fill":
        raise ParameterError(
            f"window, crs and voids='fill' apply to rasters read with rasterio; {path.name} "
            "is a plain grid in metres (fill its voids before loading)")
    if cellsize is not None or origin is not None:
        raise ParameterError(
            f"cellsize and origin apply only to GeoTIFF files; {path.name} carries its own grid")
    if suffix == ".npz":
        if units is not None:
            raise ParameterError(f"units applies to rasters and .asc grids; {path.name} is "
                                 "an .npz terrain, in metres by definition")
        return load_npz(path, off_map=off_map)
    ter = load_asc(path, off_map=off_map)
    if units is None:
        _refuse_degrees(path, ter)
    elif units != "m":
        raise ParameterError(f"units must be 'm' (metres) or None; got {units!r}")
    return ter


def _check_plausible(ter: GridTerrain, path: PathLike,
                     height_range: tuple[float, float] | None) -> None:
    """Refuse heights outside ``height_range``."""
    if height_range is None:
        return
    lo, hi = height_range
    zmin, zmax = float(np.min(ter.z)), float(np.max(ter.z))
    if zmin < lo or zmax > hi:
        raise TerrainFileError(
            f"{path}: heights range from {zmin:.6g} to {zmax:.6g} m, outside the plausible "
            f"{lo:g}..{hi:g} m (a NODATA value that did not match, or heights not in "
            "metres?); pass height_range=None to load_terrain to accept them")


def _has_rasterio() -> bool:
    try:
        import pyproj  # noqa: F401
        import rasterio  # noqa: F401
    except ImportError:
        return False
    return True


def _refuse_degrees(path: Path, ter: GridTerrain) -> None:
    """Refuse an ``.asc`` without ``.prj`` whose header reads like longitude/latitude."""
    x0, x1, y0, y1 = ter.extent
    dx, dy = ter.spacing
    if dx <= 0.1 and dy <= 0.1 and -180.0 <= x0 and x1 <= 180.0 and -90.0 <= y0 \
            and y1 <= 90.0:
        raise TerrainFileError(
            f"{path}: the grid looks like longitude/latitude in degrees (cells {dx:.6g} x "
            f"{dy:.6g}, x in [{x0:.6g}, {x1:.6g}], y in [{y0:.6g}, {y1:.6g}]) and there is no "
            f"{path.with_suffix('.prj').name} giving its CRS, so its units cannot be "
            "established: add the .prj (e.g. gdal_translate -a_srs EPSG:4326), or pass "
            "units='m' if the coordinates really are metres " + CLI_GEOREF_HINT)


_JACKSBORO_FILE = "jacksboro_fault_dem.npz"


@functools.lru_cache(maxsize=1)
def _jacksboro_master() -> GridTerrain:
    from matplotlib import cbook

    fname = cbook.get_sample_data(_JACKSBORO_FILE, asfileobj=False)
    with np.load(fname, allow_pickle=False) as dem:
        elev = dem["elevation"].astype(np.float64)      # (344, 403), row 0 = north
        dlon, dlat = float(dem["dx"]), float(dem["dy"])
        lat_n, lat_s_edge = float(dem["ymin"]), float(dem["ymax"])
    nrows, ncols = elev.shape
    # xmin/xmax and ymin/ymax are pixel edges (their spans are ncols*dx, nrows*dy);
    # nodes are pixel centres. Row 0 is the north edge ("ymin" = 36.7329 in the file).
    lat_c = 0.5 * (lat_n + lat_s_edge)
    kx = EARTH_RADIUS_M * math.cos(math.radians(lat_c)) * math.pi / 180.0
    ky = EARTH_RADIUS_M * math.pi / 180.0
    x = kx * dlon * np.arange(ncols)            # origin: centre of the SW pixel
    y = ky * dlat * np.arange(nrows)
    return GridTerrain(x, y, elev[::-1], source="jacksboro")


@register_terrain("jacksboro")
def jacksboro_terrain(off_map: str = "clamp") -> GridTerrain:
    """The Jacksboro fault DEM shipped with matplotlib, in local metres.

    ``matplotlib.cbook.get_sample_data("jacksboro_fault_dem.npz")``: heights
    ``elevation`` (344 x 403, int16, m) on a 3 arc-second grid (``dx = dy =
    1/1200`` deg), rows north to south (row 0 is the north edge: matplotlib's
    examples draw it with ``imshow``'s default ``origin="upper"`` and label it
    with ``ymin`` = 36.7329, and the terrain agrees, see below). Longitudes and
    latitudes are projected with a local equirectangular projection about the
    centre latitude of the file's header (36.5896 deg, Earth radius
    6371008.8 m): ``x = (lon - lon_0) R cos(lat_c) pi/180``, ``y = (lat - lat_0) R
    pi/180`` with ``(lon_0, lat_0)`` the centre of the south-west pixel, so the
    grid starts at ``(0, 0)`` and ``y`` increases northwards.

    The resulting map: nodes at ``x`` in [0, 29 909] m, ``y`` in [0, 31 783] m
    (cells 74.40 m east-west x 92.66 m north-south), heights 236-1076 m, RMS
    slope ``sqrt(mean |grad h|^2)`` of the interpolant 0.30 (0.30 over the
    nodes and over uniform random points; mean ``|grad h|`` 0.26): the rough
    Cumberland Mountains in the north-west, the lower Valley and Ridge to the
    south-east.

    Note on the header latitudes: the highest node (1076 m, longitude
    -84.2308) is Cross Mountain (1077 m, 36.1983 N 84.2306 W). It fits the row
    order above, but it lies 297.5 rows south of the header's ``ymax`` =
    36.44625 N, so the map truly covers 36.16-36.45 N, one map height south of
    what the header says. Only ``cos(lat_c)`` depends on it: with the true
    centre latitude the east-west cell would be 74.68 m (0.4 % larger). The
    header's values are used here, as matplotlib's examples do.

    Parameters
    ----------
    off_map : {"clamp", "raise", "nan"}
        Off-map policy (see :class:`~sqp_tan.dem.GridTerrain`).

    Returns
    -------
    GridTerrain
        A new terrain object sharing the (cached, read-only) grid and spline
        coefficients, built on first use; ``source = "jacksboro"``.
    """
    return _jacksboro_master().with_off_map(off_map)

