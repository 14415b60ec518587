"""Default study: paired runs of the fisher and straight policies on the embedded map.

The same campaign as ``sqp-tan run`` with no options, written with the Python
API. Small by default (Scenario.default(): 4 paired runs, N=2000, Ns=50, T=20,
seconds on a laptop); ``--full`` flies 50 runs.

    python examples/default_study.py [--full] [--out DIR] [--jobs J]
"""

from __future__ import annotations

import argparse

from sqp_tan.campaign.plots import save_campaign_figures
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import load_runs
from sqp_tan.loop.provenance import scenario_terrain


def template_scenario(full: bool = False) -> Scenario:
    """The embedded default scenario (50 runs with ``full``)."""
    sc = Scenario.default()
    return sc.replace(runs=50) if full else sc


def study(sc: Scenario, out: str, jobs: int = 1):
    """Run (or resume) the campaign, write the figures and return the summary."""
    res = run_campaign(sc, ("fisher", "straight"), out, jobs=jobs)
    runs = load_runs(f for files in res.run_files.values() for f in files)
    save_campaign_figures(out, res.summary, runs, scenario_terrain(sc))
    return res.summary


def report(summary: dict) -> None:
    """Print the headline numbers of a summary."""
    for name, p in summary["policies"].items():
        print(f"{name:>9}: horizontal RMSE {p['rmse_horizontal_time_avg']:7.1f} m "
              f"(time-avg), {p['rmse_horizontal_final']:7.1f} m (final); target miss "
              f"{p['target_miss_m']['mean']:6.1f} m; NEES run-median "
              f"{p['nees']['median_of_run_medians']:.2f}")
    if "comparison" in summary:
        print(f"fisher/straight time-averaged RMSE ratio: "
              f"{summary['comparison']['rmse_horizontal_time_avg']:.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="50 runs instead of 4")
    ap.add_argument("--out", default="default_study_out", help="output directory")
    ap.add_argument("--jobs", type=int, default=1, help="parallel processes (-1: all)")
    args = ap.parse_args(argv)
    report(study(template_scenario(args.full), args.out, args.jobs))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
