"""Figures of closed-loop runs and campaigns (matplotlib, PNG, paper-readable).

Every function takes data (:class:`~sqp_tan.run_record.RunResult` objects or a
summary dict from :func:`~sqp_tan.experiments.summarize`), returns the
:class:`matplotlib.figure.Figure` and saves it when given ``path``. Given
``ax=`` (an Axes, or one Axes per panel), it draws into the caller's own
figure instead, and returns that figure. Figures are
built with the object-oriented API (``matplotlib.figure.Figure``, rendered by
the Agg canvas), so no pyplot state or interactive backend is touched.

* :func:`plot_trajectories`: the terrain (hillshade, km) with the true path,
  the estimated path and particle clouds at a few steps, one panel per policy;
* :func:`plot_rmse`: RMSE of ``x1`` and ``x2`` against time for each policy,
  with the PCRB;
* :func:`plot_scp`: per-step SCP iterations and solve time;
* :func:`plot_nees`: filter consistency (horizontal NEES) against time;
* :func:`save_campaign_figures`: all of the above into a directory.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.colors import LightSource, Normalize
from matplotlib.figure import Figure

from ..errors import ParameterError
from ..world.style import POLICY_COLORS, finish_figure

if TYPE_CHECKING:
    from .._typing import PathLike
    from ..loop.record import RunResult
    from ..world.terrain import Terrain

__all__ = [
    "plot_trajectories",
    "plot_rmse",
    "plot_scp",
    "plot_nees",
    "save_campaign_figures",
    "frame_caption",
    "POLICY_COLORS",
]



def _color(policy: str, i: int) -> str:
    return POLICY_COLORS.get(policy, f"C{(i + 2) % 10}")


def _axes(ax: Any, n: int, figsize: tuple[float, float], what: str,
          **subplots: Any) -> tuple[Any, list[Any]]:
    """``(figure, [n axes])``: a new figure, or the user's ``ax`` (one or ``n`` Axes)."""
    if ax is None:
        fig = Figure(figsize=figsize, layout="constrained")
        axes = fig.subplots(1, n, squeeze=False, **subplots)[0]
        return fig, list(axes)
    axes = list(np.ravel(np.asarray(ax, dtype=object)))
    if len(axes) != n or not all(hasattr(a, "plot") for a in axes):
        raise ParameterError(f"{what} draws {n} panel(s): ax must be "
                             f"{'one Axes' if n == 1 else f'{n} Axes'}; got {ax!r}")
    return axes[0].figure, axes


def _bbox(runs: Sequence[RunResult], terrain: Terrain,
          margin: float = 0.08) -> tuple[float, float, float, float]:
    pts = []
    for r in runs:
        hor = r.layout.horizontal_index
        pts.append(r.x_true[:, hor])
        pts.append(r.x_est[:, hor])
        pts.append(r.target[None, hor])
        if r.snapshot_particles.size:
            pts.append(r.snapshot_particles[..., hor].reshape(-1, 2))
    P = np.concatenate(pts)
    lo, hi = np.percentile(P, 0.5, axis=0), np.percentile(P, 99.5, axis=0)
    true_h = np.concatenate([r.x_true[:, r.layout.horizontal_index] for r in runs])
    lo = np.minimum(lo, np.min(true_h, axis=0))
    hi = np.maximum(hi, np.max(true_h, axis=0))
    span = np.maximum(hi - lo, 1.0)
    side = span.max()
    c = 0.5 * (lo + hi)
    half = 0.5 * np.maximum(span, 0.45 * side) * (1 + 2 * margin)
    x0, x1, y0, y1 = c[0] - half[0], c[0] + half[0], c[1] - half[1], c[1] + half[1]
    ext = getattr(terrain, "extent", None)
    if ext is not None:
        x0, x1 = max(x0, ext[0]), min(x1, ext[1])
        y0, y1 = max(y0, ext[2]), min(y1, ext[3])
    return x0, x1, y0, y1


