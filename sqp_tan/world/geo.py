"""Geo-referenced terrain: the local east-north frame, and the window a flight reads.

Real elevation models (SRTM, Copernicus GLO-30, national LiDAR grids) come as
GeoTIFF tiles in geographic longitude/latitude (EPSG:4326) or a projected CRS
such as UTM, with voids, and far larger than a flight. :mod:`sqp_tan.raster`
reads them (with ``rasterio`` and ``pyproj``, the optional ``geo`` extra,
``pip install sqp_tan[geo]``) into a :class:`~sqp_tan.dem.GridTerrain` in metres of
a **local frame**, with a :class:`GeoReference` describing where it came from
(``terrain.georef``). This module holds the frame, the reference and the
flight geometry; reading, resampling and voids are in :mod:`sqp_tan.raster`.

**The local frame.** Every raster with a CRS, projected or geographic, is
transformed into the azimuthal equidistant projection (``+proj=aeqd``, WGS 84
ellipsoid) centred on the centre of the raster file (:class:`LocalFrame`):
``x`` is east, ``y`` north, in metres, ``(0, 0)`` at the centre of the tile.
Distances from the centre are exact; the scale error elsewhere grows like
``(d / R_earth)**2 / 3``, below 1e-5 within 50 km. The frame depends on the
file only (not on the window read), so metric start and target coordinates
keep their meaning whatever part of the tile is loaded; use
:meth:`LocalFrame.to_local` and :meth:`LocalFrame.to_lonlat` to convert.

**Windowed reads.** ``window=(xmin, xmax, ymin, ymax)`` (metres of the local
frame) reads only the pixels covering that rectangle (plus a few for the
spline). :func:`flight_window` gives the rectangle a flight can reach: the
start, the target, the prior spread and the reachable set of the dynamics
with ``|u| <= u_max`` over ``T dt``, plus a margin. A scenario reads its
terrain through that window once its start and target are placed
(:func:`terrain_window`); give them (in metres or lon/lat) for a large tile,
since placing them from the map's extent reads the whole file first.

>>> import numpy as np
>>> fr = LocalFrame(lon0=-84.25, lat0=36.30)
>>> x, y = fr.to_local(-84.25 + 0.01, 36.30)
>>> round(float(x), 1), round(abs(float(y)), 3)   # 0.01 deg east of the origin
(898.2, 0.046)
>>> np.round(fr.to_lonlat(x, y), 9).tolist()
[-84.24, 36.3]
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ParameterError, TerrainFileError
from .state_layout import POSITION_VELOCITY_LAYOUT

if TYPE_CHECKING:
    from types import ModuleType

    import pyproj

    from .._typing import PathLike
    from .terrain import Terrain

__all__ = [
    "LocalFrame",
    "frame_of_file",
    "GeoReference",
    "flight_window",
    "terrain_window",
    "georef_record",
    "scenario_frame",
    "is_raster_file",
    "RASTER_SUFFIXES",
]

#: File name endings read with rasterio (GeoTIFF and other GDAL rasters).
RASTER_SUFFIXES = (".tif", ".tiff", ".img", ".vrt", ".hgt", ".dem", ".bil", ".nc", ".flt")

def _pyproj() -> ModuleType:
    try:
        import pyproj
    except ImportError:
        raise TerrainFileError(
            "a geo-referenced local frame needs the optional pyproj package: "
            "pip install sqp_tan[geo]") from None
    return pyproj


@dataclass(frozen=True)
class LocalFrame:
    """A local metric east-north frame: azimuthal equidistant projection about a point.

    Parameters
    ----------
    lon0, lat0 : float
        Longitude and latitude (degrees, WGS 84) of the origin.
    """

    lon0: float
    lat0: float

    def __post_init__(self) -> None:
        lon, lat = float(self.lon0), float(self.lat0)
        if not (math.isfinite(lon) and -180.0 <= lon <= 180.0):
            raise ParameterError(f"lon0 must be in [-180, 180] degrees; got {self.lon0!r}")
        if not (math.isfinite(lat) and -90.0 < lat < 90.0):
            raise ParameterError(f"lat0 must be in (-90, 90) degrees; got {self.lat0!r}")
        object.__setattr__(self, "lon0", lon)
        object.__setattr__(self, "lat0", lat)

    @property
    def proj4(self) -> str:
        """The PROJ string of the frame."""
        return (f"+proj=aeqd +lat_0={self.lat0!r} +lon_0={self.lon0!r} +x_0=0 +y_0=0 "
                "+datum=WGS84 +units=m +no_defs +type=crs")

    def crs(self) -> pyproj.CRS:
        """The frame as a :class:`pyproj.CRS`."""
        pyproj = _pyproj()
        return pyproj.CRS.from_proj4(self.proj4)

    def _transformer(self, inverse: bool) -> pyproj.Transformer:
        pyproj = _pyproj()
        a, b = "EPSG:4326", self.crs()
        if inverse:
            a, b = b, a  # type: ignore[assignment]
        return pyproj.Transformer.from_crs(a, b, always_xy=True)

    def to_local(self, lon: ArrayLike, lat: ArrayLike) -> np.ndarray:
        """East and north (m) of longitudes and latitudes (degrees).

        Parameters
        ----------
        lon, lat : array_like
            Degrees (WGS 84), broadcast together.

        Returns
        -------
        ndarray (2, ...)
            ``(x, y)``.
        """
        lon, lat = np.broadcast_arrays(np.asarray(lon, float), np.asarray(lat, float))
        x, y = self._transformer(False).transform(lon, lat)
        return np.array([x, y], dtype=np.float64)

    def to_lonlat(self, x: ArrayLike, y: ArrayLike) -> np.ndarray:
        """Longitudes and latitudes (degrees) of local east/north positions (m).

        Parameters
        ----------
        x, y : array_like
            Metres east and north of the origin, broadcast together.

        Returns
        -------
        ndarray (2, ...)
            ``(lon, lat)``.
        """
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        lon, lat = self._transformer(True).transform(x, y)
        return np.array([lon, lat], dtype=np.float64)

    def to_dict(self) -> dict:
        """Plain dict (``summary.json``): projection, origin and PROJ string."""
        return {"projection": "azimuthal equidistant (aeqd), WGS 84", "lon0": self.lon0,
                "lat0": self.lat0, "proj4": self.proj4}


@dataclass(frozen=True)
class GeoReference:
    """Where a gridded terrain came from and how it was put into metres.

    Parameters
    ----------
    source : str
        The file.
    crs : str or None
        The raster's CRS (``"EPSG:32616"``, or its name), ``None`` for a local grid.
    frame : LocalFrame or None
        The local east-north frame of the terrain's coordinates (``None``: the
        raster's own metric coordinates, no CRS).
    units : str
        How the horizontal units were established.
    shape : (int, int)
        Rows and columns of the whole raster.
    window : (int, int, int, int)
        ``(row_off, col_off, rows, cols)`` of the pixels read.
    voids_filled : int
        Cells filled by the void policy.
    void_policy : str
        The void policy applied.
    """

    source: str
    crs: str | None
    frame: LocalFrame | None
    units: str
    shape: tuple
    window: tuple
    voids_filled: int
    void_policy: str

    def to_dict(self) -> dict:
        """Plain-Python dict, as written into ``summary.json``."""
        d = asdict(self)
        d["frame"] = None if self.frame is None else self.frame.to_dict()
        d["shape"], d["window"] = list(self.shape), list(self.window)
        return d


# ----------------------------------------------------------------------------- flights
def flight_window(m0: ArrayLike, P0: ArrayLike, target: Sequence[float] | np.ndarray,
                  u_max: float,
                  horizon_s: float, *, nsigma: float = 5.0,
                  margin: float = 2000.0) -> tuple[float, float, float, float]:
    """The rectangle a flight can reach: start, target, prior spread and reachable set.

    For each horizontal axis the position ``p + v t +- u_max t^2 / 2`` for ``t`` in
    ``[0, horizon_s]``, with ``p`` and ``v`` within ``nsigma`` prior standard
    deviations of the prior mean, bounds every position a flight with controls
    ``|u_i| <= u_max`` can reach; the target is included, then ``margin`` added.

    Parameters
    ----------
    m0 : array_like (6,)
        Prior mean ``(x, y, z, vx, vy, vz)``.
    P0 : array_like (6, 6)
        Prior covariance.
    target : array_like (>= 2,)
        Target; its first two components are the horizontal position.
    u_max : float
        Bound on each acceleration component (m/s^2).
    horizon_s : float
        Flight duration ``T dt`` (s).
    nsigma : float
        Prior standard deviations covered.
    margin : float
        Added on every side (m).

    Returns
    -------
    (float, float, float, float)
        ``(xmin, xmax, ymin, ymax)`` (m).
    """
    m0 = np.asarray(m0, float)
    sd = np.sqrt(np.diag(np.asarray(P0, float)))
    tt = np.linspace(0.0, float(horizon_s), 101)
    out = []
    for i in (0, 1):
        p_lo, p_hi = m0[i] - nsigma * sd[i], m0[i] + nsigma * sd[i]
        v_lo, v_hi = m0[i + 3] - nsigma * sd[i + 3], m0[i + 3] + nsigma * sd[i + 3]
        reach = 0.5 * u_max * tt**2
        lo = min(np.min(p_lo + v_lo * tt - reach), np.min(p_lo + v_hi * tt - reach),
                 float(target[i]))
        hi = max(np.max(p_hi + v_hi * tt + reach), np.max(p_hi + v_lo * tt + reach),
                 float(target[i]))
        out += [float(lo - margin), float(hi + margin)]
    return out[0], out[1], out[2], out[3]


def georef_record(terrain: Terrain) -> dict[str, Any]:
    """``{"terrain_georef": ...}`` for a geo-referenced terrain, else ``{}``.

    Run records (and so ``summary.json``'s ``scenario`` section) carry it: the
    CRS, the local frame (projection and origin lon/lat), the source, the
    window read and the voids filled (:meth:`GeoReference.to_dict`).

    Parameters
    ----------
    terrain : Terrain

    Returns
    -------
    dict
    """
    georef = getattr(terrain, "georef", None)
    return {} if georef is None else {"terrain_georef": georef.to_dict()}


def scenario_frame(scenario: Any) -> LocalFrame | None:
    """The local frame a run's scenario dict records (its ``terrain_georef``), or
    ``None`` for a terrain that is not geo-referenced.

    Parameters
    ----------
    scenario : dict
        A run record's ``scenario`` (or ``summary.json``'s).

    Returns
    -------
    LocalFrame or None
    """
    georef = scenario.get("terrain_georef") if isinstance(scenario, dict) else None
    frame = georef.get("frame") if isinstance(georef, dict) else None
    if not isinstance(frame, dict):
        return None
    return LocalFrame(lon0=frame["lon0"], lat0=frame["lat0"])


def frame_of_file(lon: float, lat: float, path: PathLike) -> LocalFrame:
    """The local frame centred at a file's centre ``(lon, lat)`` (degrees): a longitude
    past the antimeridian is wrapped into [-180, 180); a centre at or past a pole is
    refused naming the file (its georeferencing cannot be right)."""
    lon, lat = float(lon), float(lat)
    if not (math.isfinite(lon) and math.isfinite(lat)) or not -90.0 < lat < 90.0:
        raise TerrainFileError(
            f"{path}: its centre is at latitude {lat:.6g} degrees, at or beyond a pole; the "
            "file's georeferencing (its CRS or its geotransform) cannot be right")
    return LocalFrame(lon0=(lon + 180.0) % 360.0 - 180.0, lat0=lat)


def is_raster_file(terrain: str) -> bool:
    """Whether ``terrain`` names a raster file read with rasterio (by its suffix, see
    :data:`RASTER_SUFFIXES`, or an ``.asc`` with a ``.prj``), not a registered map name.

    Parameters
    ----------
    terrain : str

    Returns
    -------
    bool
    """
    from .terrain import terrain_names

    if terrain in terrain_names():
        return False
    suffix = Path(terrain).suffix.lower()
    # an ESRI grid with a .prj sidecar is geo-referenced and read with rasterio too
    return suffix in RASTER_SUFFIXES or (suffix == ".asc"
                                         and Path(terrain).with_suffix(".prj").is_file())


def terrain_window(sc: Any) -> tuple[float, float, float, float] | None:
    """The window of a scenario's terrain to read, or ``None`` (read it all).

    A window is used for raster files read with rasterio once the scenario's
    start and target are placed (``sc.start`` and ``sc.target_xy`` set): the
    :func:`flight_window` of its prior, ``u_max`` and ``T dt``. A state whose first
    six components are not the position and velocity (``x1 .. v3``) reads the whole
    file.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    tuple or None
        ``(xmin, xmax, ymin, ymax)`` (m, local frame) or ``None``.
    """
    if sc.start is None or sc.target_xy is None or not is_raster_file(sc.terrain):
        return None
    if not all(importlib.util.find_spec(m) for m in ("rasterio", "pyproj")):
        return None            # the tifffile fallback reads whole files
    lay = sc.layout
    if lay.names[:6] != POSITION_VELOCITY_LAYOUT.names or lay.horizontal != (0, 1):
        return None            # the reachable set needs the position and its velocity
    return flight_window(sc.m0, sc.P0, sc.target, sc.u_max, sc.T * sc.dt)
