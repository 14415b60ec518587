"""The paper's study: T=20, dt=10 s, N=10^4 particles, Ns=100, 50 paired runs.

``Scenario.paper()`` is long on a laptop (hundreds of SCP solves with 100
particles per run): by default this script flies a reduced version (4 runs,
N=2000, Ns=50) that shows the same effect; ``--full`` flies the paper's size,
ideally with ``--jobs -1`` or on a Dask cluster (``--dask tcp://host:8786``).
An interrupted run resumes where it stopped.

    python examples/paper_study.py [--full] [--out DIR] [--jobs J] [--dask ADDRESS]
"""

from __future__ import annotations

import argparse

from sqp_tan.campaign.plots import save_campaign_figures
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import load_runs
from sqp_tan.loop.provenance import scenario_terrain


def template_scenario(full: bool = False) -> Scenario:
    """The paper's scenario, or a reduced one that runs in about a minute."""
    if full:
        return Scenario.paper()
    return Scenario.paper(runs=4, N=2000, Ns=50)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="the paper's size (50 runs, N=10^4)")
    ap.add_argument("--out", default="paper_study_out", help="output directory")
    ap.add_argument("--jobs", type=int, default=1, help="parallel processes (-1: all)")
    ap.add_argument("--dask", default=None, help="Dask scheduler address")
    args = ap.parse_args(argv)
    sc = template_scenario(args.full)
    res = run_campaign(sc, ("fisher", "straight"), args.out, jobs=args.jobs,
                       dask_address=args.dask)
    runs = load_runs(f for files in res.run_files.values() for f in files)
    save_campaign_figures(args.out, res.summary, runs, scenario_terrain(sc))
    for name, p in res.summary["policies"].items():
        print(f"{name:>9}: final RMSE x1 {p['rmse']['x1'][-1]:6.1f} m, "
              f"x2 {p['rmse']['x2'][-1]:6.1f} m; filter-conditioned bound x1 "
              f"{p['pcrb_std']['x1'][-1]:6.1f} m")
    print(f"figures and summary.json in {args.out}/")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
