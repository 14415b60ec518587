"""The information map: where one altimeter reading tells most about position.

For the measurement ``z = x3 - h(p) + eta``, ``eta ~ N(0, R)``, the Fisher
information of one reading about the horizontal position ``p`` is
``grad h(p) grad h(p)^T / R``. A vehicle whose position is known only to within
the prior's spread sees it averaged over that spread: the map shows, per cell,

    ``J(c) = E[grad h(p) grad h(p)^T] / R``,  ``p ~ N(c, scale^2 I)``,

computed by evaluating the gradient on a regular grid and smoothing each
component with a Gaussian kernel of standard deviation ``scale`` (metres;
truncated at 4 standard deviations, the map edge extended by its edge values).
Its trace (total information, 1/m^2) and its smallest eigenvalue (information
in the worst direction: 0 on a plane, where only the slope direction is
observed) are the two pictures a researcher wants before choosing a scenario.

>>> import numpy as np
>>> from sqp_tan.terrain import PlanarTerrain
>>> im = information_map(PlanarTerrain(slope=(0.3, 0.4)), R=25.0, scale=300.0,
...                      extent=(0.0, 5000.0, 0.0, 4000.0), resolution=60)
>>> round(float(im.trace.mean()), 12), round(float(np.abs(im.min_eig).max()), 12)
(0.01, 0.0)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, check_memory, compact_repr, limited, positive, positive_int
from ..errors import ParameterError

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from .._typing import PathLike
    from .terrain import Terrain

__all__ = ["InformationMap", "information_map", "plot_information_map", "QUANTITIES"]

#: Quantities :func:`plot_information_map` can show.
QUANTITIES = ("trace", "min-eig")


@dataclass(frozen=True, eq=False)
class InformationMap:
    """Per-cell expected Fisher information of one altimeter reading.

    Parameters
    ----------
    x, y : ndarray (nx,), (ny,)
        Grid axes (m).
    J : ndarray (ny, nx, 2, 2)
        ``E[grad h grad h^T] / R`` (1/m^2).
    trace, min_eig : ndarray (ny, nx)
        Its trace and smallest eigenvalue.
    R : float
        Altimeter noise variance (m^2).
    scale : float
        Standard deviation (m) of the Gaussian the gradient products are averaged over.
    """

    x: np.ndarray
    y: np.ndarray
    J: np.ndarray
    trace: np.ndarray
    min_eig: np.ndarray
    R: float
    scale: float

    def __repr__(self) -> str:
        return compact_repr(self)


def information_map(terrain: Terrain, R: float, scale: float, *,
                    extent: tuple[float, float, float, float] | None = None,
                    resolution: int | None = None) -> InformationMap:
    """Expected Fisher information ``E[grad h grad h^T] / R`` smoothed at ``scale``.

    Parameters
    ----------
    terrain : Terrain
        The map.
    R : float
        Altimeter noise variance (m^2).
    scale : float
        Standard deviation (m) of the position uncertainty the information is
        averaged over (e.g. the prior's horizontal standard deviation); 0: none.
    extent : (float, float, float, float), optional
        ``(xmin, xmax, ymin, ymax)`` (m); default the terrain's extent (needed
        for analytic maps, which have none).
    resolution : int, optional
        Grid points along the longer side (square cells); default the
        terrain's own grid (coarsened to at most 600 points a side) for a
        gridded map, 300 otherwise.

    Returns
    -------
    InformationMap

    Raises
    ------
    ParameterError
        No extent for a terrain without one, bad ``R``/``scale``/``resolution``.
    """
    from scipy.ndimage import gaussian_filter

    from .model import WORLD_LIMITS

    if not callable(getattr(terrain, "gradient", None)):
        raise ParameterError(f"terrain must be a Terrain (sqp_tan.load_terrain, "
                             f"DefaultTerrain, ...); got {type(terrain).__name__}")
    R = limited("R", R, WORLD_LIMITS)  # a plausible altimeter: 1e308 would draw nothing
    scale = positive("scale", scale, allow_zero=True)
    if extent is None:
        extent = getattr(terrain, "extent", None)
        if extent is None:
            raise ParameterError(
                "information_map needs extent=(xmin, xmax, ymin, ymax) for a terrain "
                "defined everywhere")
    x0, x1, y0, y1 = as_array("extent", extent, (4,))
    if not (x0 < x1 and y0 < y1):
        raise ParameterError(f"extent must have xmin < xmax and ymin < ymax; got {extent!r}")
    spacing = getattr(terrain, "spacing", None)
    if resolution is None and spacing is not None:
        coarsen = max(1.0, max((x1 - x0) / spacing[0], (y1 - y0) / spacing[1]) / 599.0)
        hx, hy = spacing[0] * coarsen, spacing[1] * coarsen
    else:
        n = 300 if resolution is None else positive_int("resolution", resolution, minimum=2)
        hx = hy = max(x1 - x0, y1 - y0) / (n - 1)
    nx = int(np.floor((x1 - x0) / hx + 1e-9)) + 1
    ny = int(np.floor((y1 - y0) / hy + 1e-9)) + 1
    # every size checked before the work: the grid (about 30 arrays of ny x nx) and the
    # smoothing kernel (truncated at 4 sigma, in cells)
    check_memory(30.0 * 8 * nx * ny, f"an information map of {nx} x {ny} points",
                 "lower resolution")
    if scale > 0:
        radius = 4.0 * scale / min(hx, hy)
        if radius > 4 * max(nx, ny):
            raise ParameterError(
                f"scale {scale:g} m is more than the map is wide ({max(x1 - x0, y1 - y0):.4g}"
                " m): every point would get the same smoothed information; lower scale")
    x = x0 + hx * np.arange(nx)
    y = y0 + hy * np.arange(ny)
    XX, YY = np.meshgrid(x, y)
    g = terrain.gradient(np.stack([XX, YY], axis=-1))          # (ny, nx, 2)
    comps = [g[..., 0] * g[..., 0], g[..., 0] * g[..., 1], g[..., 1] * g[..., 1]]
    if scale > 0:
        sig = (scale / hy, scale / hx)
        comps = [gaussian_filter(c, sigma=sig, mode="nearest", truncate=4.0) for c in comps]
    jxx, jxy, jyy = (c / R for c in comps)
    J = np.empty((ny, nx, 2, 2))
    J[..., 0, 0], J[..., 0, 1], J[..., 1, 0], J[..., 1, 1] = jxx, jxy, jxy, jyy
    tr = jxx + jyy
    disc = np.sqrt(np.maximum(0.25 * (jxx - jyy) ** 2 + jxy**2, 0.0))
    min_eig = 0.5 * tr - disc
    return InformationMap(x=x, y=y, J=J, trace=tr, min_eig=min_eig, R=R, scale=scale)


def plot_information_map(imap: InformationMap, path: PathLike | None = None, *,
                         quantity: str = "trace",
                         start: Sequence[float] | np.ndarray | None = None,
                         target: Sequence[float] | np.ndarray | None = None,
                         paths: Mapping[str, Sequence[ArrayLike]] | None = None, caption: str = "",
                         title: str | None = None) -> Figure:
    """Draw an information map (km axes) with start, target and flown paths on top.

    Parameters
    ----------
    imap : InformationMap
        From :func:`information_map`.
    path : path-like, optional
        Save the figure there (PNG).
    quantity : {"trace", "min-eig"}
        What to show (1/m^2, logarithmic colours).
    start, target : (float, float), optional
        Marked positions (m).
    paths : mapping, optional
        ``policy -> list of (n, 2) arrays`` of flown horizontal paths (m).
    caption : str
        Text under the figure (e.g. the local frame's origin).
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.colors import LogNorm
    from matplotlib.figure import Figure

    from .style import POLICY_COLORS, finish_figure

    if quantity not in QUANTITIES:
        raise ParameterError(f"quantity must be one of {', '.join(QUANTITIES)}; got {quantity!r}")
    val = imap.trace if quantity == "trace" else imap.min_eig
    km = 1e-3
    fig = Figure(figsize=(7.0, 6.0), layout="constrained")
    ax = fig.subplots()
    pos = val[val > 0]
    lo = float(pos.min()) if pos.size else 1e-12
    hi = float(val.max()) if pos.size else 1.0
    lo = max(lo, hi * 1e-6)
    im = ax.imshow(np.clip(val, lo, None), origin="lower", cmap="magma",
                   norm=LogNorm(vmin=lo, vmax=max(hi, lo * 1.0001)),
                   extent=(imap.x[0] * km, imap.x[-1] * km, imap.y[0] * km, imap.y[-1] * km),
                   aspect="equal", interpolation="nearest")
    label = "tr E[grad h grad h^T] / R" if quantity == "trace" else \
        "smallest eigenvalue of E[grad h grad h^T] / R"
    fig.colorbar(im, ax=ax, shrink=0.85, label=f"{label} (1/m$^2$)")
    for i, (name, lines) in enumerate((paths or {}).items()):
        color = POLICY_COLORS.get(name, f"C{(i + 2) % 10}")
        for j, p in enumerate(lines):
            p = np.asarray(p, dtype=float)
            ax.plot(p[:, 0] * km, p[:, 1] * km, "-", color=color, lw=0.9, alpha=0.7,
                    label=f"{name} (flown)" if j == 0 else None)
    if start is not None:
        ax.plot(start[0] * km, start[1] * km, "o", color="k", mfc="white", ms=7, label="start")
    if target is not None:
        ax.plot(target[0] * km, target[1] * km, "*", color="k", mfc="gold", ms=13,
                label="target")
    ax.set_xlim(imap.x[0] * km, imap.x[-1] * km)
    ax.set_ylim(imap.y[0] * km, imap.y[-1] * km)
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=7, framealpha=0.8)
    ax.set_title(title or f"information map: R = {imap.R:g} m$^2$, smoothed at "
                          f"{imap.scale:g} m")
    if caption:
        fig.text(0.01, -0.01, caption, fontsize=7, ha="left", va="top")
    return finish_figure(fig, path)
