"""Terrain files and named maps: ``.npz``, ESRI ASCII ``.asc``, GeoTIFF, ``"jacksboro"``.

:func:`load_terrain` accepts a registered name (``"default"``, ``"flat"``,
``"jacksboro"``, ...; see :func:`sqp_tan.terrain.terrain_names`) or a path to a
regular grid in metres, and returns a :class:`~sqp_tan.terrain.Terrain`
(a :class:`~sqp_tan.dem.GridTerrain` for files). The writers make small files
for tests and examples.

>>> import os, tempfile
>>> import numpy as np
>>> x, y = np.arange(6) * 50.0, np.arange(5) * 50.0
>>> z = 100.0 + 0.1 * x[None, :] + 0.0 * y[:, None]
>>> path = os.path.join(tempfile.mkdtemp(), "ramp.asc")
>>> save_terrain_asc(path, x, y, z)
>>> ter = load_terrain(path)
>>> ter.extent, ter.spacing
((0.0, 250.0, 0.0, 200.0), (50.0, 50.0))
>>> round(float(ter.height([125.0, 80.0])), 9), ter.gradient([125.0, 80.0]).round(12).tolist()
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

    **Fallback** without rasterio: GeoTIFF through ``tifffile``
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
import zipfile
from pathlib import Path

import numpy as np

from ._validation import HEIGHT_RANGE, MAX_POSITION, as_array, short
from .dem import GridTerrain
from .errors import ParameterError, ShapeError, TerrainError, TerrainFileError
from .geo import RASTER_SUFFIXES
from .raster import DEFAULT_MAX_VOID_CELLS, load_raster
from .terrain import Terrain, named_terrain, register_terrain, terrain_names

__all__ = [
    "load_terrain",
    "load_npz",
    "load_asc",
    "load_geotiff",
    "save_terrain_npz",
    "save_terrain_asc",
    "jacksboro_terrain",
    "TerrainFileNotFoundError",
    "SUPPORTED_SUFFIXES",
    "EARTH_RADIUS_M",
]

#: File name endings understood by :func:`load_terrain` (case-insensitive).
SUPPORTED_SUFFIXES = (".npz", ".asc") + RASTER_SUFFIXES

#: Mean Earth radius (IUGG, m) of the local equirectangular projections.
EARTH_RADIUS_M = 6371008.8


class TerrainFileNotFoundError(TerrainFileError, FileNotFoundError):
    """A terrain file does not exist (``except FileNotFoundError`` catches it too)."""


# ---------------------------------------------------------------------------- loading
def load_terrain(path_or_name, *, off_map: str = "clamp", cellsize=None,
                 origin=None, height_range=HEIGHT_RANGE, window=None, crs=None,
                 units=None, voids: str | None = None,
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


def _load_file(path, suffix, off_map, cellsize, origin, window, crs, units, voids,
               max_void_cells) -> Terrain:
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
        return load_geotiff(path, cellsize=cellsize, origin=origin, off_map=off_map)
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


#: relative tolerance of a NODATA match: a NODATA value written with six significant
#: digits (``%g``, e.g. ``-3.40282e+38`` for float32's lowest) still matches
NODATA_RTOL = 1e-5


def _is_nodata(z: np.ndarray, nodata: float) -> np.ndarray:
    """Cells equal to ``nodata`` up to :data:`NODATA_RTOL` (NaN NODATA: the NaN cells)."""
    if not math.isfinite(nodata):
        return np.isnan(z) if nodata != nodata else z == nodata
    return np.isclose(z, nodata, rtol=NODATA_RTOL, atol=0.0)


def _check_plausible(ter, path, height_range) -> None:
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


def _refuse_degrees(path, ter) -> None:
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
            "units='m' if the coordinates really are metres")


def _grid(path, x, y, z, off_map) -> GridTerrain:
    """Build a GridTerrain, re-raising content errors as TerrainFileError naming the file.

    Coordinates beyond :data:`MAX_POSITION` are refused first (they overflow the
    interpolant's spacing powers)."""
    for name, a in (("x", x), ("y", y)):
        a = np.asarray(a)
        if a.dtype.kind in "fiu" and a.size and np.nanmax(np.abs(a)) > MAX_POSITION:
            raise TerrainFileError(
                f"{path}: {name} coordinates reach {np.nanmax(np.abs(a)):.3g} m, beyond the "
                f"plausible {MAX_POSITION:g} m; coordinates must be metres in a local "
                "projection")
    try:
        return GridTerrain(x, y, z, off_map=off_map, source=str(path))
    except ParameterError:
        raise
    except (TerrainError, ShapeError) as exc:
        raise TerrainFileError(f"{path}: {exc}") from exc


def load_npz(path, *, off_map: str = "clamp") -> GridTerrain:
    """Load an ``.npz`` terrain with arrays ``x`` (nx,), ``y`` (ny,), ``z`` (ny, nx).

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    off_map : {"clamp", "raise", "nan"}
        Off-map policy of the returned terrain.

    Returns
    -------
    GridTerrain
        The terrain, ``source`` = the path.

    Raises
    ------
    TerrainFileError
        Unreadable file, missing keys, pickled (object) or non-numeric arrays,
        bad grid or holes.
    """
    path = Path(path)
    try:
        npz = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise TerrainFileNotFoundError(f"terrain file not found: {str(path)!r}") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise TerrainFileError(f"{path}: not a readable .npz archive ({exc})") from exc
    if not isinstance(npz, np.lib.npyio.NpzFile):   # a bare .npy under an .npz name
        raise TerrainFileError(
            f"{path}: holds a single array (.npy data), not an .npz archive with x, y and z")
    with npz:
        missing = [k for k in ("x", "y", "z") if k not in npz.files]
        if missing:
            raise TerrainFileError(
                f"{path}: missing array(s) {', '.join(missing)}; an .npz terrain needs x (nx,), "
                f"y (ny,) and z (ny, nx); the file holds: {', '.join(npz.files) or 'nothing'}")
        arrays = {}
        for key in ("x", "y", "z"):
            try:
                arr = npz[key]
            except (OSError, EOFError, zipfile.BadZipFile) as exc:   # damaged member
                raise TerrainFileError(
                    f"{path}: array {key!r} cannot be read ({exc}); the file is damaged"
                ) from exc
            except ValueError as exc:   # object arrays need pickle
                raise TerrainFileError(
                    f"{path}: array {key!r} is a pickled object array, which is refused "
                    "(loading pickles can run arbitrary code); save plain numeric arrays, "
                    "e.g. with sqp_tan.terrain_io.save_terrain_npz") from exc
            if arr.dtype.kind not in "iuf":
                raise TerrainFileError(
                    f"{path}: array {key!r} must be numeric; got dtype {arr.dtype}")
            arrays[key] = arr
    return _grid(path, arrays["x"], arrays["y"], arrays["z"], off_map)


_ASC_KEYS = ("ncols", "nrows", "xllcorner", "xllcenter", "yllcorner", "yllcenter",
             "cellsize", "dx", "dy", "nodata_value")


def load_asc(path, *, off_map: str = "clamp") -> GridTerrain:
    """Load an ESRI ASCII grid (``.asc``); rows are flipped so that ``y`` increases.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    off_map : {"clamp", "raise", "nan"}
        Off-map policy of the returned terrain.

    Returns
    -------
    GridTerrain
        The terrain, grid nodes at the cell centres, ``source`` = the path.

    Raises
    ------
    TerrainFileError
        Bad or missing header keys, non-numeric values, truncated or extra data
        (with line numbers), NODATA holes (count and first position).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="ascii", errors="replace")
    except FileNotFoundError:
        raise TerrainFileNotFoundError(f"terrain file not found: {str(path)!r}") from None
    except OSError as exc:
        raise TerrainFileError(f"{path}: cannot read ({exc})") from exc
    lines = text.splitlines()
    header: dict[str, float] = {}
    k = 0
    while k < len(lines):
        parts = lines[k].split()
        if not parts:
            k += 1
            continue
        if not parts[0][:1].isalpha() or parts[0].lower() in ("nan", "inf", "-inf"):
            break
        key = parts[0].lower()
        if key not in _ASC_KEYS:
            raise TerrainFileError(
                f"{path}, line {k + 1}: unknown header key {parts[0]!r}; an ESRI ASCII grid "
                "header has ncols, nrows, xllcorner|xllcenter, yllcorner|yllcenter, cellsize "
                "and optionally NODATA_value")
        if len(parts) != 2:
            raise TerrainFileError(
                f"{path}, line {k + 1}: header key {parts[0]} needs exactly one value; "
                f"got {lines[k].strip()!r}")
        try:
            header[key] = float(parts[1])
        except ValueError:
            raise TerrainFileError(
                f"{path}, line {k + 1}: value of {parts[0]} is not a number: "
                f"{short(parts[1])}") from None
        if not math.isfinite(header[key]) and key != "nodata_value":
            raise TerrainFileError(
                f"{path}, line {k + 1}: value of {parts[0]} must be finite; got {parts[1]!r}")
        if key not in ("ncols", "nrows", "nodata_value") and \
                abs(header[key]) > MAX_POSITION:
            raise TerrainFileError(
                f"{path}, line {k + 1}: value of {parts[0]} is beyond the plausible "
                f"{MAX_POSITION:g} m; got {parts[1]!r}")
        k += 1
    first_data = k
    need = [name for name, alts in (("ncols", ("ncols",)), ("nrows", ("nrows",)),
                                    ("xllcorner|xllcenter", ("xllcorner", "xllcenter")),
                                    ("yllcorner|yllcenter", ("yllcorner", "yllcenter")),
                                    ("cellsize", ("cellsize", "dx")))
            if not any(a in header for a in alts)]
    if need:
        raise TerrainFileError(
            f"{path}: ESRI ASCII header lacks {', '.join(need)} (header ends at line "
            f"{first_data + 1}); expected ncols, nrows, xllcorner|xllcenter, "
            "yllcorner|yllcenter, cellsize [, NODATA_value]")
    for a, b in (("xllcorner", "xllcenter"), ("yllcorner", "yllcenter")):
        if a in header and b in header:
            raise TerrainFileError(f"{path}: header gives both {a} and {b}; keep one")
    ncols, nrows = header["ncols"], header["nrows"]
    for name, v in (("ncols", ncols), ("nrows", nrows)):
        if v != int(v) or v < 1:
            raise TerrainFileError(f"{path}: {name} must be a positive integer; got {v:g}")
    ncols, nrows = int(ncols), int(nrows)
    dx = header.get("cellsize", header.get("dx"))
    dy = header.get("cellsize", header.get("dy", dx))
    for name, v in (("cellsize", dx), ("cellsize (dy)", dy)):
        if not (math.isfinite(v) and v > 0):
            raise TerrainFileError(f"{path}: {name} must be > 0; got {v:g}")

    # data: nrows * ncols numbers, north row first (rows may wrap across lines)
    counts = []
    tokens: list[str] = []
    for line in lines[first_data:]:
        parts = line.split()
        counts.append(len(parts))
        tokens.extend(parts)
    expected = nrows * ncols
    if len(tokens) != expected:
        cum = np.cumsum(counts) if counts else np.zeros(1, int)
        if len(tokens) < expected:
            row = len(tokens) // ncols
            raise TerrainFileError(
                f"{path}: truncated data: expected nrows x ncols = {nrows} x {ncols} = "
                f"{expected} values after the header (from line {first_data + 1}), found "
                f"{len(tokens)}; the file ends at line {len(lines)} inside data row {row + 1} "
                f"of {nrows}")
        extra_line = first_data + int(np.searchsorted(cum, expected, side="right")) + 1
        raise TerrainFileError(
            f"{path}: {len(tokens) - expected} value(s) beyond nrows x ncols = {expected}, "
            f"starting at line {extra_line}; check ncols/nrows")
    try:
        vals = np.array(tokens, dtype=np.float64)
    except ValueError:
        for m, tok in enumerate(tokens):
            try:
                float(tok)
            except ValueError:
                line_no = first_data + int(np.searchsorted(np.cumsum(counts), m, side="right"))
                raise TerrainFileError(
                    f"{path}, line {line_no + 1}: non-numeric value {tok!r} "
                    f"(data row {m // ncols + 1}, column {m % ncols + 1})") from None
        raise  # pragma: no cover - float() and numpy agree on what is a number
    zf = vals.reshape(nrows, ncols)              # north row first, as in the file
    x0 = header["xllcenter"] if "xllcenter" in header else header["xllcorner"] + 0.5 * dx
    y0 = header["yllcenter"] if "yllcenter" in header else header["yllcorner"] + 0.5 * dy
    x = x0 + dx * np.arange(ncols)
    y = y0 + dy * np.arange(nrows)
    holes = ~np.isfinite(zf)
    if "nodata_value" in header:
        holes |= _is_nodata(zf, header["nodata_value"])
    if holes.any():
        r, c = np.argwhere(holes)[0]
        raise TerrainFileError(
            f"{path}: {int(holes.sum())} of {zf.size} cells are NODATA "
            f"(value {header.get('nodata_value', float('nan')):g}) or not finite; the first "
            f"is data row {r + 1} (from the north), column {c + 1} at x = {x[c]:.6g}, "
            f"y = {y[nrows - 1 - r]:.6g}; fill the holes before loading")
    return _grid(path, x, y, zf[::-1], off_map)


def load_geotiff(path, *, cellsize=None, origin=None, off_map: str = "clamp") -> GridTerrain:
    """Load the first band of a GeoTIFF in projected metres (needs ``tifffile``).

    Parameters
    ----------
    path : str or os.PathLike
        The ``.tif``/``.tiff`` file.
    cellsize : float or (float, float), optional
        Pixel size (m) when the file has no ``ModelPixelScale``/``ModelTiepoint``
        tags; refused when it has them.
    origin : (float, float), optional
        Centre of the south-west pixel (m) for files without georeferencing;
        default ``(0, 0)``.
    off_map : {"clamp", "raise", "nan"}
        Off-map policy of the returned terrain.

    Returns
    -------
    GridTerrain
        The terrain, nodes at the pixel centres, ``source`` = the path.

    Raises
    ------
    TerrainFileError
        ``tifffile`` missing, unreadable file, geographic or non-metre CRS,
        rotated raster, no georeferencing and no ``cellsize``, holes.
    """
    try:
        import tifffile
    except ImportError:
        raise TerrainFileError(
            f"reading GeoTIFF {str(path)!r} needs the optional tifffile package: "
            "pip install sqp_tan[geotiff]  (or convert the map to .npz or .asc)") from None
    path = Path(path)
    if not path.is_file():
        raise TerrainFileNotFoundError(f"terrain file not found: {str(path)!r}")
    try:
        with tifffile.TiffFile(path) as tif:
            page = tif.pages[0]
            data = page.asarray()
            tags = {tag.code: tag.value for tag in page.tags.values()}
    except Exception as exc:  # tifffile raises many types for corrupt files
        raise TerrainFileError(f"{path}: not a readable TIFF file ({exc})") from exc
    data = np.squeeze(np.asarray(data))
    if data.ndim != 2:
        raise TerrainFileError(
            f"{path}: expected a single-band raster; got array shape {np.shape(data)}")
    if data.dtype.kind not in "iuf":
        raise TerrainFileError(f"{path}: pixel type {data.dtype} is not numeric")
    nrows, ncols = data.shape
    keys = _geokeys(tags.get(34735))
    if keys.get(1024) == 2:
        raise TerrainFileError(
            f"{path}: geographic (longitude/latitude) GeoTIFF; only projected CRS in metres "
            "are supported: reproject it, e.g. gdalwarp -t_srs EPSG:<UTM zone> in.tif out.tif")
    if 3076 in keys and keys[3076] != 9001:
        raise TerrainFileError(
            f"{path}: linear unit code {keys[3076]} is not metres (9001); reproject to metres")
    scale, tie = tags.get(33550), tags.get(33922)
    if scale is not None and tie is not None:
        if cellsize is not None or origin is not None:
            raise ParameterError(
                f"{path} is georeferenced (ModelPixelScale/ModelTiepoint); drop cellsize/origin")
        sx, sy = float(scale[0]), float(scale[1])
        if not (sx > 0 and sy > 0):
            raise TerrainFileError(f"{path}: ModelPixelScale must be positive; got {scale}")
        ti, tj, _, tx, ty = (float(v) for v in tie[:5])
        half = 0.0 if keys.get(1025) == 2 else 0.5      # PixelIsPoint : PixelIsArea
        x = tx + (np.arange(ncols) + half - ti) * sx
        y_rows = ty - (np.arange(nrows) + half - tj) * sy    # north row first
    elif 34264 in tags:
        raise TerrainFileError(
            f"{path}: ModelTransformation georeferencing (possibly rotated) is not supported; "
            "write ModelPixelScale/ModelTiepoint (north-up), e.g. with gdalwarp")
    else:
        if cellsize is None:
            raise TerrainFileError(
                f"{path}: no georeferencing tags (ModelPixelScale/ModelTiepoint); pass "
                "cellsize= (m) and optionally origin=(x0, y0), the south-west pixel centre")
        cs = np.atleast_1d(np.asarray(cellsize, dtype=np.float64))
        if cs.shape not in ((1,), (2,)) or not np.all(np.isfinite(cs)) or np.any(cs <= 0):
            raise ParameterError(f"cellsize must be > 0, one value or (dx, dy); got {cellsize!r}")
        sx, sy = (float(cs[0]), float(cs[-1]))
        ox, oy = as_array("origin", (0.0, 0.0) if origin is None else origin, (2,))
        x = ox + sx * np.arange(ncols)
        y_rows = oy + sy * np.arange(nrows)[::-1]
    z = data.astype(np.float64)
    holes = ~np.isfinite(z)
    nodata = tags.get(42113)
    if nodata is not None:
        try:
            holes |= _is_nodata(z, float(str(nodata).strip("\x00 ")))
        except ValueError:
            pass
    if holes.any():
        r, c = np.argwhere(holes)[0]
        raise TerrainFileError(
            f"{path}: {int(holes.sum())} of {z.size} pixels are NODATA or not finite; the first "
            f"is row {r} (from the north), column {c} at x = {x[c]:.6g}, y = {y_rows[r]:.6g}; "
            "fill the holes before loading")
    return _grid(path, x, y_rows[::-1], z[::-1], off_map)


def _geokeys(directory) -> dict[int, int]:
    """Short-valued keys of a GeoKeyDirectory tag (``{key id: value}``)."""
    if directory is None:
        return {}
    d = [int(v) for v in np.ravel(directory)]
    out = {}
    for k in range(4, 4 + 4 * d[3], 4):
        key, loc, _count, value = d[k:k + 4]
        if loc == 0:
            out[key] = value
    return out


# ---------------------------------------------------------------------------- writing
def _check_grid(x, y, z):
    x = as_array("x", x, (None,))
    y = as_array("y", y, (None,))
    z = as_array("z", z, (y.size, x.size), finite=False)
    return x, y, z


def save_terrain_npz(path, x, y, z) -> None:
    """Write a terrain ``.npz`` with float64 arrays ``x``, ``y``, ``z``.

    Parameters
    ----------
    path : str or os.PathLike
        Destination (``.npz`` is appended by numpy if missing).
    x, y : array_like (nx,), (ny,)
        Grid axes (m).
    z : array_like (ny, nx)
        Heights (m), ``z[j, i]`` at ``(x[i], y[j])``.

    Returns
    -------
    None
    """
    x, y, z = _check_grid(x, y, z)
    np.savez(path, x=x, y=y, z=z)


def save_terrain_asc(path, x, y, z, nodata: float = -9999) -> None:
    """Write an ESRI ASCII grid (``xllcorner`` header, rows north to south).

    Parameters
    ----------
    path : str or os.PathLike
        Destination.
    x, y : array_like (nx,), (ny,)
        Increasing, regularly spaced axes with the same step (the cell size).
    z : array_like (ny, nx)
        Heights (m); NaN cells are written as ``nodata``.
    nodata : float
        The ``NODATA_value``.

    Returns
    -------
    None

    Raises
    ------
    TerrainError
        Axes with different or irregular steps (ESRI grids have square cells).
    """
    x, y, z = _check_grid(x, y, z)
    dx = np.diff(x)
    dy = np.diff(y)
    cs = float(dx.mean()) if dx.size else float(dy.mean())
    if (dx.size and np.ptp(dx) > 1e-9 * cs) or (dy.size and np.ptp(dy) > 1e-9 * cs) \
            or (dy.size and abs(dy.mean() - cs) > 1e-9 * cs) or not cs > 0:
        raise TerrainError(
            "an ESRI ASCII grid needs increasing axes with one common step (square cells); "
            "use save_terrain_npz for other grids")
    zz = np.where(np.isfinite(z), z, nodata)[::-1]
    with open(path, "w", encoding="ascii") as fh:
        fh.write(f"ncols {x.size}\nnrows {y.size}\n")
        fh.write(f"xllcorner {float(x[0] - 0.5 * cs)!r}\nyllcorner {float(y[0] - 0.5 * cs)!r}\n")
        fh.write(f"cellsize {cs!r}\nNODATA_value {nodata:g}\n")
        np.savetxt(fh, zz, fmt="%.17g")


# ---------------------------------------------------------------------------- Jacksboro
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

