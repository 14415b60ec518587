"""Is campaign B really different from campaign A? A paired bootstrap over the worlds.

Run:  python benchmarks/paired_campaigns.py A_DIR B_DIR [A2_DIR B2_DIR ...] [--resamples 9999]

More than one pair (e.g. the same two variants on two sets of worlds) pools the
pairs' runs into one sample of worlds.

A and B are two finished campaigns (``runs/*.npz``) flown over the same worlds
(the same scenario seed and runs): run r of either shares its true initial state
and noises. Their straight runs may differ (a change of estimator or planning set
also changes the straight policy's flights), so both policies of both campaigns
are resampled together, the same run indices for all four
(:func:`sqp_tan.campaign.intervals.paired_interval`: ``scipy.stats.bootstrap``,
``paired=True``, BCa, a seeded generator). Reported, each as B - A with its 95 %
interval: the fisher/straight ratio of the time-averaged and of the final RMSE_h
(as in ``summary.json``), each policy's time-averaged RMSE_h, and each policy's
pooled NEES/2.
"""

from __future__ import annotations

import argparse
import glob
import os

import numpy as np

from sqp_tan.campaign.intervals import (
    paired_interval,
    pooled_mean,
    ratio_of_final_rmse,
    ratio_of_time_avg_rmse,
    time_avg_rmse,
)
from sqp_tan.campaign.summary import load_runs


def per_run(folder: str) -> dict[str, dict[int, tuple[np.ndarray, ...]]]:
    """Per policy and run index: (horizontal squared error, NEES/2), each (T+1,), and
    the true initial state (what identifies the run's world)."""
    runs = load_runs(sorted(glob.glob(os.path.join(folder, "runs", "*.npz"))))
    if not runs:
        raise SystemExit(f"no run files under {folder}/runs")
    return {p: {r.run_index: (r.error[:, 0] ** 2 + r.error[:, 1] ** 2, np.asarray(r.nees),
                              np.asarray(r.x_true[0]))
                for r in rr} for p, rr in runs.items()}


def ratios(fisher: np.ndarray, straight: np.ndarray) -> np.ndarray:
    """fisher/straight ratios (time-averaged RMSE_h, final RMSE_h) of (runs, T+1) errors."""
    return np.array([ratio_of_time_avg_rmse(fisher.T, straight.T),
                     ratio_of_final_rmse(fisher.T, straight.T)])


def pooled(campaigns: list[dict]) -> dict:
    """Several campaigns' runs as one: run ``r`` of the ``j``-th becomes ``(j, r)``."""
    out: dict = {}
    for j, c in enumerate(campaigns):
        for p, runs in c.items():
            out.setdefault(p, {}).update({(j, r): v for r, v in runs.items()})
    return out


def _diff(stat):
    """``stat(B...) - stat(A...)`` of a statistic of ``n`` samples (A's first)."""
    def d(*xs, axis=-1):
        n = len(xs) // 2
        return stat(*xs[n:], axis=axis) - stat(*xs[:n], axis=axis)
    return d


def rows(A, B, *, n_resamples: int, seed: int):
    """The table's rows: (name, A, B, B - A, (low, high))."""
    idx = sorted(set(A["fisher"]) & set(A["straight"]) & set(B["fisher"]) & set(B["straight"]))
    if len(idx) < 3:
        raise SystemExit(f"the campaigns share {len(idx)} paired runs; 3 or more needed")

    def stack(c, p, j):
        return np.stack([c[p][i][j] for i in idx])                 # (K, T+1)

    if not all(np.array_equal(stack(A, p, 2), stack(B, p, 2)) for p in ("fisher", "straight")):
        raise SystemExit("the true initial states differ: the campaigns did not fly the "
                         "same worlds (same seed and runs needed)")

    fa, sa, fb, sb = (stack(c, p, 0) for c, p in ((A, "fisher"), (A, "straight"),
                                                 (B, "fisher"), (B, "straight")))
    kw = dict(n_resamples=n_resamples, seed=seed)
    out = []
    for name, stat, xa, xb in (
            ("fisher/straight time-avg RMSE_h", ratio_of_time_avg_rmse, (fa, sa), (fb, sb)),
            ("fisher/straight final RMSE_h", ratio_of_final_rmse, (fa, sa), (fb, sb)),
            ("fisher time-avg RMSE_h (m)", time_avg_rmse, (fa,), (fb,)),
            ("straight time-avg RMSE_h (m)", time_avg_rmse, (sa,), (sb,))):
        a = float(stat(*(x.T for x in xa)))
        b = float(stat(*(x.T for x in xb)))
        out.append((name, a, b, b - a, paired_interval(_diff(stat), (*xa, *xb), **kw)))
    for p in ("fisher", "straight"):
        na, nb = stack(A, p, 1), stack(B, p, 1)
        if np.all(np.isfinite(na)) and np.all(np.isfinite(nb)):
            a, b = float(pooled_mean(na.T)), float(pooled_mean(nb.T))
            out.append((f"{p} pooled NEES/2", a, b, b - a,
                        paired_interval(_diff(pooled_mean), (na, nb), **kw)))
    return len(idx), out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", metavar="A B", help="campaign folders, in pairs")
    ap.add_argument("--resamples", type=int, default=9999)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if len(args.folders) % 2:
        ap.error("give the campaign folders in pairs: A B [A2 B2 ...]")
    pairs = list(zip(args.folders[::2], args.folders[1::2], strict=True))
    A, B = pooled([per_run(a) for a, _ in pairs]), pooled([per_run(b) for _, b in pairs])
    n, table = rows(A, B, n_resamples=args.resamples, seed=args.seed)
    print(f"{n} paired runs; A = {' + '.join(a for a, _ in pairs)}, "
          f"B = {' + '.join(b for _, b in pairs)}")
    print("| statistic | A | B | B - A [95 %] |")
    print("|---|---|---|---|")
    for name, a, b, d, (lo, hi) in table:
        ivl = (f"[{lo:+.3f}, {hi:+.3f}]" if np.isfinite(lo) and np.isfinite(hi)
               else "(no interval: identical samples)")
        print(f"| {name} | {a:.3f} | {b:.3f} | {d:+.3f} {ivl} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
