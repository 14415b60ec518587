"""The look of the package's figures: policy colours and how a figure is saved.

Shared by the maps drawn at the world stage (:mod:`sqp_tan.world.infomap`) and the
campaign figures (:mod:`sqp_tan.campaign.plots`), so neither imports the other.
Matplotlib is imported when a figure is finished, not on import.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

__all__ = ["POLICY_COLORS", "DPI", "finish_figure"]

#: line colours of the policies (others cycle through matplotlib's defaults)
POLICY_COLORS = {"fisher": "tab:red", "straight": "tab:blue"}
#: resolution of saved figures (dots per inch)
DPI = 150


def figure_path(path: str | os.PathLike[str]) -> Path:
    """The file :func:`finish_figure` writes for ``path``: ``path`` itself, with
    ``.png`` added when it has no suffix (as matplotlib names it)."""
    path = Path(path)
    return path if path.suffix else path.with_name(path.name + ".png")


def finish_figure(fig: Any, path: str | os.PathLike[str] | None) -> Any:
    """Save ``fig`` to ``path`` (PNG at :data:`DPI`, tight box) unless ``path`` is None.

    Parameters
    ----------
    fig : matplotlib.figure.Figure or SubFigure
        A sub-figure is saved as the figure it is part of.
    path : path-like or None
        Where to write (``.png`` is added to a name without a suffix,
        :func:`figure_path`); missing parent folders are made. The figure is written
        to a temporary file in the same folder, then renamed onto that path.

    Returns
    -------
    matplotlib.figure.Figure or SubFigure
        ``fig``.
    """
    if path is not None:
        from matplotlib.figure import Figure

        while not isinstance(fig, Figure):  # a SubFigure: save the figure it is in
            fig = fig.figure
        from .._io import atomic_save

        path = figure_path(path)
        fmt = path.suffix[1:].lower()
        # a temporary file, then a rename: a failed save never leaves a torn figure
        atomic_save(path, lambda tmp: fig.savefig(tmp, format=fmt, dpi=DPI,
                                                  bbox_inches="tight"))
    return fig
