"""Benchmark of GridTerrain evaluation against scipy's RectBivariateSpline.

Run from the repository root::

    python benchmarks/bench_terrain.py [--n 10000] [--repeats 300] \
        [--out benchmarks/results/terrain.md]

The map is the Jacksboro DEM (403 x 344 nodes, ``load_terrain("jacksboro")``)
and ``--n`` uniform random points on it (seeded). Both interpolants are the
same function (not-a-knot bicubic spline; the script checks the agreement).
Timed side by side, interleaved in one loop so that both see the same machine
state, after warm-up calls (wall-clock median and 10th/90th percentiles of
``--repeats``, and the median process CPU time, which is what to compare when
other jobs share the cores):

* ``GridTerrain`` ``evaluate(xy, order)`` for order 0 (height, what the
  particle filter needs every step), 1 and 2 (height, gradient, Hessian);
  the same with the memory-lean flat gather (used for grids whose per-cell
  table would exceed 256 MB);
* ``RectBivariateSpline(k=3)``: height alone (1 call), and height with both
  first derivatives (3 calls with ``grid=False``), the reference of the
  requirement "order 2 at least 5x faster than RBS value + gradient".

Construction (prefilter) times are printed too.

**Large tiles** (``--tile SIZE``, needs the ``geo`` extra)::

    python benchmarks/bench_terrain.py --tile 10000 [--cell 30] [--u-max 3.0] \
        [--tile-path /tmp/tile.tif] [--out benchmarks/results/terrain_tile.md]

writes a ``SIZE x SIZE`` float32 GeoTIFF (UTM zone 16N, ``--cell`` m pixels,
tiled 512 x 512, a seeded synthetic terrain) unless ``--tile-path`` exists,
then times, each in a fresh process (peak memory = the process's maximum
resident set size): importing the packages alone; ``load_terrain`` of the
window a default flight can reach (start and target 5 km either side of the
tile centre, ``u_max`` from ``--u-max``, :func:`sqp_tan.world.geo.flight_window`),
the whole pipeline to a ready terrain; and reading the whole tile's band with
rasterio (the I/O alone, a lower bound on any whole-tile load: the full
pipeline on the whole tile would need the spline of 10^8 nodes, several GB).
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import scipy
from scipy.interpolate import RectBivariateSpline

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from sqp_tan import dem  # noqa: E402
from sqp_tan.world.dem import GridTerrain  # noqa: E402
from sqp_tan.world.terrain_io import load_terrain  # noqa: E402


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def build(n: int, seed: int):
    ter = load_terrain("jacksboro")
    t0 = time.perf_counter()
    fresh = GridTerrain(ter.x, ter.y, ter.z)
    t_grid = time.perf_counter() - t0
    saved = dem._CELL_TABLE_MAX_BYTES
    dem._CELL_TABLE_MAX_BYTES = 0
    try:
        lean = GridTerrain(ter.x, ter.y, ter.z)
    finally:
        dem._CELL_TABLE_MAX_BYTES = saved
    t0 = time.perf_counter()
    rbs = RectBivariateSpline(ter.y, ter.x, ter.z, kx=3, ky=3, s=0)
    t_rbs = time.perf_counter() - t0
    rng = np.random.default_rng(seed)
    x0, x1, y0, y1 = ter.extent
    xy = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
    return fresh, lean, rbs, xy, t_grid, t_rbs


def check_agreement(ter, rbs, xy) -> float:
    h, g, _ = ter.evaluate(xy, order=2)
    px, py = xy[:, 0], xy[:, 1]
    errs = [np.abs(h - rbs(py, px, grid=False)).max() / np.abs(h).max(),
            np.abs(g[:, 0] - rbs(py, px, dy=1, grid=False)).max() / np.abs(g).max(),
            np.abs(g[:, 1] - rbs(py, px, dx=1, grid=False)).max() / np.abs(g).max()]
    return float(max(errs))


def run(n: int, repeats: int, seed: int):
    ter, lean, rbs, xy, t_grid, t_rbs = build(n, seed)
    px, py = np.ascontiguousarray(xy[:, 0]), np.ascontiguousarray(xy[:, 1])

    def rbs_value():
        rbs(py, px, grid=False)

    def rbs_value_grad():
        rbs(py, px, grid=False)
        rbs(py, px, dy=1, grid=False)
        rbs(py, px, dx=1, grid=False)

    cases = {
        "GridTerrain order 0 (height)": lambda: ter.evaluate(xy, 0),
        "GridTerrain order 1 (+ gradient)": lambda: ter.evaluate(xy, 1),
        "GridTerrain order 2 (+ Hessian)": lambda: ter.evaluate(xy, 2),
        "GridTerrain flat gather, order 0": lambda: lean.evaluate(xy, 0),
        "GridTerrain flat gather, order 2": lambda: lean.evaluate(xy, 2),
        "RBS height (1 call)": rbs_value,
        "RBS height + gradient (3 calls)": rbs_value_grad,
    }
    for f in cases.values():          # warm-up
        for _ in range(5):
            f()
    wall = {k: [] for k in cases}
    cpu = {k: [] for k in cases}
    for _ in range(repeats):          # interleaved: every case sees the same machine state
        for k, f in cases.items():
            c0, t0 = time.process_time(), time.perf_counter()
            f()
            t1, c1 = time.perf_counter(), time.process_time()
            wall[k].append(t1 - t0)
            cpu[k].append(c1 - c0)
    stats = {k: np.r_[np.percentile(np.array(wall[k]) * 1e3, [50, 10, 90]),
                      np.median(cpu[k]) * 1e3] for k in cases}
    return stats, check_agreement(ter, rbs, xy), t_grid, t_rbs, ter


def report(stats, agree, t_grid, t_rbs, ter, n, repeats, cmd, load) -> str:
    ref = stats["RBS height + gradient (3 calls)"]
    lines = [
        f"Command: `{cmd}`",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"numpy {np.__version__}, scipy {scipy.__version__}, {platform.system()} "
        f"{platform.release()}; load average before/after the run "
        f"{load[0]:.2f} / {os.getloadavg()[0]:.2f} (1 min; other jobs share the machine)",
        "",
        f"Map: Jacksboro DEM, {ter.z.shape[1]} x {ter.z.shape[0]} nodes; {n} uniform random "
        f"points; {repeats} interleaved repeats after warm-up. Wall-clock times in ms "
        "(median, 10th and 90th percentile) and the median process CPU time (robust when "
        "other jobs share the cores). 'vs RBS' = median of RBS height + gradient (3 calls) "
        "/ median of this case, wall and CPU.",
        "",
        "| case | wall median ms | p10 ms | p90 ms | CPU median ms | vs RBS (wall) "
        "| vs RBS (CPU) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for k, (med, p10, p90, cmed) in stats.items():
        lines.append(f"| {k} | {med:.3f} | {p10:.3f} | {p90:.3f} | {cmed:.3f} "
                     f"| {ref[0] / med:.1f}x | {ref[3] / cmed:.1f}x |")
    lines += [
        "",
        f"Max relative difference GridTerrain vs RBS (height, gradient): {agree:.1e} "
        "(the same spline).",
        f"Construction: GridTerrain {t_grid * 1e3:.1f} ms (prefilter + per-cell table), "
        f"RectBivariateSpline {t_rbs * 1e3:.1f} ms.",
    ]
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- large tiles
def write_tile(path: str, size: int, cell: float, seed: int) -> None:
    """A ``size x size`` float32 GeoTIFF in UTM 16N of seeded random plane waves."""
    import rasterio
    from rasterio.transform import from_origin

    rng = np.random.default_rng(seed)
    nw = 8
    lam = rng.uniform(800.0, 6000.0, nw)
    ang = rng.uniform(0.0, 2 * np.pi, nw)
    amp = rng.uniform(5.0, 40.0, nw)
    phi = rng.uniform(0.0, 2 * np.pi, nw)
    kx, ky = 2 * np.pi / lam * np.cos(ang), 2 * np.pi / lam * np.sin(ang)
    e0, n0 = 500000.0 - 0.5 * size * cell, 4000000.0 + 0.5 * size * cell
    x = (np.arange(size) + 0.5) * cell
    with rasterio.open(path, "w", driver="GTiff", height=size, width=size, count=1,
                       dtype="float32", crs="EPSG:32616",
                       transform=from_origin(e0, n0, cell, cell), tiled=True,
                       blockxsize=512, blockysize=512, nodata=-9999.0) as dst:
        for r0 in range(0, size, 512):
            r1 = min(size, r0 + 512)
            y = -(np.arange(r0, r1) + 0.5)[:, None] * cell
            z = np.full((r1 - r0, size), 400.0)
            for k in range(nw):
                z += amp[k] * np.cos(kx[k] * x[None, :] + ky[k] * y + phi[k])
            from rasterio.windows import Window

            dst.write(z.astype(np.float32), 1, window=Window(0, r0, size, r1 - r0))


_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
t0 = time.perf_counter()
import numpy as np, rasterio, pyproj
from sqp_tan import Scenario
from sqp_tan.world.geo import flight_window
from sqp_tan.world.raster import raster_frame
from sqp_tan.world.terrain_io import load_terrain
t_import = time.perf_counter() - t0
mode, path, u_max = {mode!r}, {path!r}, {u_max!r}
info = {{}}
t0, c0 = time.perf_counter(), time.process_time()
if mode == "window":
    sc = Scenario(m0=(-5000.0, 0.0, 1500.0, 50.0, 0.0, 0.0),
                  target=(5000.0, 0.0, 1500.0, 50.0, 0.0, 0.0), u_max=u_max)
    w = flight_window(sc.m0, sc.P0, sc.target, sc.u_max, sc.T * sc.dt)
    ter = load_terrain(path, window=w)
    h = ter.height([[0.0, 0.0], [4000.0, -3000.0]])
    info = dict(window_m=[round(v) for v in w], pixels_read=list(ter.georef.window[2:]),
                nodes=list(ter.z.shape), h=[float(v) for v in h])
elif mode == "whole":
    with rasterio.open(path) as src:
        z = src.read(1, out_dtype="float64")
    info = dict(pixels_read=list(z.shape))
elapsed, cpu = time.perf_counter() - t0, time.process_time() - c0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
print(json.dumps(dict(mode=mode, seconds=elapsed, cpu_s=cpu, import_s=t_import,
                 peak_rss_mb=rss, **info)))
"""


