"""The beta study: the paper scenario swept over beta on three maps, with paired intervals.

Maps: the embedded default, the seeded hills map of ``bench_scp.py`` (a second map of
our own making, same start and target), and the Jacksboro DEM (R = 49, placed from
its extent). Each map is one ``sqp_tan.run_sweep`` (one campaign per beta, every
point on the same worlds); the table gives the fisher/straight time-averaged and
final RMSE ratios with their paired 95% intervals, and the scale candidates for a
rule that would carry beta across maps.

    python benchmarks/beta_study.py --out DIR [--runs 20] [--jobs 2] [--md FILE]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
from bench_scp import hills_map  # noqa: E402

from sqp_tan.campaign.scenario import Scenario  # noqa: E402
from sqp_tan.campaign.sweep import run_sweep  # noqa: E402

BETAS = [1e-3, 3e-3, 1e-2, 3e-2, 1e-1]


def scenarios(out: Path, runs: int) -> dict:
    hills = out / "hills.npz"
    if not hills.exists():
        hills_map(hills)
    # the estimator of the study as it was measured (the defaults then: the pf with the
    # full Silverman bandwidth), so this command reproduces docs/results.md
    paper = dict(T=20, dt=10.0, N=10_000, Ns=100, runs=runs, estimator="pf",
                 bandwidth_scale=1.0)
    jb = Scenario.paper(terrain="jacksboro", R=49.0, runs=runs, estimator="pf",
                        bandwidth_scale=1.0)
    jb = jb.placed_on(jb.terrain_model())
    return {"default": Scenario.paper(**paper),
            "hills": Scenario.paper(**paper, terrain=str(hills)),
            "jacksboro": jb}


def _fmt(v, ivl):
    if v is None:
        return "-"
    lo, hi = ivl or (np.nan, np.nan)
    return f"{v:.2f} [{lo:.2f}, {hi:.2f}]"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--runs", type=int, default=20)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--maps", nargs="+", default=["default", "hills", "jacksboro"])
    p.add_argument("--betas", nargs="+", type=float, default=BETAS)
    p.add_argument("--md", type=Path)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    scs = scenarios(args.out, args.runs)
    lines = ["| map | beta | fisher/straight RMSE_h time-avg [95%] | final [95%] | pairs |",
             "|---|---|---|---|---|"]
    for name in args.maps:
        res = run_sweep(scs[name], {"beta": args.betas}, out=args.out / name, jobs=args.jobs,
                        progress=False)
        for rec in res.points:
            c = rec["comparison"]
            avg = _fmt(c["rmse_horizontal_time_avg"], c["rmse_horizontal_time_avg_interval"])
            end = _fmt(c["rmse_horizontal_final"], c["rmse_horizontal_final_interval"])
            lines.append(f"| {name} | {rec['point']['beta']:g} | {avg} | {end} | "
                         f"{rec['policies']['fisher']['runs']} |")
        print("\n".join(lines), flush=True)
    if args.md:
        args.md.write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