def plot_trajectories(runs: Mapping[str, RunResult], terrain: Terrain,
                      path: PathLike | None = None, *, resolution: int = 300,
                      title: str | None = None, ax: Any = None) -> Figure:
    """Terrain with true and estimated paths and particle clouds, one panel per policy.

    Parameters
    ----------
    runs : mapping
        ``policy -> RunResult`` (use the same run index for a paired comparison).
    terrain : Terrain
        The map (evaluated on a ``resolution x resolution`` grid).
    path : path-like, optional
        Save the figure there (PNG).
    resolution : int
        Grid points per axis of the hillshade.
    title : str, optional
        Figure title.
    ax : matplotlib.axes.Axes or sequence of Axes, optional
        Draw into these axes (one per policy) instead of a new figure, e.g. to put the
        plot into a panel of one's own figure.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into (the one holding ``ax`` when given).
    """
    names = list(runs)
    if not names:
        raise ValueError("plot_trajectories needs at least one run")
    rs = [runs[p] for p in names]
    x0, x1, y0, y1 = _bbox(rs, terrain)
    xs = np.linspace(x0, x1, resolution)
    ys = np.linspace(y0, y1, resolution)
    XX, YY = np.meshgrid(xs, ys)
    Z = terrain.height(np.stack([XX, YY], axis=-1))
    dx = (x1 - x0) / (resolution - 1)
    ls = LightSource(azdeg=315, altdeg=45)
    zr = float(np.ptp(Z))
    norm = Normalize(vmin=float(Z.min()), vmax=float(Z.max()) + (1.0 if zr == 0 else 0.0))
    from matplotlib import colormaps

    cmap = colormaps["gist_earth"]
    rgb = ls.shade(Z, cmap=cmap, norm=norm, blend_mode="soft", vert_exag=1.0, dx=dx, dy=dx)

    fig, axes = _axes(ax, len(names), (5.2 * len(names) + 0.8, 5.0), "plot_trajectories",
                      sharex=True, sharey=True)
    km = 1e-3
    for a, name, r in zip(axes, names, rs, strict=True):
        ix, iy = r.layout.horizontal            # the horizontal components
        a.imshow(rgb, origin="lower", extent=(x0 * km, x1 * km, y0 * km, y1 * km),
                  aspect="equal", interpolation="bilinear")
        for j, k in enumerate(r.snapshot_steps):
            p = r.snapshot_particles[j]
            a.scatter(p[:, ix] * km, p[:, iy] * km, s=3, c="tab:red", alpha=0.35,
                       linewidths=0, label="particles" if j == 0 else None, rasterized=True)
            a.annotate(f"k={int(k)}", (r.x_true[k, ix] * km, r.x_true[k, iy] * km),
                        textcoords="offset points", xytext=(4, 6), fontsize=7)
        a.plot(r.x_true[:, ix] * km, r.x_true[:, iy] * km, "k.-", lw=1.5, ms=4,
                label="true path")
        a.plot(r.x_est[:, ix] * km, r.x_est[:, iy] * km, "--", color="tab:cyan", lw=1.3,
                label="estimate")
        a.plot(*(r.x_true[0, [ix, iy]] * km), "ko", ms=6, mfc="white", label="start")
        a.plot(*(r.target[[ix, iy]] * km), "k*", ms=12, mfc="gold", label="target")
        a.set_xlim(x0 * km, x1 * km)
        a.set_ylim(y0 * km, y1 * km)
        a.set_title(f"{name} (run {r.run_index})")
        a.set_xlabel("$x_1$ (km)")
    axes[0].set_ylabel("$x_2$ (km)")
    axes[-1].legend(loc="best", fontsize=7, framealpha=0.8)
    from matplotlib.cm import ScalarMappable

    sm = ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=axes, shrink=0.8, label="terrain height (m)")
    if title:
        fig.suptitle(title)
    caption = frame_caption(terrain)
    if caption:
        fig.text(0.01, -0.01, caption, fontsize=7, ha="left", va="top")
    return finish_figure(fig, path)


