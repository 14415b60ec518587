"""Gridded terrain files without rasterio: ``.npz``, ESRI ASCII ``.asc``, the GeoTIFF fallback.

The readers return a :class:`~sqp_tan.dem.GridTerrain` and raise
:class:`~sqp_tan.errors.TerrainFileError` naming the file; the writers make small
files for tests and examples. :func:`sqp_tan.terrain_io.load_terrain` dispatches
to them (and to :func:`sqp_tan.raster.load_raster` for GDAL rasters) and
re-exports them; the formats are described there.
"""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import ArrayLike

from .._typing import PathLike
from .._validation import CLI_GEOREF_HINT, MAX_POSITION, as_array, short
from ..errors import ParameterError, ShapeError, TerrainError, TerrainFileError
from .dem import GridTerrain

__all__ = ["load_npz", "load_asc", "load_geotiff", "read_geotiff_fallback",
           "save_terrain_npz", "save_terrain_asc", "TerrainFileNotFoundError", "NODATA_RTOL",
           "GEOTIFF_FALLBACK_DEPRECATION"]


class TerrainFileNotFoundError(TerrainFileError, FileNotFoundError):
    """A terrain file does not exist (``except FileNotFoundError`` catches it too)."""

#: relative tolerance of a NODATA match: a NODATA value written with six significant
#: digits (``%g``, e.g. ``-3.40282e+38`` for float32's lowest) still matches
NODATA_RTOL = 1e-5


def _is_nodata(z: np.ndarray, nodata: float) -> np.ndarray:
    """Cells equal to ``nodata`` up to :data:`NODATA_RTOL` (NaN NODATA: the NaN cells)."""
    if not math.isfinite(nodata):
        return np.isnan(z) if nodata != nodata else z == nodata
    return np.isclose(z, nodata, rtol=NODATA_RTOL, atol=0.0)


def _grid(path: PathLike, x: np.ndarray, y: np.ndarray, z: np.ndarray,
          off_map: str) -> GridTerrain:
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


def load_npz(path: PathLike, *, off_map: str = "clamp") -> GridTerrain:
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


def load_asc(path: PathLike, *, off_map: str = "clamp") -> GridTerrain:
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
    header, first_data = _asc_header(path, lines)
    ncols, nrows, dx, dy = _asc_geometry(path, header, first_data)
    zf = _asc_values(path, lines, first_data, nrows, ncols)   # north row first, as in the file
    x0 = header["xllcenter"] if "xllcenter" in header else header["xllcorner"] + 0.5 * dx
    y0 = header["yllcenter"] if "yllcenter" in header else header["yllcorner"] + 0.5 * dy
    x = x0 + dx * np.arange(ncols)
    y = y0 + dy * np.arange(nrows)
    _asc_check_holes(path, header, zf, x, y)
    return _grid(path, x, y, zf[::-1], off_map)


def _asc_header(path: Path, lines: list[str]) -> tuple[dict[str, float], int]:
    """The header keys (lower case) and values, and the index of the first data line."""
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
    return header, k


def _asc_geometry(path: Path, header: dict[str, float],
                  first_data: int) -> tuple[int, int, float, float]:
    """``(ncols, nrows, dx, dy)`` from a header, refusing missing or bad keys."""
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
    for name, v in (("cellsize", dx), ("cellsize (dy)", dy)):  # type: ignore[assignment]
        if not (math.isfinite(v) and v > 0):
            raise TerrainFileError(f"{path}: {name} must be > 0; got {v:g}")
    return ncols, nrows, dx, dy  # type: ignore[return-value]  # both keys checked above


def _asc_values(path: Path, lines: list[str], first_data: int, nrows: int,
                ncols: int) -> np.ndarray:
    """The data as an (nrows, ncols) array, north row first (rows may wrap across lines)."""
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
    return vals.reshape(nrows, ncols)


def _asc_check_holes(path: Path, header: dict[str, float], zf: np.ndarray, x: np.ndarray,
                     y: np.ndarray) -> None:
    """Refuse NODATA or non-finite cells of ``zf`` (north row first), naming the first."""
    nrows = zf.shape[0]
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


