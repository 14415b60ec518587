"""Gridded digital elevation models with a C2 bicubic B-spline interpolant.

:class:`GridTerrain` turns heights ``z`` on a regular grid ``x`` (nx,), ``y``
(ny,) into a :class:`~sqp_tan.terrain.Terrain` whose height, gradient and
Hessian exist everywhere on the map rectangle and are continuous (the
interpolant is a tensor-product cubic B-spline, twice continuously
differentiable). The Fisher-information derivatives need the Hessian, which
is why a bilinear or plain bicubic (C1) patchwork is not enough.

>>> import numpy as np
>>> x = np.linspace(0.0, 900.0, 10)
>>> y = np.linspace(0.0, 500.0, 6)
>>> X, Y = np.meshgrid(x, y)
>>> ter = GridTerrain(x, y, 100.0 + 0.02 * X - 0.01 * Y)   # a plane ...
>>> h, g, H = ter.evaluate([[123.4, 321.0], [0.0, 500.0]], order=2)
>>> np.round(h, 6).tolist(), np.round(g, 12).tolist()      # ... is reproduced exactly
([99.258, 95.0], [[0.02, -0.01], [0.02, -0.01]])
>>> float(abs(H).max()) < 1e-12
True
>>> ter.inside([[-1.0, 0.0], [450.0, 250.0]]).tolist()
[False, True]

**Interpolant.** The B-spline coefficients are computed once, at
construction, by solving the interpolation conditions ``s(x_i, y_j) = z_ji``
along each axis (a banded solve per axis, all grid lines at once,
:func:`sqp_tan.world.bspline.prefilter`) with **not-a-knot** end conditions:
the third derivative is continuous across the second and the second-to-last
node, so the first and the last two cells of every grid line share one
cubic. Unlike mirror/reflect or natural end conditions this reproduces every
cubic polynomial in each coordinate exactly (planes, quadratics, bilinear and
bicubic surfaces), up to the edges of the map. It is the same interpolant as
``scipy.interpolate.RectBivariateSpline(y, x, z, kx=3, ky=3, s=0)`` (FITPACK
places its interior knots the not-a-knot way), evaluated about ten times
faster.

Evaluation is hand-vectorised: the cell index of every point, one gather of
the 16 coefficients of the cell's bicubic polynomial in the local offsets
(metres) from a per-cell table computed at construction, and Horner's rule for
the value and the derivatives. For grids whose table would exceed 256 MB the
16 B-spline coefficients of the 4x4 neighbourhood are gathered from the flat
coefficient array instead and converted by a 16x16 matrix product. No step
uses a multi-threaded BLAS call (which is slow for such small products on a
busy machine).
"""

from __future__ import annotations

import copy
import threading
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array
from ..errors import OffMapError, ParameterError, ShapeError, TerrainError
from .bspline import BSPLINE_POWER, prefilter
from .terrain import Terrain

if TYPE_CHECKING:
    from .geo import GeoReference

#: ``(h, g, H)`` of an evaluation (``g``, ``H`` are None below the order asked)
_Eval = tuple[np.ndarray, Any, Any]

__all__ = ["GridTerrain", "OFF_MAP_POLICIES"]

#: Accepted values of the ``off_map`` option of :class:`GridTerrain`.
OFF_MAP_POLICIES = ("clamp", "raise", "nan")

# The per-cell coefficient table (16 floats per cell) is used while it stays
# below this size; larger grids gather from the flat coefficient array instead
# (10-20 % slower, 16 times less memory).
_CELL_TABLE_MAX_BYTES = 256 * 2**20

# Points are evaluated in blocks of at most this many (bounds the scratch memory,
# about 400 bytes per point and thread, kept between calls).
_BLOCK = 2**14

# Points per 16x16 matrix product in the memory-lean path (16 * 16 * 1024 is
# OpenBLAS's single-thread threshold for gemm).
_MATMUL_CHUNK = 1024

# Relative tolerance on the grid steps: coordinates written by linspace or read
# from text files deviate from a perfect progression by rounding only.
_SPACING_RTOL = 1e-6


