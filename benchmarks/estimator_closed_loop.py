"""Estimator variants in the closed loop: campaigns of each variant on the same worlds.

Each variant (estimator, planning-set rule, bandwidth scale) flies the paper
scenario (and, with ``--maps jacksboro``, the Jacksboro DEM at R = 49) on the
sets of worlds given by ``--seeds``; every campaign is resumable. Compare two
variants with ``benchmarks/paired_campaigns.py A B`` (a paired bootstrap over
the worlds, both policies of both campaigns resampled together).

    python benchmarks/estimator_closed_loop.py OUT --variants pf mpf --seeds 0 1 --jobs 2
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario

#: name -> scenario keys of the variant
VARIANTS = {
    "pf": dict(estimator="pf", bandwidth_scale=1.0),
    "pf-mlr": dict(estimator="pf", planning_set="most_likely_resampled", bandwidth_scale=1.0),
    "pf-sys": dict(estimator="pf", planning_set="systematic", bandwidth_scale=1.0),
    "pf-bw05": dict(estimator="pf", bandwidth_scale=0.5),
    "pf-sys-bw05": dict(estimator="pf", planning_set="systematic", bandwidth_scale=0.5),
    "pf-mlr-bw05": dict(estimator="pf", planning_set="most_likely_resampled",
                        bandwidth_scale=0.5),
    "mpf": dict(estimator="mpf", bandwidth_scale=1.0),
    "mpf-bw05": dict(estimator="mpf", bandwidth_scale=0.5),
}


def scenario(map_name: str, seed: int, runs: int | None) -> Scenario:
    """The study's scenario on one map and set of worlds."""
    if map_name == "paper":
        return Scenario.paper(seed=seed, **({"runs": runs} if runs else {}))
    if map_name == "jacksboro":
        sc = Scenario.paper(terrain="jacksboro", R=49.0, seed=seed, runs=runs or 20)
        return sc.placed_on(sc.terrain_model())
    raise SystemExit(f"unknown map {map_name!r}: paper or jacksboro")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--maps", nargs="+", default=["paper"])
    p.add_argument("--seeds", nargs="+", type=int, default=[0])
    p.add_argument("--runs", type=int, default=None)
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    for map_name in args.maps:
        for seed in args.seeds:
            for v in args.variants:
                sc = scenario(map_name, seed, args.runs).replace(**VARIANTS[v])
                folder = args.out / f"{map_name}_s{seed}" / v
                t0, c0 = time.time(), time.process_time()
                res = run_campaign(sc, ("fisher", "straight"), folder, jobs=args.jobs,
                                   progress=False)
                c = res.summary["comparison"]
                print(f"{map_name} seed {seed} {v}: {res.computed} computed, "
                      f"{time.time() - t0:.0f} s wall, {time.process_time() - c0:.0f} s CPU "
                      f"(this process); fisher/straight {c['rmse_horizontal_time_avg']:.3f} "
                      f"{c['intervals']['rmse_horizontal_time_avg']} / "
                      f"{c['rmse_horizontal_final']:.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