def stated_placement(cellsize: float | tuple[float, float] | ArrayLike,
                     origin: tuple[float, float] | ArrayLike | None
                     ) -> tuple[float, float, float, float]:
    """``(dx, dy, x0, y0)`` of a raster placed by hand: ``cellsize`` (m, one value or
    ``(dx, dy)``, each > 0) and ``origin`` (the south-west pixel centre, default
    ``(0, 0)``), as the GeoTIFF readers take them for a file without georeferencing."""
    cs = np.atleast_1d(np.asarray(cellsize, dtype=np.float64))
    if cs.shape not in ((1,), (2,)) or not np.all(np.isfinite(cs)) or np.any(cs <= 0):
        raise ParameterError(f"cellsize must be > 0, one value or (dx, dy); got {cellsize!r}")
    ox, oy = as_array("origin", (0.0, 0.0) if origin is None else origin, (2,))
    return float(cs[0]), float(cs[-1]), float(ox), float(oy)


#: the deprecation of the tifffile reader (:func:`load_geotiff`)
GEOTIFF_FALLBACK_DEPRECATION = (
    "the tifffile GeoTIFF reader is deprecated and will be removed: it reads north-up "
    "rasters in projected metres only (no CRS transform, window or void filling), so it "
    "does not give the answers of the rasterio reader; install the geo extra, "
    "pip install 'sqp_tan[geo]', and load_terrain reads GeoTIFF files with rasterio")


def load_geotiff(path: PathLike, *, cellsize: float | tuple[float, float] | None = None,
                 origin: tuple[float, float] | None = None,
                 off_map: str = "clamp") -> GridTerrain:
    """Load the first band of a GeoTIFF in projected metres (needs ``tifffile``).

    .. deprecated:: 0.2
        Emits a :class:`DeprecationWarning`: install the ``geo`` extra
        (rasterio and pyproj), through which :func:`~sqp_tan.terrain_io.load_terrain`
        reads GeoTIFF files in any CRS (:func:`sqp_tan.raster.load_raster`).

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
    import warnings

    warnings.warn(GEOTIFF_FALLBACK_DEPRECATION, DeprecationWarning, stacklevel=2)
    return read_geotiff_fallback(path, cellsize=cellsize, origin=origin, off_map=off_map)


def read_geotiff_fallback(path: PathLike, *,
                          cellsize: float | tuple[float, float] | None = None,
                          origin: tuple[float, float] | None = None,
                          off_map: str = "clamp") -> GridTerrain:
    """:func:`load_geotiff` without its deprecation warning (the caller gives it)."""
    try:
        import tifffile
    except ImportError:
        raise TerrainFileError(
            f"reading GeoTIFF {str(path)!r} needs rasterio and pyproj: pip install "
            "'sqp_tan[geo]' (or the deprecated tifffile reader: pip install "
            "sqp_tan[geotiff]; or convert the map to .npz or .asc)") from None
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
                "cellsize= (m) and optionally origin=(x0, y0), the south-west pixel centre "
                + CLI_GEOREF_HINT)
        sx, sy, ox, oy = stated_placement(cellsize, origin)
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


def _geokeys(directory: Any) -> dict[int, int]:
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
def _check_grid(x: ArrayLike, y: ArrayLike, z: ArrayLike
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    x = as_array("x", x, (None,))
    y = as_array("y", y, (None,))
    z = as_array("z", z, (y.size, x.size), finite=False)
    return x, y, z


def save_terrain_npz(path: PathLike, x: ArrayLike, y: ArrayLike, z: ArrayLike) -> None:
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
    from .._io import atomic_write

    x, y, z = _check_grid(x, y, z)
    path = os.fspath(path)
    if not path.endswith(".npz"):  # as numpy.savez names it
        path += ".npz"
    atomic_write(path, lambda fh: np.savez(fh, x=x, y=y, z=z), binary=True, suffix=".npz")


def save_terrain_asc(path: PathLike, x: ArrayLike, y: ArrayLike, z: ArrayLike,
                     nodata: float = -9999) -> None:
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
    from .._io import atomic_write

    zz = np.where(np.isfinite(z), z, nodata)[::-1]

    def write(fh: IO[str]) -> None:
        fh.write(f"ncols {x.size}\nnrows {y.size}\n")
        fh.write(f"xllcorner {float(x[0] - 0.5 * cs)!r}\nyllcorner {float(y[0] - 0.5 * cs)!r}\n")
        fh.write(f"cellsize {cs!r}\nNODATA_value {nodata:g}\n")
        np.savetxt(fh, zz, fmt="%.17g")

    atomic_write(path, write, binary=False, suffix=".asc")


# ---------------------------------------------------------------------------- Jacksboro
