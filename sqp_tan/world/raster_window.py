"""The pixel window of a raster that covers a rectangle of the local frame
(:func:`pixel_window`, used by :func:`~sqp_tan.world.raster.load_raster`)."""

from __future__ import annotations

import math

import numpy as np

from ..errors import ParameterError, TerrainFileError

__all__ = ["pixel_window"]

# pixels read beyond a requested window (the spline's 4x4 support, plus rounding)
_WINDOW_PAD = 3

#: half the Earth's circumference (m): the reach of a local (azimuthal) frame
_FRAME_REACH_M = math.pi * 6371008.8


def pixel_window(window, t, frame, scrs, rows, cols, path):
    """Pixel rows/columns ``(r0, c0, nr, nc)`` covering a local rectangle."""
    from .._validation import as_array

    w = as_array("window", window, (4,))
    if not (w[0] < w[1] and w[2] < w[3]):
        raise ParameterError(f"window must be (xmin, xmax, ymin, ymax) with min < max; "
                             f"got {tuple(w)}")
    s = np.linspace(0.0, 1.0, 41)
    ex = np.r_[w[0] + (w[1] - w[0]) * s, np.full(41, w[1]), w[0] + (w[1] - w[0]) * s,
               np.full(41, w[0])]
    ey = np.r_[np.full(41, w[2]), w[2] + (w[3] - w[2]) * s, np.full(41, w[3]),
               w[2] + (w[3] - w[2]) * s]
    if frame is not None:
        if np.max(np.abs(w)) > _FRAME_REACH_M:
            # the local frame is azimuthal: beyond half the Earth's circumference its
            # coordinates wrap around to points that are on the raster again
            raise TerrainFileError(
                f"{path}: the window x in [{w[0]:.6g}, {w[1]:.6g}], y in [{w[2]:.6g}, "
                f"{w[3]:.6g}] m (local frame) cannot be placed on the raster: it reaches "
                f"beyond {_FRAME_REACH_M:.4g} m, half the Earth's circumference")
        import pyproj  # load_raster has checked it is installed

        tr = pyproj.Transformer.from_crs(frame.crs(), scrs, always_xy=True)
        ex, ey = tr.transform(ex, ey)
    ex, ey = np.asarray(ex, dtype=float), np.asarray(ey, dtype=float)
    with np.errstate(all="ignore"):
        cc = (ex - t.c) / t.a                     # north-up: no rotation terms
        rr = (ey - t.f) / t.e
    if not (np.all(np.isfinite(cc)) and np.all(np.isfinite(rr))) \
            or max(np.max(np.abs(cc)), np.max(np.abs(rr))) > 1e15:
        # a window outside the projection's domain (pyproj gives inf), or absurdly far
        raise TerrainFileError(
            f"{path}: the window x in [{w[0]:.6g}, {w[1]:.6g}], y in [{w[2]:.6g}, {w[3]:.6g}] "
            "m (local frame) cannot be placed on the raster: it lies far off it (or outside "
            "the CRS's valid area)")
    c0 = max(int(math.floor(np.min(cc) - 0.5)) - _WINDOW_PAD, 0)
    c1 = min(int(math.ceil(np.max(cc) - 0.5)) + _WINDOW_PAD, cols - 1)
    r0 = max(int(math.floor(np.min(rr) - 0.5)) - _WINDOW_PAD, 0)
    r1 = min(int(math.ceil(np.max(rr) - 0.5)) + _WINDOW_PAD, rows - 1)
    if c1 - c0 < 3 or r1 - r0 < 3:
        raise TerrainFileError(
            f"{path}: the window x in [{w[0]:.6g}, {w[1]:.6g}], y in [{w[2]:.6g}, {w[3]:.6g}] "
            "m (local frame) lies (almost) off the raster")
    return r0, c0, r1 - r0 + 1, c1 - c0 + 1