def tile_bench(size: int, cell: float, u_max: float, tile_path: str | None, seed: int):
    import subprocess
    import tempfile

    root = os.path.abspath(os.path.join(os.path.dirname(__file__), os.pardir))
    tmpdir = None
    if tile_path is None:
        tmpdir = tempfile.mkdtemp(prefix="sqp_tan_tile_")
        tile_path = os.path.join(tmpdir, f"tile_{size}.tif")
    t_write = None
    if not os.path.exists(tile_path):
        t0 = time.perf_counter()
        write_tile(tile_path, size, cell, seed)
        t_write = time.perf_counter() - t0
    rows = []
    try:
        for mode in ("import", "window", "whole"):
            code = _CHILD.format(root=root, mode=mode, path=tile_path, u_max=u_max)
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                 check=True)
            rows.append(__import__("json").loads(out.stdout.strip().splitlines()[-1]))
    finally:
        if tmpdir is not None:
            import shutil

            shutil.rmtree(tmpdir, ignore_errors=True)
    return rows, t_write


def tile_report(rows, t_write, size, cell, u_max, cmd, load) -> str:
    base = rows[0]["peak_rss_mb"]
    lines = [
        f"Command: `{cmd}`",
        "",
        f"Machine: {cpu_name()}, {os.cpu_count()} cores, Python {platform.python_version()}; "
        f"load average before/after {load[0]:.2f} / {os.getloadavg()[0]:.2f} (1 min; the "
        "cores are shared with other jobs, so these are not quiet-machine numbers)",
        "",
        f"Tile: {size} x {size} float32 GeoTIFF, EPSG:32616, {cell:g} m pixels "
        f"({size * cell / 1e3:g} km a side), tiled 512 x 512"
        + (f", written in {t_write:.1f} s" if t_write is not None else "") + ". "
        f"Flight: start and target 5 km either side of the centre, T = 20, dt = 10 s, "
        f"u_max = {u_max:g} m/s^2, default prior; window = flight_window(...) "
        "(prior 5 sigma, reachable set, 2 km margin). Each case in a fresh process; peak "
        "memory is the maximum resident set size (the imports alone "
        f"take {base:.0f} MB).",
        "",
        "| case | wall s | CPU s | peak RSS MB | pixels read | notes |",
        "|---|---:|---:|---:|---|---|",
    ]
    for r in rows[1:]:
        px = r.get("pixels_read")
        note = ""
        if r["mode"] == "window":
            note = (f"ready terrain of {r['nodes'][1]} x {r['nodes'][0]} nodes in the local "
                    f"frame; window (m) {r['window_m']}")
        else:
            note = "rasterio band read only (float64), no spline, no reprojection"
        lines.append(f"| {r['mode']} | {r['seconds']:.2f} | {r['cpu_s']:.2f} | "
                     f"{r['peak_rss_mb']:.0f} | "
                     f"{px[0]} x {px[1]} | {note} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=10_000, help="number of points")
    p.add_argument("--repeats", type=int, default=300, help="timed repeats per case")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="also write the table (markdown) here")
    p.add_argument("--tile", type=int, default=None, metavar="SIZE",
                   help="run the large-tile benchmark on a SIZE x SIZE GeoTIFF instead")
    p.add_argument("--cell", type=float, default=30.0, help="tile pixel size (m)")
    p.add_argument("--u-max", type=float, default=3.0, dest="u_max",
                   help="u_max of the flight whose window is read (m/s^2)")
    p.add_argument("--tile-path", default=None,
                   help="tile file to use (written there if missing; default a temp file)")
    args = p.parse_args(argv)
    load = os.getloadavg()
    cmd = "python benchmarks/bench_terrain.py " + " ".join(sys.argv[1:] if argv is None
                                                           else argv)
    if args.tile is not None:
        rows, t_write = tile_bench(args.tile, args.cell, args.u_max, args.tile_path, args.seed)
        text = tile_report(rows, t_write, args.tile, args.cell, args.u_max, cmd.strip(), load)
        print(text)
        if args.out:
            with open(args.out, "w") as fh:
                fh.write("# Large-tile benchmark: windowed read vs whole tile\n\n" + text)
        return
    stats, agree, t_grid, t_rbs, ter = run(args.n, args.repeats, args.seed)
    text = report(stats, agree, t_grid, t_rbs, ter, args.n, args.repeats, cmd.strip(), load)
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write("# GridTerrain benchmark\n\n" + text)


if __name__ == "__main__":
    main()
