"""Not-a-knot cubic B-spline coefficients on a regular grid.

The interpolation machinery behind :class:`~sqp_tan.world.dem.GridTerrain`:
:func:`prefilter` solves the interpolation conditions ``s(x_i, y_j) = z_ji``
for the coefficients of a tensor-product uniform cubic B-spline with knots at
the nodes (a banded solve per axis, all grid lines at once, with not-a-knot end
conditions), and :data:`BSPLINE_POWER` converts four neighbouring coefficients
into the power-basis polynomial of a cell. :mod:`sqp_tan.world.raster` uses both
to interpolate a coordinate transform between exactly transformed nodes.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_banded

__all__ = ["BSPLINE_POWER", "prefilter"]

#: Uniform cubic B-spline on a cell, t in [0, 1]: the weight of coefficient
#: c_{i-1+b} is sum_q BSPLINE_POWER[q, b] t**q (rows: powers 1, t, t^2, t^3).
BSPLINE_POWER = np.array([[1.0, 4.0, 1.0, 0.0],
                          [-3.0, 0.0, 3.0, 0.0],
                          [3.0, -6.0, 3.0, 0.0],
                          [-1.0, 3.0, -3.0, 1.0]]) / 6.0


def _not_a_knot_matrix(n: int) -> tuple[np.ndarray, tuple[int, int]]:
    """Banded form of the not-a-knot cubic B-spline interpolation system.

    Unknowns are the ``n + 2`` coefficients ``c_{-1} .. c_n`` of a uniform cubic
    B-spline with knots at the nodes. Row 0 and row ``n + 1`` say that the
    fourth difference of the coefficients vanishes at each end (third
    derivative continuous across node 1 and node ``n - 2``); rows ``1..n`` are
    the interpolation conditions ``(c_{i-1} + 4 c_i + c_{i+1}) / 6 = f_i``.
    """
    m = n + 2
    u = 4                                   # ab[u + r - c, c] = A[r, c]
    ab = np.zeros((2 * u + 1, m))
    r = np.arange(1, n + 1)                 # interpolation rows
    ab[u + 1, r - 1] = 1.0 / 6.0
    ab[u, r] = 4.0 / 6.0
    ab[u - 1, r + 1] = 1.0 / 6.0
    fourth = np.array([1.0, -4.0, 6.0, -4.0, 1.0])
    c = np.arange(5)
    ab[u - c, c] = fourth                   # row 0, columns 0..4
    c = np.arange(m - 5, m)
    ab[u + m - 1 - c, c] = fourth           # row m - 1, columns m - 5 .. m - 1
    lu = (u, u)
    return ab, lu


# Right-hand sides per banded solve: LAPACK's banded solve with thousands of
# right-hand sides at once is up to 40x slower than the same work in blocks
# (measured on a 2500 x 2500 grid: 32 s at once, 0.8 s in blocks of 512); each
# column is solved independently, so the result does not depend on the block.
_RHS_BLOCK = 512


def _solve_columns(lu: tuple[int, int], ab: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    out = np.empty_like(rhs)
    for lo in range(0, rhs.shape[1], _RHS_BLOCK):
        out[:, lo:lo + _RHS_BLOCK] = solve_banded(lu, ab, rhs[:, lo:lo + _RHS_BLOCK],
                                                  check_finite=False)
    return out


def prefilter(z: np.ndarray) -> np.ndarray:
    """B-spline coefficients ``(ny + 2, nx + 2)`` interpolating ``z`` (ny, nx).

    The coefficients of the uniform cubic B-spline with knots at the nodes that
    passes through every ``z[j, i]``, with not-a-knot end conditions along each
    axis (a banded solve per axis, all grid lines at once).

    Parameters
    ----------
    z : ndarray (ny, nx)
        Values on a regular grid, ``ny, nx >= 4``.

    Returns
    -------
    ndarray (ny + 2, nx + 2)
        C-contiguous coefficients ``c_{-1} .. c_n`` along each axis.

    Examples
    --------
    >>> import numpy as np
    >>> c = prefilter(np.full((4, 5), 2.0))
    >>> c.shape, bool(np.allclose(c, 2.0))
    ((6, 7), True)
    """
    ny, nx = z.shape
    ab, lu = _not_a_knot_matrix(ny)
    rhs = np.zeros((ny + 2, nx))
    rhs[1:-1] = z
    cy = _solve_columns(lu, ab, rhs)                            # (ny + 2, nx)
    ab, lu = _not_a_knot_matrix(nx)
    rhs = np.zeros((nx + 2, ny + 2))
    rhs[1:-1] = cy.T
    return np.ascontiguousarray(_solve_columns(lu, ab, rhs).T)