def _check_axis(name: str, values: ArrayLike) -> tuple[np.ndarray, float]:
    """Validate a grid axis: 1-D, finite, >= 4 nodes, increasing, regular."""
    arr = as_array(name, values, (None,))
    if arr.size < 4:
        raise TerrainError(
            f"{name} must have at least 4 nodes; got {arr.size} (a cubic spline needs 4)")
    step = np.diff(arr)
    if np.any(step <= 0):
        k = int(np.argmax(step <= 0))
        raise TerrainError(
            f"{name} must be strictly increasing; {name}[{k}] = {arr[k]:.6g} is followed "
            f"by {name}[{k + 1}] = {arr[k + 1]:.6g} (flip the axis and the matching axis of z)")
    h = (arr[-1] - arr[0]) / (arr.size - 1)
    dev = np.abs(step - h).max()
    if dev > _SPACING_RTOL * h:
        raise TerrainError(
            f"{name} must be regularly spaced; its steps range from {step.min():.6g} to "
            f"{step.max():.6g} (mean {h:.6g}); resample the map onto a regular grid")
    return arr, float(h)


class GridTerrain(Terrain):
    """Terrain from heights on a regular grid, with a C2 bicubic spline interpolant.

    The interpolant passes through every node, is twice continuously
    differentiable, and reproduces any surface that is a cubic polynomial in each
    coordinate (in particular planes and quadratics) exactly, up to the edges of
    the map (not-a-knot end conditions; see the module docstring).

    Parameters
    ----------
    x : array_like (nx,)
        Easting of the grid columns (m), strictly increasing, regularly spaced,
        ``nx >= 4``.
    y : array_like (ny,)
        Northing of the grid rows (m), strictly increasing, regularly spaced,
        ``ny >= 4``.
    z : array_like (ny, nx)
        Heights (m); ``z[j, i]`` is the height at ``(x[i], y[j])``. Must be
        finite: NaN or infinite cells (holes) are refused with their count and
        the position of the first.
    off_map : {"clamp", "raise", "nan"}
        What to do with points outside the map (see Notes).
    source : str, optional
        Where the data came from (file path or map name); shown in ``repr`` and
        recorded in scenario summaries. Default ``"grid"``.
    cell_table : bool, optional
        Build the per-cell table of polynomial coefficients (128 bytes per cell,
        10-20 % faster evaluation). Default: when it stays below 256 MB. A
        terrain evaluated only once (e.g. for resampling) is built faster
        without it.

    Attributes
    ----------
    x, y, z : ndarray
        Copies of the grid (read-only).
    spacing : (float, float)
        Grid steps ``(dx, dy)`` (m).
    extent : (float, float, float, float)
        ``(x[0], x[-1], y[0], y[-1])``.
    off_map : str
        The off-map policy.
    source : str
        Origin of the data.
    georef : GeoReference or None
        For rasters read with :func:`sqp_tan.raster.load_raster`: the CRS, the local
        frame and the window read (:class:`sqp_tan.geo.GeoReference`); ``None``
        otherwise.

    Raises
    ------
    TerrainError
        Axes that are too short, not increasing or not regularly spaced; holes
        in ``z``.
    ShapeError
        ``z`` whose shape is not ``(ny, nx)``.
    ParameterError
        Unknown ``off_map``.

    Notes
    -----
    **Off-map policy.** Points outside the map rectangle ``extent = (x[0],
    x[-1], y[0], y[-1])`` (the boundary counts as inside) are handled according
    to ``off_map``:

    ``"clamp"`` (default)
        The coordinates are clipped to the rectangle, i.e. the height is that of
        the nearest point of the map, extended as a constant along each clipped
        axis. Gradient and Hessian components along a clipped axis are 0 (the
        exact derivatives of the clamped function); the other components are
        those at the clipped point.
    ``"raise"``
        :class:`~sqp_tan.errors.OffMapError` naming how many points are off the
        map and the first of them.
    ``"nan"``
        Height, gradient and Hessian are NaN at off-map points.

    A point with a NaN coordinate gives NaN results under every policy.
    """

    georef: GeoReference | None = None
    extent: tuple[float, float, float, float]

    def __init__(self, x: ArrayLike, y: ArrayLike, z: ArrayLike, *, off_map: str = "clamp",
                 source: str | None = None,
                 cell_table: bool | None = None) -> None:
        if off_map not in OFF_MAP_POLICIES:
            raise ParameterError(
                f"off_map must be one of {', '.join(map(repr, OFF_MAP_POLICIES))}; "
                f"got {off_map!r}")
        self.off_map = off_map
        x, hx = _check_axis("x", x)
        y, hy = _check_axis("y", y)
        try:
            z = np.array(z, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ShapeError(f"z must be a numeric array; got {type(z).__name__}") from exc
        if z.shape != (y.size, x.size):
            hint = " (z looks transposed: use z.T)" if z.shape == (x.size, y.size) else ""
            raise ShapeError(
                f"z must have shape (ny, nx) = ({y.size}, {x.size}), one row per y; "
                f"got {z.shape}{hint}")
        holes = ~np.isfinite(z)
        if holes.any():
            j, i = np.argwhere(holes)[0]
            raise TerrainError(
                f"z has {int(holes.sum())} missing (NaN or infinite) cell(s) out of {z.size}; "
                f"the first is at row {j}, column {i} (x = {x[i]:.6g}, y = {y[j]:.6g}); "
                "fill the holes (e.g. by interpolation) before building the terrain")
        for arr in (x, y, z):
            arr.flags.writeable = False
        self.x, self.y, self.z = x, y, z
        self.spacing = (hx, hy)
        self.extent = (float(x[0]), float(x[-1]), float(y[0]), float(y[-1]))
        self.source = "grid" if source is None else str(source)
        self._nx, self._ny = x.size, y.size
        self._inv_h = (1.0 / hx, 1.0 / hy)

        coef = prefilter(z)                      # (ny + 2, nx + 2)
        self._coef = coef
        ncx = coef.shape[1]
        # flat offsets of the 4x4 neighbourhood, row-major (y index a, x index b)
        self._offsets = (np.arange(4)[:, None] * ncx + np.arange(4)[None, :]).ravel()
        # 16x16 map from the 4x4 B-spline coefficients of a cell to the power-basis
        # coefficients of its polynomial in the local offsets (dx, dy) in metres:
        # row 4p + q is the coefficient of dy**p dx**q.
        py = BSPLINE_POWER / (hy ** np.arange(4))[:, None]
        px = BSPLINE_POWER / (hx ** np.arange(4))[:, None]
        self._to_power = np.kron(py, px)
        ncells = (self._ny - 1) * (self._nx - 1)
        if cell_table is None:
            cell_table = ncells * 16 * 8 <= _CELL_TABLE_MAX_BYTES
        if cell_table:
            # per-cell table of the 16 power-basis coefficients of every cell
            win = np.lib.stride_tricks.sliding_window_view(coef, (4, 4))
            self._table = win.reshape(ncells, 16) @ self._to_power.T
        else:
            self._table = None

    # ------------------------------------------------------------------ API
    def inside(self, xy: ArrayLike) -> np.ndarray:
        """Whether points lie on the map rectangle (boundary included).

        Parameters
        ----------
        xy : array_like (..., 2)
            Horizontal positions (m).

        Returns
        -------
        ndarray of bool (...)
            True where ``x[0] <= x1 <= x[-1]`` and ``y[0] <= x2 <= y[-1]``;
            False off the map and for NaN coordinates.
        """
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim == 0 or xy.shape[-1] != 2:
            raise ShapeError(f"xy must have shape (..., 2); got {np.shape(xy)}")
        x0, x1, y0, y1 = self.extent
        px, py = xy[..., 0], xy[..., 1]
        return (px >= x0) & (px <= x1) & (py >= y0) & (py <= y1)

    def bspline_form(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The interpolant as a tensor-product cubic B-spline: knots and coefficients.

        The height is ``sum_{j,i} c[j, i] N_i(x) M_j(y)`` with ``N_i``, ``M_j`` the
        cubic B-splines of the uniform knot vectors returned (the grid nodes
        extended by three steps on each side), which is the form a B-spline
        library evaluates (e.g. ``casadi.bspline``, ``scipy.interpolate.BSpline``).

        Returns
        -------
        knots_x : ndarray (nx + 6,)
        knots_y : ndarray (ny + 6,)
        coef : ndarray (ny + 2, nx + 2)
            Read-only; ``coef[j, i]`` multiplies ``N_i(x) M_j(y)``.
        """
        hx, hy = self.spacing
        kx = self.x[0] + hx * np.arange(-3, self._nx + 3)
        ky = self.y[0] + hy * np.arange(-3, self._ny + 3)
        coef = self._coef.view()
        coef.flags.writeable = False
        return kx, ky, coef

    def with_off_map(self, off_map: str) -> GridTerrain:
        """The same terrain with another off-map policy (shares the grid, no refit).

        Parameters
        ----------
        off_map : {"clamp", "raise", "nan"}
            The new policy.

        Returns
        -------
        GridTerrain
            A new object; ``self`` is unchanged.
        """
        if off_map not in OFF_MAP_POLICIES:
            raise ParameterError(
                f"off_map must be one of {', '.join(map(repr, OFF_MAP_POLICIES))}; "
                f"got {off_map!r}")
        new = copy.copy(self)
        new.off_map = off_map
        return new

    def __repr__(self) -> str:
        x0, x1, y0, y1 = self.extent
        return (f"GridTerrain(source={self.source!r}, shape={self.z.shape}, "
                f"extent=({x0:.6g}, {x1:.6g}, {y0:.6g}, {y1:.6g}), off_map={self.off_map!r})")

    # ----------------------------------------------------------- evaluation
    def _evaluate(self, x: np.ndarray, y: np.ndarray, order: int) -> _Eval:
        n = x.size
        if n == 0:
            e = np.empty(0)
            return e, np.empty((0, 2)), np.empty((0, 2, 2))
        x0, x1, y0, y1 = self.extent
        # fast path: every point on the map (NaN makes these comparisons False)
        if x.min() >= x0 and x.max() <= x1 and y.min() >= y0 and y.max() <= y1:
            return self._eval_inside(x, y, order)
        nan_pt = np.isnan(x) | np.isnan(y)
        in_x = (x >= x0) & (x <= x1)
        in_y = (y >= y0) & (y <= y1)
        off = ~(in_x & in_y) & ~nan_pt
        if self.off_map == "raise" and off.any():
            k = int(np.argmax(off))
            raise OffMapError(
                f"{int(off.sum())} of {n} point(s) lie off the map "
                f"x in [{x0:.6g}, {x1:.6g}], y in [{y0:.6g}, {y1:.6g}]; the first is point "
                f"{k} at ({x[k]:.6g}, {y[k]:.6g}). Use off_map='clamp' or 'nan' to allow it")
        xc = np.clip(np.where(nan_pt, x0, x), x0, x1)
        yc = np.clip(np.where(nan_pt, y0, y), y0, y1)
        h, g, H = self._eval_inside(xc, yc, order)
        if self.off_map == "nan":
            bad = off | nan_pt
            h[bad] = np.nan
            if order >= 1:
                g[bad] = np.nan
            if order >= 2:
                H[bad] = np.nan
            return h, g, H
        # clamp: derivatives along a clipped axis vanish
        h[nan_pt] = np.nan
        cx, cy = ~in_x, ~in_y
        if order >= 1:
            g[cx, 0] = 0.0
            g[cy, 1] = 0.0
            g[nan_pt] = np.nan
        if order >= 2:
            H[cx, 0, :] = 0.0
            H[cx, :, 0] = 0.0
            H[cy, 1, :] = 0.0
            H[cy, :, 1] = 0.0
            H[nan_pt] = np.nan
        return h, g, H

    def _third(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Third derivatives ``(n, 2, 2, 2)`` of the cell polynomials (piecewise
        constant to linear; discontinuous across cell edges, as for any cubic spline).

        The off-map policy applies as in :meth:`evaluate`: ``"raise"`` raises,
        ``"nan"`` gives NaN, ``"clamp"`` gives 0 for components along a clipped axis.
        """
        n = x.size
        if n == 0:
            return np.empty((0, 2, 2, 2))
        self._evaluate(x, y, 0)                      # the off-map policy's checks
        x0, x1, y0, y1 = self.extent
        nan_pt = np.isnan(x) | np.isnan(y)
        in_x = (x >= x0) & (x <= x1)
        in_y = (y >= y0) & (y <= y1)
        xc = np.clip(np.where(nan_pt, x0, x), x0, x1)
        yc = np.clip(np.where(nan_pt, y0, y), y0, y1)
        hx, hy = self.spacing
        i = np.minimum(((xc - x0) / hx).astype(np.intp), self._nx - 2)
        j = np.minimum(((yc - y0) / hy).astype(np.intp), self._ny - 2)
        t = xc - x0 - i * hx                          # local x offset (m)
        sy = yc - y0 - j * hy                         # local y offset (m)
        if self._table is not None:
            A = self._table[j * (self._nx - 1) + i]                 # (n, 16)
        else:
            base = j * self._coef.shape[1] + i
            G = self._coef.ravel()[self._offsets[:, None] + base]  # (16, n)
            A = (self._to_power @ G).T
        A = A.reshape(n, 4, 4)                        # A[:, p, q] multiplies s**p t**q
        sp = np.stack([np.ones(n), sy, sy**2, sy**3], axis=1)     # s**p
        tq = np.stack([np.ones(n), t, t**2, t**3], axis=1)         # t**q
        d1s = np.stack([np.zeros(n), np.ones(n), 2 * sy, 3 * sy**2], axis=1)
        d2s = np.stack([np.zeros(n), np.zeros(n), 2 * np.ones(n), 6 * sy], axis=1)
        d1t = np.stack([np.zeros(n), np.ones(n), 2 * t, 3 * t**2], axis=1)
        d2t = np.stack([np.zeros(n), np.zeros(n), 2 * np.ones(n), 6 * t], axis=1)
        d3 = np.zeros((n, 4))
        d3[:, 3] = 6.0

        def part(ps: np.ndarray, qt: np.ndarray) -> np.ndarray:
            return np.einsum("np,npq,nq->n", ps, A, qt)

        T = np.empty((n, 2, 2, 2))
        T[:, 0, 0, 0] = part(sp, d3)
        T[:, 1, 1, 1] = part(d3, tq)
        T[:, 0, 0, 1] = T[:, 0, 1, 0] = T[:, 1, 0, 0] = part(d1s, d2t)
        T[:, 0, 1, 1] = T[:, 1, 0, 1] = T[:, 1, 1, 0] = part(d2s, d1t)
        if self.off_map == "nan":
            T[~(in_x & in_y) | nan_pt] = np.nan
            return T
        for axis, clipped in ((0, ~in_x), (1, ~in_y)):
            T[clipped, axis, :, :] = 0.0
            T[clipped, :, axis, :] = 0.0
            T[clipped, :, :, axis] = 0.0
        T[nan_pt] = np.nan
        return T

    def _eval_inside(self, x: np.ndarray, y: np.ndarray, order: int) -> _Eval:
        """Evaluate at points known to lie on the map (flat float64 arrays)."""
        n = x.size
        h = np.empty(n)
        g = np.empty((n, 2)) if order >= 1 else None
        H = np.empty((n, 2, 2)) if order >= 2 else None
        ws = self._workspace(min(n, _BLOCK))
        for lo in range(0, n, _BLOCK):
            hi = min(n, lo + _BLOCK)
            self._eval_block(x[lo:hi], y[lo:hi], order, ws, h[lo:hi],
                             None if g is None else g[lo:hi],
                             None if H is None else H[lo:hi])
        return h, g, H

    def _workspace(self, m: int) -> _Workspace:
        """Scratch arrays for ``m`` points, kept per thread and reused across calls.

        Fresh multi-megabyte temporaries on every call would cost more in page
        faults than the arithmetic (glibc returns large blocks to the system).
        """
        local = self.__dict__.get("_local")
        if local is None:
            local = self._local = threading.local()
        ws = getattr(local, "ws", None)
        if ws is None or ws.capacity < m:
            ws = local.ws = _Workspace(m)
        return ws

    def __getstate__(self) -> dict[str, object]:
        state = self.__dict__.copy()
        state.pop("_local", None)    # thread-local scratch space is not picklable
        return state

    def _eval_block(self, x: np.ndarray, y: np.ndarray, order: int, ws: _Workspace,
                    h: np.ndarray, g: Any, H: Any) -> None:
        """Evaluate one block of at most ``_BLOCK`` on-map points into h, g, H."""
        n = x.size
        nx, ny = self._nx, self._ny
        x0, y0 = self.extent[0], self.extent[2]
        ihx, ihy = self._inv_h
        hx, hy = self.spacing
        t, s, tmp = ws.vec(0, n), ws.vec(1, n), ws.vec(2, n)
        i, j = ws.ivec(0, n), ws.ivec(1, n)
        # cell index (the last node belongs to the last cell) and local offsets (m)
        np.subtract(x, x0, out=t)
        np.multiply(t, ihx, out=tmp)
        np.copyto(i, tmp, casting="unsafe")          # truncation == floor (tmp >= 0)
        np.minimum(i, nx - 2, out=i)
        np.subtract(y, y0, out=s)
        np.multiply(s, ihy, out=tmp)
        np.copyto(j, tmp, casting="unsafe")
        np.minimum(j, ny - 2, out=j)
        np.multiply(i, hx, out=tmp)
        t -= tmp
        np.multiply(j, hy, out=tmp)
        s -= tmp
        # gather the 4x4 B-spline coefficients of each cell and convert them to
        # the power basis of the cell polynomial: A[4p + q] multiplies s**p t**q
        A = ws.mat16(n)
        if self._table is not None:
            G = ws.gather(n)
            cell = ws.ivec(2, n)
            np.multiply(j, nx - 1, out=cell)
            cell += i
            self._table.take(cell, axis=0, out=G, mode="clip")   # (n, 16)
            np.copyto(A, G.T)          # transpose: the long axis goes last
        else:
            G = ws.gather(n).reshape(16, n)
            base = ws.ivec(2, n)
            np.multiply(j, self._coef.shape[1], out=base)
            base += i
            idx = ws.index16(n)
            np.add(self._offsets[:, None], base, out=idx)
            self._coef.take(idx, out=G, mode="clip")             # (16, n)
            # in chunks of <= 1024 points: OpenBLAS then stays on one thread (a
            # threaded product this small is ~10x slower on a busy machine)
            for lo in range(0, n, _MATMUL_CHUNK):
                hi = min(n, lo + _MATMUL_CHUNK)
                np.matmul(self._to_power, G[:, lo:hi], out=A[:, lo:hi])
        A = A.reshape(4, 4, n)
        a0, a1, a2, a3 = A[:, 0], A[:, 1], A[:, 2], A[:, 3]
        P, Pt, W = ws.mat4(0, n), ws.mat4(1, n), ws.mat4(2, n)
        # Horner in t for the four powers of s at once: P[p] = sum_q A[p, q] t**q
        np.multiply(a3, t, out=P)
        P += a2
        P *= t
        P += a1
        P *= t
        P += a0
        _horner(P, s, h)
        if order == 0:
            return
        # dP/dt = (3 a3 t + 2 a2) t + a1
        t3 = ws.vec(3, n)
        np.multiply(t, 3.0, out=t3)
        np.multiply(a3, t3, out=Pt)
        np.multiply(a2, 2.0, out=W)
        Pt += W
        Pt *= t
        Pt += a1
        _horner(Pt, s, tmp)
        g[:, 0] = tmp
        _horner_ds(P, s, tmp)
        g[:, 1] = tmp
        if order == 1:
            return
        _horner_ds(Pt, s, tmp)                       # d2h/dx dy
        H[:, 0, 1] = tmp
        H[:, 1, 0] = tmp
        # d2P/dt2 = 6 a3 t + 2 a2  (W holds 2 a2; Pt is free now)
        t3 *= 2.0                                    # now 6 t
        np.multiply(a3, t3, out=Pt)
        W += Pt
        _horner(W, s, tmp)
        H[:, 0, 0] = tmp
        np.multiply(s, 3.0, out=tmp)                 # d2h/dy2 = 6 P3 s + 2 P2
        tmp *= P[3]
        tmp += P[2]
        tmp *= 2.0
        H[:, 1, 1] = tmp


def _horner(P: np.ndarray, s: np.ndarray, out: np.ndarray) -> None:
    """``out = P[0] + P[1] s + P[2] s**2 + P[3] s**3`` for ``P`` (4, n)."""
    np.multiply(P[3], s, out=out)
    out += P[2]
    out *= s
    out += P[1]
    out *= s
    out += P[0]


def _horner_ds(P: np.ndarray, s: np.ndarray, out: np.ndarray) -> None:
    """``out = d/ds (P[0] + P[1] s + P[2] s**2 + P[3] s**3)`` for ``P`` (4, n)."""
    np.multiply(P[3], s, out=out)
    out *= 1.5
    out += P[2]
    out *= s
    out *= 2.0
    out += P[1]


class _Workspace:
    """Preallocated scratch arrays for up to ``capacity`` points (one thread)."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._vec = np.empty((4, capacity))
        self._ivec = np.empty((3, capacity), dtype=np.intp)
        self._gather = np.empty(16 * capacity)
        self._mat16 = np.empty(16 * capacity)
        self._mat4 = np.empty((3, 4 * capacity))
        self._index16: np.ndarray | None = None

    def vec(self, k: int, n: int) -> np.ndarray:
        return self._vec[k, :n]

    def ivec(self, k: int, n: int) -> np.ndarray:
        return self._ivec[k, :n]

    def gather(self, n: int) -> np.ndarray:
        return self._gather[:16 * n].reshape(n, 16)

    def mat16(self, n: int) -> np.ndarray:
        return self._mat16[:16 * n].reshape(16, n)

    def mat4(self, k: int, n: int) -> np.ndarray:
        return self._mat4[k, :4 * n].reshape(4, n)

    def index16(self, n: int) -> np.ndarray:
        if self._index16 is None:
            self._index16 = np.empty(16 * self.capacity, dtype=np.intp)
        return self._index16[:16 * n].reshape(16, n)