def frame_caption(terrain: Terrain) -> str:
    """Caption naming the local frame of a geo-referenced terrain (``""`` otherwise).

    Parameters
    ----------
    terrain : Terrain
        A terrain; those read by :func:`sqp_tan.raster.load_raster` carry ``georef``.

    Returns
    -------
    str
        E.g. ``"axes: km east/north of lon -84.25000, lat 36.30000 (azimuthal
        equidistant, WGS 84); source CRS EPSG:4326"``.
    """
    georef = getattr(terrain, "georef", None)
    if georef is None or georef.frame is None:
        return ""
    fr = georef.frame
    return (f"axes: km east/north of lon {fr.lon0:.5f}, lat {fr.lat0:.5f} (azimuthal "
            f"equidistant, WGS 84); source CRS {georef.crs}")


def _time_axis(summary: Mapping, n: int) -> np.ndarray:
    dt = float(summary.get("scenario", {}).get("dt", 1.0))
    return np.arange(n) * dt


def plot_rmse(summary: Mapping[str, Any], path: PathLike | None = None, *, log: bool = True,
              ax: Any = None) -> Figure:
    """RMSE of ``x1`` and ``x2`` over runs against time, each policy with its PCRB.

    The shaded band is the RMSE's paired bootstrap 95% interval over the worlds
    (``intervals.rmse`` of the summary, when it has one). The dashed "PCRB" is the
    Monte Carlo posterior CRB over the runs' true states
    (``pcrb_mc_std``); the dotted line is the filter-conditioned recursion
    (``pcrb_std``), drawn for comparison and labelled as such. Where the summary
    has the converged-filter yardstick (``converged``, campaign option
    ``converged_n``), its RMSE is the dash-dotted "converged filter (N=...)" line.

    Parameters
    ----------
    summary : mapping
        A campaign summary (``summary.json`` content).
    path : path-like, optional
        Save the figure there (PNG).
    log : bool
        Logarithmic error axis.
    ax : matplotlib.axes.Axes or sequence of Axes, optional
        Draw into these axes (two: x1 and x2) instead of a new figure, e.g. to put the
        plot into a panel of one's own figure.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into (the one holding ``ax`` when given).
    """
    pols = summary["policies"]
    fig, axes = _axes(ax, 2, (10, 4), "plot_rmse", sharey=True)
    for a, coord in zip(axes, ("x1", "x2"), strict=True):
        for i, (name, p) in enumerate(pols.items()):
            rm = np.asarray(p["rmse"][coord], dtype=float)
            t = _time_axis(summary, rm.size)
            c = _color(name, i)
            a.plot(t, rm, "-o", color=c, ms=3, label=f"{name} RMSE ({p['runs']} runs)")
            band = ((p.get("intervals") or {}).get("rmse") or {}).get(coord)
            if band and band.get("low") is not None:
                lo = np.asarray(band["low"], dtype=float)
                hi = np.asarray(band["high"], dtype=float)
                if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
                    a.fill_between(t, lo, hi, color=c, alpha=0.15, lw=0,
                                   label=f"{name} 95% interval (paired bootstrap)")
            if p.get("pcrb_mc_std"):
                a.plot(t, np.asarray(p["pcrb_mc_std"][coord], dtype=float), "--", color=c,
                       label=f"{name} PCRB")
            a.plot(t, np.asarray(p["pcrb_std"][coord], dtype=float), ":", color=c, lw=1,
                   label=f"{name} filter-conditioned bound")
            conv = p.get("converged")
            if conv:
                a.plot(t, np.asarray(conv["rmse"][coord], dtype=float), "-.", color=c, lw=1.5,
                       label=f"{name} converged filter (N={conv['n_particles']:,})")
        a.set_title(f"${coord[0]}_{coord[1]}$")
        a.set_xlabel("time (s)")
        if log:
            a.set_yscale("log")
        a.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("error (m)")
    axes[1].legend(fontsize=8)
    return finish_figure(fig, path)


