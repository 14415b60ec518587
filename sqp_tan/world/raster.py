"""Reading geo-referenced rasters: CRS, units, resampling into the local frame, voids.

:func:`load_raster` reads band 1 of a GeoTIFF (or any raster GDAL reads) with
``rasterio`` and ``pyproj`` (the optional ``geo`` extra, ``pip install
sqp_tan[geo]``) into a :class:`~sqp_tan.dem.GridTerrain` in metres of the
local frame of the file (:class:`~sqp_tan.geo.LocalFrame`, centred on the file),
with a :class:`~sqp_tan.geo.GeoReference` (``terrain.georef``).

**Resampling** (:mod:`sqp_tan.world.raster_resample`). The heights are interpolated
with the C2 bicubic spline of :class:`~sqp_tan.dem.GridTerrain` fitted on the raster's
own grid (degrees or metres), at the nodes of a regular grid of the local frame: the
node positions are transformed by pyproj (exactly on a lattice of nodes about 1 km
apart and, between them, by a bicubic spline of that smooth map, checked against the
exact transform on 20 rows of nodes to 1e-4 pixel, else every node exactly), the grid
has the raster's native pixel size in metres at the centre, and covers a north-up
rectangle inside the area read (no node outside the data) within 1000 km of the
frame's centre. A geographic raster stored past the antimeridian (179.85..180.15) is
read on both sides of it.

**Size.** The pixels read and the nodes resampled are estimated before the work and
refused above :data:`~sqp_tan.world.raster_resample.MAX_TERRAIN_NODES` (1e8) on every
machine; a smaller grid that needs more memory than is available is a warning.

**Units.** Horizontal units come from the CRS. A raster without a CRS is
refused unless its units are stated: ``units="m"`` (a local metric grid, no
lon/lat) or ``crs=`` (the CRS to assume). A TIFF without any georeferencing
also needs ``cellsize=`` (metres). Heights are the stored values times the band's
declared scale, plus its offset, in its declared unit (metres, or feet converted).

**Voids** (nodata or NaN cells). Policy ``voids="fill"`` (the default of this
module): a void of at most ``max_void_cells`` connected cells (4-neighbour
connectivity) is filled with the discrete harmonic interpolant of its
surrounding cells (each filled cell is the mean of its four neighbours, the
solution of Laplace's equation with the valid cells as boundary values; the
map edge is a no-flux boundary). Away from the map edge this reproduces a
plane exactly (at the edge the no-flux condition flattens it); it is the
smoothest surface through the boundary, so a filled void claims no terrain
information that the data do not show. A larger void is refused with its size
and position; ``voids="refuse"`` refuses any void. No NaN height can reach the
filter, the Fisher recursion or the planner: :class:`~sqp_tan.dem.GridTerrain`
refuses non-finite heights.

"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._typing import PathLike
from .._validation import CLI_GEOREF_HINT
from ..errors import ParameterError, TerrainFileError
from .geo import GeoReference, LocalFrame, frame_of_file, is_raster_file
from .raster_resample import check_terrain_size, resample_to_frame
from .raster_window import check_cut_voids, check_not_truncated, pixel_window, read_band

if TYPE_CHECKING:
    from .dem import GridTerrain

__all__ = [
    "load_raster",
    "save_terrain_geotiff",
    "raster_frame",
    "fill_voids",
    "lonlat_to_terrain",
    "VOID_POLICIES",
    "DEFAULT_MAX_VOID_CELLS",
]

#: Accepted values of the ``voids`` option.
VOID_POLICIES = ("fill", "refuse")

#: Largest void (connected nodata cells) filled by default (a 50 x 50 block).
DEFAULT_MAX_VOID_CELLS = 2500

_SMALLER_REGION = ("fly a smaller region: give both --start and --target (start and "
                   "target_xy), so that only what the flight can reach is read, or cut the "
                   "map first (gdal_translate -srcwin / -projwin)")


def _require(path: PathLike) -> tuple[ModuleType, ModuleType]:
    try:
        import pyproj
        import rasterio
    except ImportError:
        raise TerrainFileError(
            f"reading the geo-referenced raster {str(path)!r} needs the optional rasterio "
            "and pyproj packages: pip install sqp_tan[geo]") from None
    return rasterio, pyproj


# ----------------------------------------------------------------------------- voids
def fill_voids(z: ArrayLike, voids: ArrayLike, *, max_void_cells: int = DEFAULT_MAX_VOID_CELLS,
               policy: str = "fill", where: str = "raster") -> tuple[np.ndarray, int]:
    """Apply the void policy: harmonic fill of small voids, refusal of large ones.

    Parameters
    ----------
    z : array_like (ny, nx)
        Heights; the values at void cells are ignored.
    voids : array_like of bool (ny, nx)
        True at void (nodata) cells.
    max_void_cells : int
        Largest connected void (4-connectivity) that is filled.
    policy : {"fill", "refuse"}
        ``"refuse"``: any void is an error.
    where : str
        Name of the data in error messages (the file).

    Returns
    -------
    z : ndarray (ny, nx)
        A float64 copy with the voids filled.
    filled : int
        Number of filled cells.

    Raises
    ------
    TerrainFileError
        Voids the policy does not fill (count, size and position).
    ParameterError
        Unknown policy.
    """
    if policy not in VOID_POLICIES:
        raise ParameterError(f"voids must be one of {', '.join(map(repr, VOID_POLICIES))}; "
                             f"got {policy!r}")
    z = np.array(z, dtype=np.float64)
    voids = np.asarray(voids, dtype=bool) | ~np.isfinite(z)
    n = int(voids.sum())
    if n == 0:
        return z, 0
    r, c = np.argwhere(voids)[0]
    if policy == "refuse" or n == voids.size:
        raise TerrainFileError(
            f"{where}: {n} of {voids.size} cells are voids (nodata or not finite); the first is "
            f"row {r} (from the first row read), column {c}"
            + ("" if n == voids.size else "; voids='fill' fills small ones"))
    from scipy import ndimage, sparse
    from scipy.sparse.linalg import spsolve

    labels, count = ndimage.label(voids)
    sizes = np.bincount(labels.ravel())[1:]
    big = int(np.argmax(sizes))
    if sizes[big] > max_void_cells:
        rr, cc = np.argwhere(labels == big + 1)[0]
        raise TerrainFileError(
            f"{where}: a void of {int(sizes[big])} connected cells (first at row {rr}, "
            f"column {cc}) is larger than max_void_cells = {max_void_cells}; {count} void(s), "
            f"{n} cells in all. Large voids are refused rather than invented: fill them from "
            "another source, or fly elsewhere (a smaller window)")
    ny, nx = z.shape
    idx = -np.ones(z.shape, dtype=np.int64)
    idx[voids] = np.arange(n)
    rows, cols = np.nonzero(voids)
    diag = np.zeros(n)
    rhs = np.zeros(n)
    ii, jj = [], []
    for dr, dc in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        r2, c2 = rows + dr, cols + dc
        ok = (r2 >= 0) & (r2 < ny) & (c2 >= 0) & (c2 < nx)
        k = np.nonzero(ok)[0]
        diag[k] += 1.0
        nb = idx[r2[k], c2[k]]
        unknown = nb >= 0
        ii.append(k[unknown])
        jj.append(nb[unknown])
        np.add.at(rhs, k[~unknown], z[r2[k[~unknown]], c2[k[~unknown]]])
    ii, jj = np.concatenate(ii), np.concatenate(jj)  # type: ignore[assignment]
    A = sparse.csr_matrix((np.r_[diag, -np.ones(ii.size)], (np.r_[np.arange(n), ii],  # type: ignore[attr-defined]
                                                              np.r_[np.arange(n), jj])),
                          shape=(n, n))
    z[voids] = spsolve(A.tocsc(), rhs)
    return z, n


# ----------------------------------------------------------------------------- frames
def _open(path: PathLike) -> Any:
    rasterio, _ = _require(path)
    from rasterio.errors import NotGeoreferencedWarning, RasterioIOError

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NotGeoreferencedWarning)
            return rasterio.open(path)
    except RasterioIOError as exc:
        raise TerrainFileError(f"{path}: not a readable raster ({exc})") from exc


def _source_crs(src: Any, crs: Any, path: PathLike) -> Any:
    _, pyproj = _require(path)
    if crs is not None:
        try:
            return pyproj.CRS.from_user_input(crs)
        except pyproj.exceptions.CRSError as exc:
            raise ParameterError(f"crs {crs!r} is not a coordinate reference system: {exc}"
                                 ) from None
    if src.crs is None:
        return None
    out = pyproj.CRS.from_wkt(src.crs.to_wkt())
    if not (out.is_geographic or out.is_projected):
        raise TerrainFileError(
            f"{path}: its CRS ({out.name}) is neither geographic nor projected, so its units "
            "cannot be established; pass crs='EPSG:...' or units='m' " + CLI_GEOREF_HINT)
    return out


def _crs_label(crs: Any) -> str:
    auth = crs.to_authority()
    return f"{auth[0]}:{auth[1]}" if auth else crs.name


def _frame_of(src: Any, crs: Any) -> LocalFrame:
    _, pyproj = _require(src.name)
    b = src.bounds
    to_ll = pyproj.Transformer.from_crs(crs, "EPSG:4326", always_xy=True)
    lon, lat = to_ll.transform(0.5 * (b.left + b.right), 0.5 * (b.bottom + b.top))
    return frame_of_file(lon, lat, src.name)


def raster_frame(path: PathLike, *, crs: Any = None) -> LocalFrame | None:
    """The local frame of a raster file (centred on the file), read from its header only.

    Parameters
    ----------
    path : str or os.PathLike
        The raster.
    crs : optional
        CRS to assume (anything :meth:`pyproj.CRS.from_user_input` takes) for a
        raster without one.

    Returns
    -------
    LocalFrame or None
        ``None`` for a raster without a CRS.
    """
    p = Path(os.fspath(path))
    try:
        st = p.stat()
    except OSError:
        st = None
    key = (str(p.resolve()), None if st is None else (st.st_mtime_ns, st.st_size, st.st_ino,
                                                      st.st_ctime_ns),
           None if crs is None else str(crs))
    if st is None or key not in _FRAMES:
        with _open(path) as src:
            c = _source_crs(src, crs, path)
            frame = None if c is None else _frame_of(src, c)
        if st is None:
            return frame
        _FRAMES[key] = frame
    return _FRAMES[key]


# raster frames by (path, (mtime, size), crs): Scenario validation asks for them often
_FRAMES: dict = {}


# ----------------------------------------------------------------------------- reading
def load_raster(path: PathLike, *, window: tuple[float, float, float, float] | None = None,
                crs: Any = None, units: str | None = None,
                cellsize: float | tuple[float, float] | None = None,
                origin: tuple[float, float] | None = None,
                voids: str = "fill", max_void_cells: int = DEFAULT_MAX_VOID_CELLS,
                off_map: str = "clamp") -> GridTerrain:
    """Read band 1 of a raster with rasterio into a terrain in the local frame.

    Parameters
    ----------
    path : str or os.PathLike
        GeoTIFF or any raster GDAL reads.
    window : (float, float, float, float), optional
        ``(xmin, xmax, ymin, ymax)`` (m, local frame): read only the pixels
        covering it (clipped to the raster). Default: the whole raster.
    crs : optional
        CRS to assume when the file has none (``"EPSG:4326"``, ...).
    units : {"m"}, optional
        States that a raster without a CRS is in metres (a local grid).
    cellsize : float or (float, float), optional
        Pixel size (m) of a raster without any georeferencing.
    origin : (float, float), optional
        With ``cellsize``: centre of the south-west pixel (m), default ``(0, 0)``.
    voids : {"fill", "refuse"}
        Void policy (module docstring).
    max_void_cells : int
        Largest void filled.
    off_map : {"clamp", "raise", "nan"}
        Off-map policy of the terrain.

    Returns
    -------
    GridTerrain
        ``source`` = the path; ``georef`` a :class:`GeoReference`.

    Raises
    ------
    TerrainFileError
        Unreadable file, units that cannot be established, rotated rasters,
        voids the policy refuses, a window off the raster.
    ParameterError
        Options that contradict the file.
    """
    path = Path(os.fspath(path))
    if units not in (None, "m"):
        raise ParameterError(f"units must be 'm' (metres) or None; got {units!r}")
    try:
        return _read_raster(path, window, crs, units, cellsize, origin, voids,
                            max_void_cells, off_map)
    except MemoryError as exc:
        raise _out_of_memory(path, exc) from None


def _read_raster(path: Path, window: tuple[float, float, float, float] | None, crs: Any,
                 units: str | None, cellsize: float | tuple[float, float] | None,
                 origin: tuple[float, float] | None, voids: str, max_void_cells: int,
                 off_map: str) -> GridTerrain:
    """:func:`load_raster` after its options are checked."""
    from .dem import GridTerrain

    with _open(path) as src:
        if src.count < 1:
            raise TerrainFileError(f"{path}: the raster has no band")
        check_not_truncated(src, path)
        t, scrs, how = _placement(src, path, crs, units, cellsize, origin)
        frame = None if scrs is None else _frame_of(src, scrs)
        rows, cols = src.height, src.width
        if rows < 4 or cols < 4:  # the bicubic spline needs 4 x 4 nodes; resampling 2
            raise TerrainFileError(
                f"{path}: the raster has {cols} x {rows} pixels; a terrain needs at least "
                "4 x 4 (use a larger extract of the map)")
        r0, c0, nr, nc = 0, 0, rows, cols
        if window is not None:
            r0, c0, nr, nc = pixel_window(window, t, frame, scrs, rows, cols, path)
        # estimated before reading: a sparse file can declare far more pixels than fit
        check_terrain_size(float(nr) * nc, f"{path}: reading {nc} x {nr} pixels (of {cols} "
                           f"x {rows})", _SMALLER_REGION)
        from rasterio.windows import Window

        win = Window(c0, r0, nc, nr)
        z, mask = read_band(src, win, path)
        if src.nodata is not None and not np.isnan(src.nodata):
            mask |= z == src.nodata
        z = _declared_heights(src, z, path)
        check_cut_voids(src, mask, (r0, c0, nr, nc), max_void_cells, path)
    z, filled = fill_voids(z, mask, max_void_cells=max_void_cells, policy=voids,
                           where=f"{path} (window rows {r0}..{r0 + nr - 1}, "
                                 f"columns {c0}..{c0 + nc - 1})")
    # pixel-centre coordinates of the window in the source CRS
    X = t.c + (c0 + np.arange(nc) + 0.5) * t.a
    Y = t.f + (r0 + np.arange(nr) + 0.5) * t.e
    if t.a < 0:
        X, z = X[::-1], z[:, ::-1]
    if t.e < 0:                                   # north-up: first row is the north
        Y, z = Y[::-1], z[::-1]
    georef = GeoReference(source=str(path), crs=None if scrs is None else _crs_label(scrs),
                          frame=frame, units=how, shape=(rows, cols),
                          window=(r0, c0, nr, nc), voids_filled=filled, void_policy=voids)
    try:
        if frame is None:
            ter = GridTerrain(X, Y, z, off_map=off_map, source=str(path))
        else:
            xl, yl, zl = resample_to_frame(X, Y, z, scrs, frame, path, _SMALLER_REGION)
            ter = GridTerrain(xl, yl, zl, off_map=off_map, source=str(path))
    except (ParameterError, TerrainFileError):
        raise
    except ValueError as exc:
        raise TerrainFileError(f"{path}: {exc}") from exc
    ter.georef = georef
    return ter


def _out_of_memory(path: PathLike, exc: MemoryError) -> TerrainFileError:
    """A read that ran out of memory although it was within the size limit (the
    machine had less free memory than the grid needs), named with the way out."""
    return TerrainFileError(f"{path}: ran out of memory while reading and resampling the "
                            f"raster ({exc or 'MemoryError'}); {_SMALLER_REGION}")


def _placement(src: Any, path: PathLike, crs: Any, units: str | None,
               cellsize: float | tuple[float, float] | None,
               origin: tuple[float, float] | None) -> tuple[Any, Any, str]:
    """The north-up geotransform, source CRS and units statement of an open raster.

    Refuses rotated rasters and options that contradict the file (see
    :func:`load_raster`); a raster without georeferencing is placed by ``cellsize``
    and ``origin``.
    """
    t = src.transform
    if t.b != 0 or t.d != 0:
        raise TerrainFileError(
            f"{path}: rotated raster (geotransform {tuple(t)[:6]}); warp it north-up first, "
            "e.g. gdalwarp in.tif out.tif")
    georeferenced = src.crs is not None or not t.is_identity
    scrs = _source_crs(src, crs, path)
    if not georeferenced and crs is not None:
        raise TerrainFileError(
            f"{path}: no geotransform, so crs= alone cannot place its pixels; pass "
            "cellsize= (m) and optionally origin= instead " + CLI_GEOREF_HINT)
    if not georeferenced:
        if cellsize is None:
            raise TerrainFileError(
                f"{path}: no georeferencing (no CRS, no geotransform); pass cellsize= (m) "
                "and optionally origin=(x0, y0), the south-west pixel centre "
                + CLI_GEOREF_HINT)
        from affine import Affine

        from .grid_files import stated_placement

        dx, dy, ox, oy = stated_placement(cellsize, origin)
        t = Affine(dx, 0.0, ox - 0.5 * dx, 0.0, -dy, oy + (src.height - 0.5) * dy)
        how = "metres, stated by cellsize="
    elif cellsize is not None or origin is not None:
        raise ParameterError(f"{path} is georeferenced; drop cellsize/origin")
    elif scrs is None:
        if units != "m":
            raise TerrainFileError(
                f"{path}: has a geotransform but no coordinate reference system, so the "
                "units of its coordinates cannot be established; state them: units='m' "
                "(a local grid in metres) or crs='EPSG:...' " + CLI_GEOREF_HINT)
        how = "metres, stated by units='m'"
    else:
        if units is not None:
            raise ParameterError(f"{path} has a CRS ({_crs_label(scrs)}); drop units=")
        how = "from the CRS"
    return t, scrs, how


#: height units a raster may declare, and their size in metres
_HEIGHT_UNITS = {"": 1.0, "m": 1.0, "metre": 1.0, "metres": 1.0, "meter": 1.0, "meters": 1.0,
                 "ft": 0.3048, "foot": 0.3048, "feet": 0.3048, "us-ft": 1200 / 3937,
                 "us_survey_foot": 1200 / 3937}


def _declared_heights(src: Any, z: np.ndarray, path: PathLike) -> np.ndarray:
    """Stored values as heights in metres: the band's declared scale, offset and unit
    (an int16 DEM with scale 0.1 holds decimetres); an unknown unit is refused."""
    scale = float((src.scales or (1.0,))[0] or 1.0)
    offset = float((src.offsets or (0.0,))[0] or 0.0)
    unit = str((src.units or ("",))[0] or "").strip().lower()
    if unit not in _HEIGHT_UNITS:
        raise TerrainFileError(
            f"{path}: its heights are in {unit!r}, a unit sqp_tan cannot convert to metres "
            f"(known: m, ft, us-ft); convert the file, e.g. gdal_calc")
    if not (np.isfinite(scale) and np.isfinite(offset)) or scale == 0.0:
        raise TerrainFileError(f"{path}: declares an unusable scale {scale!r} / offset "
                               f"{offset!r} for its values")
    if scale == 1.0 and offset == 0.0 and _HEIGHT_UNITS[unit] == 1.0:
        return z
    return (z * scale + offset) * _HEIGHT_UNITS[unit]


def save_terrain_geotiff(path: PathLike, x: ArrayLike, y: ArrayLike, z: ArrayLike, crs: Any,
                         *, nodata: float = -9999.0) -> None:
    """Write a north-up single-band float64 GeoTIFF with its CRS (needs rasterio).

    Parameters
    ----------
    path : str or os.PathLike
        Destination.
    x, y : array_like (nx,), (ny,)
        Increasing, regularly spaced pixel-centre coordinates in the units of
        ``crs`` (degrees of longitude and latitude for ``"EPSG:4326"``).
    z : array_like (ny, nx)
        Heights (m), ``z[j, i]`` at ``(x[i], y[j])``; NaN is written as ``nodata``.
    crs : str
        The CRS (``"EPSG:4326"``, ``"EPSG:32616"``, a WKT or PROJ string).
    nodata : float
        The nodata value.

    Returns
    -------
    None
    """
    rasterio, _ = _require(path)
    from affine import Affine

    from .._validation import as_array

    x = as_array("x", x, (None,))
    y = as_array("y", y, (None,))
    z = as_array("z", z, (y.size, x.size), finite=False)
    if x.size < 2 or y.size < 2 or np.any(np.diff(x) <= 0) or np.any(np.diff(y) <= 0):
        raise ParameterError("x and y must be increasing with at least 2 values each")
    dx, dy = (x[-1] - x[0]) / (x.size - 1), (y[-1] - y[0]) / (y.size - 1)
    t = Affine(dx, 0.0, x[0] - 0.5 * dx, 0.0, -dy, y[-1] + 0.5 * dy)
    from .._io import atomic_save

    data = np.where(np.isfinite(z), z, nodata)[::-1]

    def save(tmp: str) -> None:
        with rasterio.open(tmp, "w", driver="GTiff", height=y.size, width=x.size, count=1,
                           dtype="float64", crs=crs, transform=t, nodata=nodata) as dst:
            dst.write(data, 1)

    atomic_save(path, save, suffix=".tif")


def lonlat_to_terrain(terrain: str, lonlat: Sequence[float] | np.ndarray, *,
                      name: str = "lonlat") -> tuple[float, float]:
    """Local-frame position (m) of a lon/lat on a geo-referenced terrain file.

    Parameters
    ----------
    terrain : str
        A raster file with a CRS.
    lonlat : (float, float)
        Longitude, latitude (degrees).
    name : str
        Name of the option in error messages.

    Returns
    -------
    (float, float)
        ``(x, y)`` (m).

    Raises
    ------
    ParameterError
        A terrain without a CRS, or out-of-range coordinates.
    """
    lon, lat = (float(v) for v in lonlat)
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise ParameterError(f"{name} must be (longitude, latitude) in degrees; got {lonlat!r}")
    frame = raster_frame(terrain) if is_raster_file(str(terrain)) else None
    if frame is None:
        raise ParameterError(
            f"{name} needs a geo-referenced terrain (a raster file with a CRS, e.g. a "
            f"GeoTIFF); terrain {terrain!r} has no coordinate reference system: give the "
            "position in metres instead")
    x, y = frame.to_local(lon, lat)
    return float(x), float(y)
