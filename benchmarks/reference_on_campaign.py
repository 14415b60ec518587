"""The exact reference on a campaign's own flights: the converged-filter line re-measured.

Every run of a finished campaign is filtered again by the exact reference (the
unregularised marginalised filter at ``--n`` particles,
:func:`sqp_tan.loop.fixed_flight.reference_estimate`) on its recorded controls and
readings, with the run's converged-filter stream. Printed per policy: the RMSE_h of
the campaign's own estimator, of the reference, their ratio, the Monte Carlo PCRB_h
and the reference over the PCRB (time-averaged and final), and the fisher/straight
ratio as the reference would estimate the same flights, with its paired interval.

    python benchmarks/reference_on_campaign.py CAMPAIGN_DIR [--n 100000] [--jobs 2]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from sqp_tan.campaign.intervals import (
    interval_record,
    paired_interval,
    ratio_of_final_rmse,
    ratio_of_time_avg_rmse,
)
from sqp_tan.campaign.scenario import load_scenario
from sqp_tan.loop.fixed_flight import converged_stream, reference_estimate


def reference_sq(sc, path, n: int):
    """(policy, run index, own squared error (T+1,), reference's (T+1,))."""
    from sqp_tan.loop.record import RunResult

    run = RunResult.load(path)
    res = reference_estimate(sc, run.u, run.z[1:], z0=float(run.z[0]), n_particles=n,
                             rng=converged_stream(sc.seed, run.run_index))
    e_ref = res.mean - np.asarray(run.x_true)
    e_own = np.asarray(run.error)
    return (run.policy, run.run_index, e_own[:, 0] ** 2 + e_own[:, 1] ** 2,
            e_ref[:, 0] ** 2 + e_ref[:, 1] ** 2)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("campaign", type=Path)
    p.add_argument("--n", type=int, default=100_000)
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    sc = load_scenario(args.campaign / "summary.json")
    files = sorted((args.campaign / "runs").glob("*.npz"))
    done = Parallel(n_jobs=args.jobs)(delayed(reference_sq)(sc, f, args.n) for f in files)
    summary = json.loads((args.campaign / "summary.json").read_text())
    by = {}
    for policy, r, own, ref in sorted(done, key=lambda t: (t[0], t[1])):
        by.setdefault(policy, {})[r] = (own, ref)
    print(f"{args.campaign}: {len(files)} runs, reference N = {args.n}")
    print("| policy | own RMSE_h avg / final (m) | reference (m) | own / reference | "
          "PCRB_h avg / final (m) | reference / PCRB |")
    print("|---|---|---|---|---|---|")
    for policy, runs in by.items():
        own = np.stack([v[0] for v in runs.values()])
        ref = np.stack([v[1] for v in runs.values()])
        ro, rr = np.sqrt(own.mean(0)), np.sqrt(ref.mean(0))
        pcrb = np.asarray(summary["policies"][policy]["pcrb_mc_std"]["horizontal"], float)
        cells = f"{ro.mean():.1f} / {ro[-1]:.1f} | {rr.mean():.1f} / {rr[-1]:.1f} | " \
                f"{ro.mean() / rr.mean():.3f} / {ro[-1] / rr[-1]:.3f}"
        if pcrb.size == rr.size:
            cells += f" | {pcrb.mean():.1f} / {pcrb[-1]:.1f} | " \
                     f"{rr.mean() / pcrb.mean():.2f} / {rr[-1] / pcrb[-1]:.2f}"
        else:
            cells += " | - | -"
        print(f"| {policy} | {cells} |")
    if {"fisher", "straight"} <= set(by):
        idx = sorted(set(by["fisher"]) & set(by["straight"]))
        for label, j in (("own estimator", 0), ("reference", 1)):
            f = np.stack([by["fisher"][i][j] for i in idx])
            s = np.stack([by["straight"][i][j] for i in idx])
            cells = []
            for stat in (ratio_of_time_avg_rmse, ratio_of_final_rmse):
                lo, hi = interval_record(paired_interval(stat, (f, s))) or (np.nan, np.nan)
                cells.append(f"{float(stat(f.T, s.T)):.3f} [{lo:.3f}, {hi:.3f}]")
            print(f"fisher/straight, {label}: {cells[0]} time-avg, {cells[1]} final")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
