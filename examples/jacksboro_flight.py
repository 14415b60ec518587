"""Terrain-aided navigation over a real elevation model (the bundled Jacksboro DEM).

A 30 km x 32 km map in metres with a 7 m altimeter (R = 49 m^2). The start and
target are placed from the map's extent (``Scenario.placed_on``: 10 % in from the
west and east edges on the middle row, 500 m above the highest point). Small
by default (2 paired runs, N=2000); ``--full`` flies 50.

    python examples/jacksboro_flight.py [--full] [--out DIR] [--jobs J]
"""

from __future__ import annotations

import argparse

from sqp_tan.campaign.plots import save_campaign_figures
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import load_runs


def template_scenario(full: bool = False) -> Scenario:
    """Jacksboro DEM, 7 m altimeter noise, start/target placed from the extent."""
    sc = Scenario.default(terrain="jacksboro", R=49.0, runs=50 if full else 2)
    return sc.placed_on(sc.terrain_model())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--full", action="store_true", help="50 paired runs instead of 2")
    ap.add_argument("--out", default="jacksboro_out", help="output directory")
    ap.add_argument("--jobs", type=int, default=1, help="parallel processes (-1: all)")
    args = ap.parse_args(argv)
    sc = template_scenario(args.full)
    res = run_campaign(sc, ("fisher", "straight"), args.out, jobs=args.jobs)
    runs = load_runs(f for files in res.run_files.values() for f in files)
    save_campaign_figures(args.out, res.summary, runs, sc.terrain_model())
    for name, p in res.summary["policies"].items():
        ev = p["events"]
        print(f"{name:>9}: horizontal RMSE {p['rmse_horizontal_time_avg']:6.1f} m (time-avg), "
              f"{p['rmse_horizontal_final']:6.1f} m (final); NEES run-median "
              f"{p['nees']['median_of_run_medians']:.2f}; tempered updates "
              f"{ev['filter_tempered']}, collapses {ev['filter_collapse_detected']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