def plot_scp(runs: Mapping[str, Sequence[RunResult]], path: PathLike | None = None, *,
             ax: Any = None) -> Figure:
    """Per-step SCP iterations and solve time (median over runs, min-max band).

    Parameters
    ----------
    runs : mapping
        ``policy -> list of RunResult``.
    path : path-like, optional
        Save the figure there (PNG).
    ax : matplotlib.axes.Axes or sequence of Axes, optional
        Draw into these axes (two: iterations and solve time) instead of a new
        figure, e.g. to put the plot into a panel of one's own figure.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into (the one holding ``ax`` when given).
    """
    fig, (ax_it, ax_t) = _axes(ax, 2, (10, 3.8), "plot_scp", sharex=True)
    for i, (name, rs) in enumerate(runs.items()):
        if not rs:
            continue
        c = _color(name, i)
        it = np.stack([r.scp_nit for r in rs]).astype(float)
        tt = np.stack([np.where(np.isfinite(r.scp_time), r.scp_time, r.step_time)
                       for r in rs])
        k = np.arange(it.shape[1])
        for panel, a in ((ax_it, it), (ax_t, tt)):
            panel.plot(k, np.median(a, axis=0), "-o", ms=3, color=c, label=name)
            panel.fill_between(k, a.min(axis=0), a.max(axis=0), color=c, alpha=0.2, lw=0)
    ax_it.set_ylabel("SCP iterations")
    ax_t.set_ylabel("solve time (s)")
    for panel in (ax_it, ax_t):
        panel.set_xlabel("receding step $l$")
        panel.grid(True, alpha=0.3)
    ax_t.set_yscale("log")
    ax_it.legend(fontsize=8)
    return finish_figure(fig, path)


def plot_nees(summary: Mapping[str, Any], path: PathLike | None = None, *,
              ax: Any = None) -> Figure:
    """Horizontal NEES/2 against time, per policy: the mean over runs (compare
    with 1) and the median over runs (compare with ln 2, the median of chi^2_2 / 2).

    Parameters
    ----------
    summary : mapping
        A campaign summary.
    path : path-like, optional
        Save the figure there (PNG).
    ax : matplotlib.axes.Axes or sequence of Axes, optional
        Draw into these axes (one) instead of a new figure, e.g. to put the
        plot into a panel of one's own figure.

    Returns
    -------
    matplotlib.figure.Figure
        The figure drawn into (the one holding ``ax`` when given).
    """
    fig, (ax,) = _axes(ax, 1, (5.5, 3.8), "plot_nees")
    for i, (name, p) in enumerate(summary["policies"].items()):
        m = np.array([np.nan if v is None else v for v in p["nees"]["mean"]], dtype=float)
        t = _time_axis(summary, m.size)
        ax.plot(t, m, "-o", ms=3, color=_color(name, i), label=f"{name} mean")
        if "median" in p["nees"]:
            med = np.array([np.nan if v is None else v for v in p["nees"]["median"]], float)
            ax.plot(t, med, "--", color=_color(name, i), lw=1,
                    label=f"{name} median (of run medians "
                          f"{p['nees']['median_of_run_medians']:.2g})")
    ax.axhline(1.0, color="k", lw=0.8, ls=":", label="1: consistent mean")
    ax.axhline(math.log(2.0), color="k", lw=0.8, ls="-.", label="ln 2: consistent median")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NEES / 2 (horizontal)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    return finish_figure(fig, path)


def save_campaign_figures(out: PathLike, summary: Mapping[str, Any],
                          runs: Mapping[str, Sequence[RunResult]], terrain: Terrain, *,
                          run_index: int | None = None) -> list[Path]:
    """Write ``trajectories.png``, ``rmse.png``, ``scp.png`` and ``nees.png`` into ``out``.

    Parameters
    ----------
    out : path-like
        Output directory.
    summary : mapping
        Campaign summary.
    runs : mapping
        ``policy -> list of RunResult`` (sorted by run index).
    terrain : Terrain
        The campaign's map.
    run_index : int, optional
        Run shown in the trajectory figure (default the first one every policy has).

    Returns
    -------
    list of pathlib.Path
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    common = set.intersection(*[{r.run_index for r in rs} for rs in runs.values()]) \
        if runs else set()
    if common:
        r0 = run_index if run_index in common else min(common)
        pick = {p: next(r for r in rs if r.run_index == r0) for p, rs in runs.items()}
        fig = plot_trajectories(pick, terrain, out / "trajectories.png")
        written.append(out / "trajectories.png")
        del fig
    plot_rmse(summary, out / "rmse.png")
    written.append(out / "rmse.png")
    plot_scp(runs, out / "scp.png")
    written.append(out / "scp.png")
    plot_nees(summary, out / "nees.png")
    written.append(out / "nees.png")
    return written
