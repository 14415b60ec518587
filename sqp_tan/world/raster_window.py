"""Reading a window of a raster's pixels, for :func:`~sqp_tan.world.raster.load_raster`:
the window that covers a rectangle of the local frame (:func:`pixel_window`), a file
too short for the pixels it declares (:func:`check_not_truncated`), and a read that
fails, named with its cause (:func:`read_band`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ParameterError, TerrainFileError

if TYPE_CHECKING:
    from .._typing import PathLike
    from .geo import LocalFrame

__all__ = ["pixel_window", "read_band", "check_not_truncated", "check_cut_voids"]

# pixels read beyond a requested window (the spline's 4x4 support, plus rounding)
_WINDOW_PAD = 3

#: half the Earth's circumference (m): the reach of a local (azimuthal) frame
_FRAME_REACH_M = math.pi * 6371008.8


def pixel_window(window: ArrayLike, t: Any, frame: LocalFrame | None, scrs: Any, rows: int,
                 cols: int, path: PathLike) -> tuple[int, int, int, int]:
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
        if scrs.is_geographic:  # a tile stored past the antimeridian: both sides of it
            from .raster_resample import unwrap_longitude

            ex = unwrap_longitude(ex, t.c + 0.5 * cols * t.a)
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


def _root_cause(exc: BaseException) -> str:
    """The innermost message of an exception chain (GDAL's, not rasterio's summary)."""
    seen = exc
    while (seen.__cause__ or seen.__context__) is not None:
        seen = seen.__cause__ or seen.__context__  # type: ignore[assignment]
    return " ".join(str(seen).split())[:300] or type(seen).__name__


def read_band(src: Any, win: Any, path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Band 1 over ``win`` as float64 and its void mask; a failed read (a truncated or
    damaged file, a ``.vrt`` whose source file is missing) names the file and the cause."""
    from rasterio.errors import RasterioError

    try:
        z = src.read(1, window=win, out_dtype="float64")
        mask = src.read_masks(1, window=win) == 0
    except (RasterioError, OSError) as exc:
        raise TerrainFileError(
            f"{path}: its pixels cannot be read ({_root_cause(exc)}): the file is truncated "
            "or damaged, or (a .vrt) a file it refers to is missing") from None
    return z, mask


def check_not_truncated(src: Any, path: PathLike) -> None:
    """Refuse a TIFF whose first or last block of pixels lies beyond its end (a cut
    download would otherwise be reported as missing its georeferencing); the empty
    blocks of a sparse file (offset 0) are fine."""
    import os

    if src.driver != "GTiff":
        return
    have = os.path.getsize(path)
    bh, bw = src.block_shapes[0]
    last = (max(0, (src.width - 1) // bw), max(0, (src.height - 1) // bh))
    offsets = []
    for bx, by in ((0, 0), last):
        try:
            off = int(src.get_tag_item(f"BLOCK_OFFSET_{bx}_{by}", "TIFF", bidx=1) or 0)
            size = int(src.get_tag_item(f"BLOCK_SIZE_{bx}_{by}", "TIFF", bidx=1) or 0)
        except Exception:  # noqa: BLE001 - a driver or version without these items
            return
        offsets.append(off)
        if off and off + size > have:
            raise TerrainFileError(
                f"{path}: the file is truncated: its pixels reach byte {off + size} but it "
                f"holds {have} bytes; download or copy it again")
    raw = src.width * src.height * src.count * np.dtype(src.dtypes[0]).itemsize
    if not any(offsets) and have < raw:  # the block table itself was cut off
        raise TerrainFileError(
            f"{path}: the file is truncated: it declares {src.width} x {src.height} pixels "
            f"but holds {have} bytes and no readable pixel block; download or copy it again")


def _void_mask(src: Any, r0: int, c0: int, nr: int, nc: int, path: PathLike) -> np.ndarray:
    from rasterio.windows import Window

    from .raster_resample import check_terrain_size

    check_terrain_size(float(nr) * nc, f"{path}: reading the voids around the window "
                       f"({nc} x {nr} pixels)", "fly elsewhere, or fill the voids of the file "
                       "first", bytes_per_node=9.0)
    win = Window(c0, r0, nc, nr)
    mask = src.read_masks(1, window=win) == 0
    if src.nodata is not None and not np.isnan(src.nodata):
        mask |= src.read(1, window=win) == src.nodata
    return mask


def check_cut_voids(src: Any, mask: np.ndarray, window: tuple[int, int, int, int],
                    max_void_cells: int, path: PathLike) -> None:
    """Judge the voids a window cuts by their whole size, not the part inside it.

    A void that reaches an edge of the window inside the raster continues beyond it:
    the window is grown (doubling) until no such void reaches its edge, and a void
    larger than ``max_void_cells`` there is refused as it would be in the whole file;
    a smaller one is filled, with a warning that the window cut it.
    """
    import warnings

    from scipy import ndimage

    from ..errors import SqpTanWarning

    r0, c0, nr, nc = window
    rows, cols = src.height, src.width

    def cut(m: np.ndarray, r0: int, c0: int, nr: int, nc: int  # labels of voids on an edge
            ) -> tuple[np.ndarray, set[int]]:  # that is not the raster's
        lab, _ = ndimage.label(m)
        edges = [lab[0] if r0 > 0 else (), lab[-1] if r0 + nr < rows else (),
                 lab[:, 0] if c0 > 0 else (), lab[:, -1] if c0 + nc < cols else ()]
        return lab, {int(v) for e in edges for v in np.ravel(e) if v}

    lab, touching = cut(mask, r0, c0, nr, nc)
    if not touching:
        return
    inside = int(np.isin(lab, list(touching)).sum())
    pad = max(nr, nc)
    while True:
        g0, h0 = max(r0 - pad, 0), max(c0 - pad, 0)
        g1, h1 = min(r0 + nr + pad, rows), min(c0 + nc + pad, cols)
        big = _void_mask(src, g0, h0, g1 - g0, h1 - h0, path)
        blab, btouch = cut(big, g0, h0, g1 - g0, h1 - h0)
        seeds = {int(v) for v in np.unique(blab[r0 - g0:r0 - g0 + nr, c0 - h0:c0 - h0 + nc])
                 if v}
        sizes = np.bincount(blab.ravel())
        worst = max((int(sizes[v]) for v in seeds), default=0)
        if worst > max_void_cells:
            raise TerrainFileError(
                f"{path}: the window the flight can reach cuts through a void of at least "
                f"{worst} connected cells ({inside} of the cut voids' cells inside the window), "
                f"larger than max_void_cells = {max_void_cells}; fill it from another source, "
                "or fly elsewhere")
        if not (seeds & btouch) or (g0, h0, g1, h1) == (0, 0, rows, cols):
            break
        pad *= 2
    warnings.warn(f"{path}: the window the flight can reach cuts through void(s) of at most "
                  f"{worst} cells ({inside} inside the window); they are filled",
                  SqpTanWarning, stacklevel=3)
