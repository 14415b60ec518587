"""Is campaign B's fisher/straight ratio really different from campaign A's? A paired bootstrap.

Run:  python benchmarks/paired_campaigns.py A_DIR B_DIR [--resamples 4000] [--seed 0]

A and B are two finished campaigns (``runs/*.npz``) flown over the same worlds
(the same scenario seed and runs, e.g. two SCP models or two caps): run r of
either shares its true initial state and noises, so the straight runs must agree
(checked). The statistic is each campaign's fisher/straight ratio of the
time-averaged and of the final RMSE_h (as in ``summary.json``: RMSE over runs at
each step, then averaged over steps); the runs are resampled with replacement,
the same draw for both campaigns and both policies, and the difference B - A of
the ratios is reported with its 95 % percentile interval and the share of draws
in which B's ratio is the larger (worse). Also: in how many runs B's fisher
flight has the lower time-averaged error.
"""

from __future__ import annotations

import argparse
import glob
import os

import numpy as np

from sqp_tan.campaign.summary import load_runs


def squared_errors(folder: str) -> dict[str, dict[int, np.ndarray]]:
    """Per policy and run index: the horizontal squared error at each step, (T+1,)."""
    runs = load_runs(sorted(glob.glob(os.path.join(folder, "runs", "*.npz"))))
    if not runs:
        raise SystemExit(f"no run files under {folder}/runs")
    return {p: {r.run_index: np.sum((r.x_true[:, :2] - r.x_est[:, :2]) ** 2, axis=1)
                for r in rr} for p, rr in runs.items()}


def ratios(fisher: np.ndarray, straight: np.ndarray) -> np.ndarray:
    """fisher/straight ratios (time-averaged RMSE_h, final RMSE_h) of (runs, T+1) errors."""
    def rmse(e):
        per_step = np.sqrt(e.mean(axis=0))
        return np.array([per_step.mean(), per_step[-1]])
    return rmse(fisher) / rmse(straight)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a")
    ap.add_argument("b")
    ap.add_argument("--resamples", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    A, B = squared_errors(args.a), squared_errors(args.b)
    idx = sorted(set(A["fisher"]) & set(B["fisher"]) & set(A["straight"]))
    if not idx:
        raise SystemExit("the campaigns share no run index")
    sa = np.array([A["straight"][i] for i in idx])
    if "straight" in B and set(idx) <= set(B["straight"]):
        sb = np.array([B["straight"][i] for i in idx])
        if not np.allclose(sa, sb):
            raise SystemExit("the straight runs differ: the campaigns did not fly the same "
                             "worlds (same seed and runs needed)")
    fa = np.array([A["fisher"][i] for i in idx])
    fb = np.array([B["fisher"][i] for i in idx])
    ra, rb = ratios(fa, sa), ratios(fb, sa)
    rng = np.random.default_rng(args.seed)
    n = len(idx)
    diff = np.empty((args.resamples, 2))
    for k in range(args.resamples):
        sel = rng.integers(0, n, n)
        diff[k] = ratios(fb[sel], sa[sel]) - ratios(fa[sel], sa[sel])
    print(f"{n} paired runs; A = {args.a}, B = {args.b}")
    print("| statistic | A | B | B - A | 95 % interval | share of draws with B worse |")
    print("|---|---|---|---|---|---|")
    for j, name in enumerate(("fisher/straight time-avg RMSE_h", "fisher/straight final RMSE_h")):
        lo, hi = np.percentile(diff[:, j], [2.5, 97.5])
        print(f"| {name} | {ra[j]:.3f} | {rb[j]:.3f} | {rb[j] - ra[j]:+.3f} | "
              f"[{lo:+.3f}, {hi:+.3f}] | {np.mean(diff[:, j] > 0):.2f} |")
    better = int(np.sum(np.sqrt(fb.mean(axis=1)) < np.sqrt(fa.mean(axis=1))))
    print(f"\nruns in which B's fisher flight has the lower time-averaged error: {better} of {n}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
