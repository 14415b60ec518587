"""Reading a raster (internal to :mod:`sqp_tan.world.raster`): the optional packages it
needs, its memory budget, and the resampling of a grid in another CRS onto a regular grid
of the local frame (:func:`_resample`, with the transform of its nodes,
:func:`_node_transform`)."""

from __future__ import annotations

import math
from collections.abc import Callable
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np

from .._validation import check_memory
from ..errors import TerrainFileError

if TYPE_CHECKING:
    from .._typing import PathLike
    from .geo import LocalFrame

# rows of the local grid resampled at once (bounds the scratch memory)
_ROW_BLOCK = 256
#: memory per grid node while a raster is read and modelled (heights, mask, filled
#: copy, spline coefficients), bytes: the up-front estimate of a read
_BYTES_PER_NODE = 64
_SMALLER_REGION = ("fly a smaller region: give both --start and --target (start and "
                   "target_xy), so that only what the flight can reach is read, or cut the "
                   "map first (gdal_translate -srcwin / -projwin)")
# spacing (m) of the lattice of nodes transformed exactly by pyproj when resampling
_LATTICE_M = 1000.0


def _require(path: PathLike) -> tuple[ModuleType, ModuleType]:
    try:
        import pyproj
        import rasterio
    except ImportError:
        raise TerrainFileError(
            f"reading the geo-referenced raster {str(path)!r} needs the optional rasterio "
            "and pyproj packages: pip install sqp_tan[geo]") from None
    return rasterio, pyproj



def _resample(X: np.ndarray, Y: np.ndarray, z: np.ndarray, scrs: Any,
              frame: LocalFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heights on a regular local-frame grid inside the footprint of the source grid."""
    from .dem import GridTerrain

    _, pyproj = _require("(resampling)")
    fwd = pyproj.Transformer.from_crs(scrs, frame.crs(), always_xy=True)
    back = pyproj.Transformer.from_crs(frame.crs(), scrs, always_xy=True)
    # footprint edges (pixel centres) in the local frame: largest inscribed north-up box
    wx, wy = fwd.transform(np.full(Y.size, X[0]), Y)
    ex_, ey_ = fwd.transform(np.full(Y.size, X[-1]), Y)
    sx, sy = fwd.transform(X, np.full(X.size, Y[0]))
    nx_, ny_ = fwd.transform(X, np.full(X.size, Y[-1]))
    xmin, xmax = float(np.max(wx)), float(np.min(ex_))
    ymin, ymax = float(np.max(sy)), float(np.min(ny_))
    # native pixel size (m) at the centre
    xc, yc = X[X.size // 2], Y[Y.size // 2]
    px, py = fwd.transform(np.array([xc, xc + (X[1] - X[0]), xc]),
                           np.array([yc, yc, yc + (Y[1] - Y[0])]))
    dx = math.hypot(px[1] - px[0], py[1] - py[0])
    dy = math.hypot(px[2] - px[0], py[2] - py[0])
    nx = int(math.floor((xmax - xmin) / dx + 1e-9)) + 1
    ny = int(math.floor((ymax - ymin) / dy + 1e-9)) + 1
    check_memory(_BYTES_PER_NODE * float(nx) * ny,
                 f"resampling onto a local grid of {nx} x {ny} nodes", _SMALLER_REGION)
    if nx < 4 or ny < 4:
        raise TerrainFileError("the raster area read is too small for a terrain (< 4 x 4 nodes)")
    xl = xmin + 0.5 * (xmax - xmin - (nx - 1) * dx) + dx * np.arange(nx)
    yl = ymin + 0.5 * (ymax - ymin - (ny - 1) * dy) + dy * np.arange(ny)
    # clamp: rounding at the footprint edge; evaluated once, so no per-cell table
    src_ter = GridTerrain(X, Y, z, cell_table=False)
    to_source = _node_transform(back, xl, yl, tol=1e-4 * min(abs(X[1] - X[0]),
                                                               abs(Y[1] - Y[0])))
    zl = np.empty((ny, nx))
    for lo in range(0, ny, _ROW_BLOCK):
        hi = min(ny, lo + _ROW_BLOCK)
        zl[lo:hi] = src_ter.height(to_source(xl, yl[lo:hi]))
    return xl, yl, zl


def _node_transform(back: Any, xl: np.ndarray, yl: np.ndarray, tol: float
                    ) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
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
        sx, sy = back.transform(XX, YY)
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
