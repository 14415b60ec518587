"""Bias of the planner's particle set against the filter's weighted mean.

Run from the repository root::

    python benchmarks/bench_planning_set.py [--runs 20] [--n 10000] [--ns 100]
        [--draws 20] [--maps default eggcrate] [--estimator pf]

The flights of benchmarks/bench_reference.py (the default map's hill detour, the
periodic "eggcrate" map, and with ``default-straight`` the default map flown
straight east over flat land, zero controls). The estimator (default options) runs on each flight;
after every update k = 1..T its planning set of ``--ns`` particles is taken under
each rule (:mod:`sqp_tan.estimation.planning_set`), and compared with the cloud
it comes from: the offset of the set's weighted mean from the cloud's weighted
mean, in the cloud's posterior sd (Mahalanobis, horizontal position), and the
ratio of the set's horizontal spread to the cloud's (``sqrt`` of the ratio of
the traces of the covariances). Every rule is drawn ``--draws`` times per
step with its own seeded generator (the most-likely rule is random only in its
tie-breaking, i.e. after a resampling): "bias" is the offset of the mean of the
draws' means (what is left of the offset after averaging out the sampling
noise), "per draw" the median offset of one draw (sampling noise plus bias).
Steps are split by whether the update resampled.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from bench_reference import flights  # noqa: E402

from sqp_tan.estimation.estimators import make_estimator  # noqa: E402
from sqp_tan.world.measurement import Altimeter  # noqa: E402

RULES = ("most_likely", "systematic", "most_likely_resampled")


def offsets(est, ns, rule, rng, draws):
    """(bias sd, median per-draw sd, median spread ratio) of one rule on the cloud now."""
    m, C = est.mean()[:2], est.cov()[:2, :2]
    Ci = np.linalg.inv(C)
    means, per, spread = [], [], []
    for _ in range(draws):
        x, w = est.planning_set(ns, rng, rule)
        ms = w @ x[:, :2]
        d = x[:, :2] - ms
        Cs = (d.T * w) @ d
        means.append(ms)
        per.append(float(np.sqrt((ms - m) @ Ci @ (ms - m))))
        spread.append(float(np.sqrt(np.trace(Cs) / np.trace(C))))
    mb = np.mean(means, axis=0) - m
    return float(np.sqrt(mb @ Ci @ mb)), float(np.median(per)), float(np.median(spread))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=20)
    ap.add_argument("--n", type=int, default=10_000)
    ap.add_argument("--ns", type=int, default=100)
    ap.add_argument("--draws", type=int, default=20)
    ap.add_argument("--maps", nargs="+", default=["default", "eggcrate"])
    ap.add_argument("--estimator", default="pf")
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    print("| map | rule | steps | resampled | bias sd median / p90 / max | per draw sd "
          "median | spread ratio median / min |\n|---|---|---|---|---|---|---|")
    for m in args.maps:
        sc, u, fl = flights(m, args.runs)
        rec = {(rule, res): [] for rule in RULES for res in (False, True)}
        for r, (_, z) in enumerate(fl):
            est = make_estimator(sc, sc.dynamics_model(), Altimeter(sc.terrain_model(), sc.R),
                                 np.random.default_rng([1, r]), name=args.estimator,
                                 n_particles=args.n)
            est.initialize(np.asarray(sc.m0), np.asarray(sc.P0))
            est.update(z[0])
            for k in range(1, sc.T + 1):
                est.predict(u[k - 1])
                info = est.update(z[k])
                for j, rule in enumerate(RULES):
                    rng = np.random.default_rng([2, r, k, j])
                    rec[(rule, info.resampled)].append(
                        offsets(est, args.ns, rule, rng, args.draws))
        total = sum(len(v) for v in rec.values()) // len(RULES)
        for res in (False, True):
            for rule in RULES:
                a = np.array(rec[(rule, res)])
                if not a.size:
                    continue
                print(f"| {m} | {rule} | {a.shape[0]} of {total} | {'yes' if res else 'no'} | "
                      f"{np.median(a[:, 0]):.3f} / {np.quantile(a[:, 0], 0.9):.3f} / "
                      f"{a[:, 0].max():.3f} | {np.median(a[:, 1]):.3f} | "
                      f"{np.median(a[:, 2]):.2f} / {a[:, 2].min():.2f} |", flush=True)


if __name__ == "__main__":
    main()
