"""The headline ratio on several sets of worlds, each with its paired 95% interval, and pooled.

Each argument is a finished campaign folder of the same scenario flown with another
seed (another set of worlds). The first is the tuning set (the worlds the defaults
were chosen on); the others are held out. The pooled interval resamples the pairs
of all the sets together.

    python benchmarks/heldout_worlds.py OUT_seed0 OUT_seed1 OUT_seed2 [--md FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sqp_tan.campaign.intervals import (
    interval_record,
    paired_interval,
    ratio_of_final_rmse,
    ratio_of_time_avg_rmse,
)
from sqp_tan.campaign.summary import load_runs


def _pairs(folder: Path):
    groups = load_runs(sorted((folder / "runs").glob("*.npz")))
    f = {r.run_index: r for r in groups["fisher"]}
    s = {r.run_index: r for r in groups["straight"]}
    common = sorted(set(f) & set(s))

    def sq(runs):
        E = np.stack([r.error for r in runs])
        return E[..., 0] ** 2 + E[..., 1] ** 2

    return sq([f[i] for i in common]), sq([s[i] for i in common]), groups["fisher"][0]


def _row(name, sq_f, sq_s) -> str:
    cells = []
    for stat in (ratio_of_time_avg_rmse, ratio_of_final_rmse):
        point = float(stat(sq_f.T, sq_s.T))
        lo, hi = interval_record(paired_interval(stat, (sq_f, sq_s))) or (np.nan, np.nan)
        cells.append(f"{point:.3f} [{lo:.3f}, {hi:.3f}]")
    return f"| {name} | {sq_f.shape[0]} | {cells[0]} | {cells[1]} |"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("folders", nargs="+", type=Path)
    p.add_argument("--md", type=Path, help="also write the table to this file")
    args = p.parse_args(argv)
    lines = ["| worlds | pairs | fisher/straight RMSE_h time-avg [95%] | final [95%] |",
             "|---|---|---|---|"]
    all_f, all_s = [], []
    for i, folder in enumerate(args.folders):
        sq_f, sq_s, run = _pairs(folder)
        seed = run.scenario.get("seed")
        role = "tuning set" if i == 0 else "held out"
        lines.append(_row(f"seed {seed} ({role})", sq_f, sq_s))
        all_f.append(sq_f)
        all_s.append(sq_s)
    if len(args.folders) > 1:
        lines.append(_row("pooled", np.concatenate(all_f), np.concatenate(all_s)))
    text = "\n".join(lines)
    print(text)
    if args.md:
        args.md.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
