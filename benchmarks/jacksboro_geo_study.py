"""The Jacksboro study through the geo path: three flight lines, paired campaigns.

Writes the Jacksboro heights as a lon/lat GeoTIFF (EPSG:4326, matplotlib's header
coordinates), one TOML scenario per line (start/target in lon/lat, paper size),
runs ``benchmarks/campaign_report.py`` on each and prints the fisher/straight
ratio of the time-averaged horizontal RMSE with a paired bootstrap interval::

    python benchmarks/jacksboro_geo_study.py --out /tmp/geo/study [--runs 20] [--jobs 2]

The lines (km in the file's local frame) were chosen on the information map
(``sqp-tan infomap --terrain <tif> --R 49 --quantity min-eig``); see
``docs/results.md``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from sqp_tan.campaign.summary import load_runs  # noqa: E402
from sqp_tan.world.raster import raster_frame, save_terrain_geotiff  # noqa: E402

#: start and target (km, local frame of the lon/lat GeoTIFF)
LINES = {"valley": ((3.0, 1.0), (12.0, 9.0)),
         "rough": ((-13.0, -8.0), (-1.0, -8.0)),
         "flat": ((1.0, 4.0), (11.0, 4.0))}


def write_tif(path: Path) -> None:
    from matplotlib import cbook

    with np.load(cbook.get_sample_data("jacksboro_fault_dem.npz", asfileobj=False)) as dem:
        elev = dem["elevation"].astype(float)[::-1]
        step = float(dem["dx"])
        lon = float(dem["xmin"]) + step * (np.arange(elev.shape[1]) + 0.5)
        lat = float(dem["ymax"]) + step * (np.arange(elev.shape[0]) + 0.5)
    save_terrain_geotiff(path, lon, lat, elev, "EPSG:4326")


def write_toml(path: Path, tif: Path, a, b, runs: int, T: int = 20, dt: float = 10.0) -> None:
    fr = raster_frame(tif)
    a, b = np.asarray(a) * 1e3, np.asarray(b) * 1e3
    v = (b - a) / (T * dt)
    lla, llb = fr.to_lonlat(*a), fr.to_lonlat(*b)
    path.write_text(
        f'terrain = "{tif}"\nT = {T}\ndt = {dt!r}\nN = 10000\nNs = 100\nruns = {runs}\n'
        f"R = 49.0\nseed = 0\nstart_lonlat = [{float(lla[0])!r}, {float(lla[1])!r}]\n"
        f"target_lonlat = [{float(llb[0])!r}, {float(llb[1])!r}]\n"
        f"m0 = [0.0, 0.0, 1576.0, {float(v[0])!r}, {float(v[1])!r}, 0.0]\n"
        f"target = [0.0, 0.0, 1576.0, {float(v[0])!r}, {float(v[1])!r}, 0.0]\n")


def paired(out: Path, seed: int = 0) -> str:
    g = load_runs(sorted((out / "runs").glob("*.npz")))
    F = sorted(g["fisher"], key=lambda r: r.run_index)
    S = sorted(g["straight"], key=lambda r: r.run_index)
    ef = np.array([np.sum(r.error[:, :2] ** 2, axis=1) for r in F])
    es = np.array([np.sum(r.error[:, :2] ** 2, axis=1) for r in S])

    def ratio(idx):
        return np.sqrt(ef[idx].mean(0)).mean() / np.sqrt(es[idx].mean(0)).mean()

    rng = np.random.default_rng(seed)
    K = ef.shape[0]
    boots = np.array([ratio(rng.integers(0, K, K)) for _ in range(4000)])
    lo, hi = np.percentile(boots, [2.5, 97.5])
    d = np.sqrt(ef).mean(1) - np.sqrt(es).mean(1)
    se = 2 * d.std(ddof=1) / np.sqrt(K) if K > 1 else float("nan")
    return (f"fisher/straight RMSE_h time-avg {ratio(np.arange(K)):.2f} (bootstrap 95% "
            f"{lo:.2f}-{hi:.2f}); fisher better in {int(np.sum(d < 0))}/{K} pairs; paired "
            f"mean error difference {d.mean():.0f} +- {se:.0f} m (2 SE)")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--N", type=int, default=None, help="particles (default the paper's)")
    ap.add_argument("--Ns", type=int, default=None)
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tif = out / "jacksboro_lonlat.tif"
    write_tif(tif)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    for name, (a, b) in LINES.items():
        toml = out / f"{name}.toml"
        write_toml(toml, tif, a, b, args.runs)
        cmd = [sys.executable, str(ROOT / "benchmarks" / "campaign_report.py"), "--config",
               str(toml), "--jobs", str(args.jobs), "--out", str(out / f"out_{name}"),
               "--label", f"jb-{name}", "--md", str(out / f"{name}.md")]
        for flag, v in (("--N", args.N), ("--Ns", args.Ns)):
            if v is not None:
                cmd += [flag, str(v)]
        subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)
        print(f"{name}: {paired(out / f'out_{name}')}")


if __name__ == "__main__":
    main()
