"""Resampling a raster into the local frame, for :func:`~sqp_tan.world.raster.load_raster`.

**The local grid** is a regular north-up grid of the local frame with the
raster's native pixel size (m) at the centre (a little finer on an axis where the
area read spans fewer than 4 of them, so that a 4 x 4 raster gives the 4 x 4 nodes
a spline needs), inside the footprint of the pixels
read (:func:`inscribed_box`): the box bounded by the footprint's four edges when
that box holds at least half of the footprint's area (every ordinary tile: its
edges are nearly straight), else the largest north-up rectangle inside the
footprint found on a 200 x 200 sampling of it (a tile touching a pole is a wedge,
whose narrowest row would leave no grid), with a warning giving the share of the
raster kept. The grid never reaches farther than :data:`FRAME_MAX_REACH_M` from
the frame's centre, where the azimuthal equidistant frame's scale error
``(d / R) / sin(d / R) - 1`` stays below 0.5%: a larger raster (a whole-world grid)
is read only within that distance of its centre, with a warning.

**Longitudes** of a geographic raster are taken in the raster's own range: a
tile stored as 179.85..180.15 degrees (or -180.15..-179.85) crossing the
antimeridian is read on both sides of it (:func:`unwrap_longitude`), not clamped
at 180 degrees.

**Memory.** :func:`check_terrain_size` is the one rule for every grid of a
terrain (pixels read, nodes resampled): more than :data:`MAX_TERRAIN_NODES`
nodes is refused on every machine alike; less, but more than the memory
available now, is a warning (the read may then fail, and says so).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ParameterError, SqpTanWarning, TerrainFileError

if TYPE_CHECKING:
    from .._typing import PathLike
    from .geo import LocalFrame

__all__ = ["resample_to_frame", "inscribed_box", "unwrap_longitude", "check_terrain_size",
           "MAX_TERRAIN_NODES", "FRAME_MAX_REACH_M", "BYTES_PER_NODE"]

#: The most nodes (pixels read or local-grid nodes) a terrain may hold: 1e8, about
#: 6.4 GB at :data:`BYTES_PER_NODE`; the same limit on every machine.
MAX_TERRAIN_NODES = 10 ** 8

#: memory per grid node while a raster is read and modelled (heights, mask, filled
#: copy, spline coefficients), bytes: the up-front estimate of a read
BYTES_PER_NODE = 64

#: How far (m) from the centre of its local frame a terrain grid reaches: 1000 km,
#: where the azimuthal equidistant frame's scale error is 0.4%.
FRAME_MAX_REACH_M = 1.0e6

# rows of the local grid resampled at once (bounds the scratch memory)
_ROW_BLOCK = 256
# spacing (m) of the lattice of nodes transformed exactly by pyproj when resampling
_LATTICE_M = 1000.0
# samples per axis of the footprint when its edge box is not enough
_FOOTPRINT_SAMPLES = 200

#: ``(x, y) -> (sx, sy)``: local-frame coordinates to the source CRS
_ToSource = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
#: ``(x (nx,), y (nb,)) -> (nb, nx, 2)``: source coordinates of a block of local nodes
_NodeTransform = Callable[[np.ndarray, np.ndarray], np.ndarray]
#: ``(xmin, xmax, ymin, ymax)`` (m)
_Box = tuple[float, float, float, float]


def check_terrain_size(nodes: float, what: str, fix: str, *, bytes_per_node: float =
                       BYTES_PER_NODE, available: float | None = None) -> None:
    """Refuse a terrain grid of more than :data:`MAX_TERRAIN_NODES` nodes; warn when it
    is smaller but needs more memory than is available now.

    Parameters
    ----------
    nodes : float
        Nodes (or pixels) of the grid.
    what : str
        What is read, for the message (names the file).
    fix : str
        The way out, for the message.
    bytes_per_node : float
        Memory per node (bytes).
    available : int, optional
        Memory available (bytes); default :func:`sqp_tan._validation.available_memory`.

    Raises
    ------
    ParameterError
        ``"<what> needs about X GB of memory (N nodes), more than the 1e+08 nodes
        (6.4 GB) a terrain may hold; <fix>"``.
    """
    from .._validation import available_memory

    need = float(bytes_per_node) * float(nodes)
    if nodes > MAX_TERRAIN_NODES:
        raise ParameterError(
            f"{what} needs about {need / 1e9:.3g} GB of memory ({float(nodes):.3g} nodes), "
            f"more than the {MAX_TERRAIN_NODES:.0e} nodes "
            f"({BYTES_PER_NODE * MAX_TERRAIN_NODES / 1e9:.3g} GB) a terrain may hold; {fix}")
    avail = available_memory() if available is None else available
    if avail is not None and need > avail:
        warnings.warn(f"{what} needs about {need / 1e9:.3g} GB of memory, more than the "
                      f"{avail / 1e9:.3g} GB available now; it may run out of memory "
                      f"({fix})", SqpTanWarning, stacklevel=3)


def unwrap_longitude(lon: ArrayLike, centre: float) -> np.ndarray:
    """Longitudes (degrees) shifted by 360 into ``centre +- 180``: a raster stored past
    the antimeridian (179.85..180.15) is read on both sides of it. Longitudes already
    in that range are returned unchanged (bit for bit).

    Parameters
    ----------
    lon : array_like
        Longitudes in degrees, as pyproj gives them (-180..180).
    centre : float
        The raster's centre longitude in its own coordinates.

    Returns
    -------
    ndarray

    Examples
    --------
    >>> unwrap_longitude([179.9, -179.9, 0.5], 180.0).tolist()
    [179.9, 180.1, 0.5]
    """
    lon = np.asarray(lon, dtype=np.float64)
    d = lon - centre
    return np.where(d > 180.0, lon - 360.0, np.where(d < -180.0, lon + 360.0, lon))


def _source_xy(back: Any, scrs: Any, centre: float) -> _ToSource:
    """``(x, y) -> (sx, sy)`` local frame to source CRS, geographic longitudes unwrapped
    to the raster's own range."""
    geographic = bool(scrs.is_geographic)

    def transform(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sx, sy = back.transform(x, y)
        if geographic:
            sx = unwrap_longitude(sx, centre)
        return np.asarray(sx, dtype=np.float64), np.asarray(sy, dtype=np.float64)

    return transform


def _edge_box(X: np.ndarray, Y: np.ndarray, fwd: Any
              ) -> tuple[_Box, float, tuple[np.ndarray, np.ndarray]]:
    """The box bounded by the footprint's four edges (pixel centres) and the
    footprint's area (shoelace formula on those edges)."""
    wx, wy = fwd.transform(np.full(Y.size, X[0]), Y)
    ex_, ey_ = fwd.transform(np.full(Y.size, X[-1]), Y)
    sx, sy = fwd.transform(X, np.full(X.size, Y[0]))
    nx_, ny_ = fwd.transform(X, np.full(X.size, Y[-1]))
    box = (float(np.max(wx)), float(np.min(ex_)), float(np.max(sy)), float(np.min(ny_)))
    px = np.concatenate([sx, ex_, nx_[::-1], wx[::-1]])
    py = np.concatenate([sy, ey_, ny_[::-1], wy[::-1]])
    with np.errstate(all="ignore"):
        area = 0.5 * abs(float(np.sum(px * np.roll(py, -1) - np.roll(px, -1) * py)))
    return box, area, (px, py)


def _largest_true_rectangle(inside: np.ndarray) -> tuple[int, int, int, int] | None:
    """``(j0, j1, i0, i1)`` (inclusive) of the largest all-True rectangle of a boolean
    matrix (the histogram method, one pass over its rows), or ``None``."""
    ny, nx = inside.shape
    height = np.zeros(nx, dtype=np.int64)
    best = 0
    where: tuple[int, int, int, int] | None = None
    for j in range(ny):
        height = np.where(inside[j], height + 1, 0)
        stack: list[int] = []
        for i in range(nx + 1):
            h = height[i] if i < nx else 0
            while stack and height[stack[-1]] >= h:
                top = stack.pop()
                left = stack[-1] + 1 if stack else 0
                area = int(height[top]) * (i - left)
                if area > best:
                    best, where = area, (j - int(height[top]) + 1, j, left, i - 1)
            stack.append(i)
    return where


def inscribed_box(X: np.ndarray, Y: np.ndarray, fwd: Any, to_source: _ToSource,
                  path: PathLike) -> _Box:
    """The north-up box ``(xmin, xmax, ymin, ymax)`` (m, local frame) of the local grid:
    inside the footprint of the pixel centres ``X``, ``Y`` (source CRS) and within
    :data:`FRAME_MAX_REACH_M` of the frame's centre (module docstring).

    Parameters
    ----------
    X, Y : ndarray
        Increasing pixel-centre coordinates of the area read (source CRS).
    fwd : pyproj.Transformer
        Source CRS to the local frame.
    to_source : callable
        ``(x, y) -> (sx, sy)``, the local frame to the source CRS.
    path : str
        The file, for messages.

    Returns
    -------
    (float, float, float, float)

    Raises
    ------
    TerrainFileError
        No part of the footprint lies within reach of the frame's centre.
    """
    box, area, (px, py) = _edge_box(X, Y, fwd)
    reach = FRAME_MAX_REACH_M
    w, h = box[1] - box[0], box[3] - box[2]
    if w > 0 and h > 0 and w * h >= 0.5 * area and max(map(abs, box)) <= reach:
        return box                                  # every ordinary tile, as always
    ok = np.isfinite(px) & np.isfinite(py)
    lo_x, hi_x = (max(float(np.min(px[ok])), -reach), min(float(np.max(px[ok])), reach)) \
        if ok.any() else (-reach, reach)
    lo_y, hi_y = (max(float(np.min(py[ok])), -reach), min(float(np.max(py[ok])), reach)) \
        if ok.any() else (-reach, reach)
    gx = np.linspace(lo_x, hi_x, _FOOTPRINT_SAMPLES)
    gy = np.linspace(lo_y, hi_y, _FOOTPRINT_SAMPLES)
    GX, GY = np.meshgrid(gx, gy)
    sx, sy = to_source(GX, GY)
    with np.errstate(all="ignore"):
        bx, by = fwd.transform(sx, sy)               # a round trip: no wrapped-around point
        inside = ((sx >= X[0]) & (sx <= X[-1]) & (sy >= Y[0]) & (sy <= Y[-1])
                  & (np.hypot(bx - GX, by - GY) <= 1.0) & (np.hypot(GX, GY) <= reach))
    found = _largest_true_rectangle(inside)
    if found is None:
        raise TerrainFileError(
            f"{path}: no part of the raster read lies within {reach / 1e3:.0f} km of the "
            "centre of its local frame (the centre of the file); cut the region you fly "
            "from the file first (gdal_translate -projwin), so that the frame is centred on it")
    j0, j1, i0, i1 = found
    out = (float(gx[i0]), float(gx[i1]), float(gy[j0]), float(gy[j1]))
    kept = (out[1] - out[0]) * (out[3] - out[2]) / area if area > 0 else float("nan")
    far = not ok.any() or max(float(np.max(np.abs(px[ok]))),
                              float(np.max(np.abs(py[ok])))) > reach
    where = f"x {out[0]:.6g}..{out[1]:.6g} m, y {out[2]:.6g}..{out[3]:.6g} m"
    if far:  # the edges' polygon is no measure of the area beyond the frame's reach
        why = (f"the raster reaches beyond {reach / 1e3:.0f} km of its centre, where the local "
               f"frame's scale error would exceed 0.4%; it is read only within that distance, "
               f"over the largest north-up rectangle inside its footprint: {where}")
    else:
        why = (f"the local grid covers the largest north-up rectangle inside the raster's "
               f"footprint, {where} ({100 * kept:.3g}% of the raster's area): the footprint is "
               "far from a rectangle (near a pole, meridians converge)")
    warnings.warn(f"{path}: {why}", SqpTanWarning, stacklevel=4)
    return out


def resample_to_frame(X: np.ndarray, Y: np.ndarray, z: np.ndarray, scrs: Any,
                      frame: LocalFrame, path: PathLike, fix: str
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heights on a regular local-frame grid inside the footprint of the source grid.

    Parameters
    ----------
    X, Y : ndarray (nx,), (ny,)
        Increasing pixel-centre coordinates (source CRS).
    z : ndarray (ny, nx)
        Heights (m).
    scrs : pyproj.CRS
        The source CRS.
    frame : LocalFrame
        The local frame.
    path : str
        The file, for messages.
    fix : str
        The way out of a grid too large, for the message.

    Returns
    -------
    xl, yl, zl : ndarray
        The local grid's axes (m) and heights (m).
    """
    import pyproj  # load_raster has checked it is installed

    from .dem import GridTerrain

    fwd = pyproj.Transformer.from_crs(scrs, frame.crs(), always_xy=True)
    back = pyproj.Transformer.from_crs(frame.crs(), scrs, always_xy=True)
    to_source = _source_xy(back, scrs, 0.5 * (X[0] + X[-1]))
    xmin, xmax, ymin, ymax = inscribed_box(X, Y, fwd, to_source, path)
    # native pixel size (m) at the centre
    xc, yc = X[X.size // 2], Y[Y.size // 2]
    px, py = fwd.transform(np.array([xc, xc + (X[1] - X[0]), xc]),
                           np.array([yc, yc, yc + (Y[1] - Y[0])]))
    dx = math.hypot(px[1] - px[0], py[1] - py[0])
    dy = math.hypot(px[2] - px[0], py[2] - py[0])
    nx = int(math.floor((xmax - xmin) / dx + 1e-9)) + 1
    ny = int(math.floor((ymax - ymin) / dy + 1e-9)) + 1
    # a box spanning 2..3 native pixels (a 4 x 4 raster: its edges converge by a
    # fraction of a pixel) gets the 4 nodes a spline needs, spaced a little finer
    if 2 <= nx < 4 and xmax - xmin >= 2.0 * dx:
        nx, dx = 4, (xmax - xmin) / 3.0
    if 2 <= ny < 4 and ymax - ymin >= 2.0 * dy:
        ny, dy = 4, (ymax - ymin) / 3.0
    check_terrain_size(float(nx) * ny, f"{path}: resampling onto a local grid of {nx} x {ny} "
                       "nodes", fix)
    if nx < 4 or ny < 4:
        raise TerrainFileError(
            f"{path}: the raster area read gives a local grid of {nx} x {ny} nodes of "
            f"{dx:.4g} x {dy:.4g} m (x {xmin:.6g}..{xmax:.6g} m, y {ymin:.6g}..{ymax:.6g} m); "
            "a terrain needs at least 4 x 4: read a larger area")
    xl = xmin + 0.5 * (xmax - xmin - (nx - 1) * dx) + dx * np.arange(nx)
    yl = ymin + 0.5 * (ymax - ymin - (ny - 1) * dy) + dy * np.arange(ny)
    # clamp: rounding at the footprint edge; evaluated once, so no per-cell table
    src_ter = GridTerrain(X, Y, z, cell_table=False)
    to_nodes = _node_transform(to_source, xl, yl, tol=1e-4 * min(abs(X[1] - X[0]),
                                                                   abs(Y[1] - Y[0])))
    zl = np.empty((ny, nx))
    for lo in range(0, ny, _ROW_BLOCK):
        hi = min(ny, lo + _ROW_BLOCK)
        zl[lo:hi] = src_ter.height(to_nodes(xl, yl[lo:hi]))
    return xl, yl, zl


def _node_transform(to_source: _ToSource, xl: np.ndarray, yl: np.ndarray, tol: float
                    ) -> _NodeTransform:
    """``(x (nx,), y (nb,)) -> (nb, nx, 2)`` source coordinates of a block of local nodes.

    pyproj transforms a lattice of nodes about every ``_LATTICE_M`` metres
    exactly; between them the (very smooth) map is interpolated by the
    not-a-knot bicubic spline of :mod:`sqp_tan.world.bspline`, evaluated separably on the
    tensor grid of nodes. The interpolant is checked against the exact
    transform at 2000 nodes off the lattice; if it is off by more than ``tol``
    (source units) every node is transformed exactly.
    """
    from .bspline import BSPLINE_POWER, prefilter

    def exact(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        XX, YY = np.meshgrid(x, y)
        sx, sy = to_source(XX, YY)
        return np.stack([sx, sy], axis=-1)

    mx = int(math.ceil((xl[-1] - xl[0]) / _LATTICE_M)) + 1
    my = int(math.ceil((yl[-1] - yl[0]) / _LATTICE_M)) + 1
    if xl.size * yl.size <= 16 * mx * my or mx < 4 or my < 4:
        return exact
    cx, cy = np.linspace(xl[0], xl[-1], mx), np.linspace(yl[0], yl[-1], my)
    lattice = exact(cx, cy)                                   # (my, mx, 2)
    coef = [prefilter(lattice[..., k]) for k in (0, 1)]       # (my + 2, mx + 2) each

    def weights(q: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        u = (q - c[0]) / (c[1] - c[0])
        i = np.clip(np.floor(u).astype(np.intp), 0, c.size - 2)
        t = u - i
        w = np.stack([np.ones_like(t), t, t * t, t**3], axis=-1) @ BSPLINE_POWER
        return i, w                                           # coefficients i .. i + 3

    ix, wx = weights(xl, cx)

    def interpolated(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        if x is not xl:
            return exact(x, y)
        jy, wy = weights(np.asarray(y, float), cy)
        out = np.empty((jy.size, xl.size, 2))
        for k in (0, 1):
            ty: Any = sum(wy[:, a, None] * coef[k][jy + a] for a in range(4))   # (nb, mx + 2)
            out[..., k] = sum(wx[None, :, b] * ty[:, ix + b] for b in range(4))
        return out

    rng = np.random.default_rng(0)
    rows = np.sort(rng.choice(yl.size, size=min(yl.size, 20), replace=False))
    err = np.abs(interpolated(xl, yl[rows]) - exact(xl, yl[rows])).max()
    return interpolated if err <= tol else exact
