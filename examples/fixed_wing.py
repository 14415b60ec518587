"""A nonlinear fixed-wing aircraft flown end to end: fisher against straight on two maps.

The aircraft (``dynamics = "fixed-wing"``, :mod:`sqp_tan.world.fixed_wing`) has the
state (x1, x2, x3, airspeed V, heading psi, flight-path angle gamma) and flies
the acceleration, turn and climb commands that the planner chooses. It is written
once as a CasADi function (:class:`sqp_tan.SymbolicDynamics`), which derives every
derivative the filter, the PCRB and the SCP need. The script runs paired campaigns
of the fisher and straight policies on the default map and on the Jacksboro DEM,
writes each campaign's figures into its folder and prints the fisher / straight
ratio of the time-averaged horizontal RMSE with its paired 95% BCa interval (from
``summary.json``).

    python examples/fixed_wing.py [--quick | --full] [--runs R] [--out DIR] [--jobs J]

Sizes: ``--quick`` (T = 6, N = 400, Ns = 8, 3 runs: the size the tests run), the
default (T = 20, N = 1000, Ns = 20, 6 runs) and ``--full`` (T = 20, N = 2000,
Ns = 50, 20 runs).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from sqp_tan.campaign.plots import save_campaign_figures
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import load_runs
from sqp_tan.loop.provenance import scenario_terrain
from sqp_tan.world.fixed_wing import fixed_wing_prior

SIZES = {"quick": dict(T=6, N=400, Ns=8, runs=3),
         "default": dict(T=20, N=1000, Ns=20, runs=6),
         "full": dict(T=20, N=2000, Ns=50, runs=20)}
#: cruise airspeed (m/s) on each map: the target lies this far ahead after T dt
SPEED = {"default": 50.0, "jacksboro": 80.0}


def template_scenario(map_name: str, size: str = "default", runs: int | None = None
                      ) -> Scenario:
    """The aircraft's scenario on ``map_name`` (``"default"`` or ``"jacksboro"``).

    The prior is :func:`~sqp_tan.world.fixed_wing.fixed_wing_prior` (300 m, 20 m,
    2 m/s, 3 degrees of heading, 1 of flight-path angle); the target is straight
    ahead at the cruise speed of :data:`SPEED`. On Jacksboro the start is placed
    from the map (10 % in from the west edge, 500 m above the highest point) and the
    altimeter is the 7 m one of ``examples/jacksboro_flight.py``.
    """
    kw = dict(SIZES[size])
    if runs is not None:
        kw["runs"] = runs
    span = SPEED[map_name] * 10.0 * kw["T"]
    common = dict(dynamics="fixed-wing", P0=fixed_wing_prior(), dt=10.0, **kw)
    if map_name == "default":
        return Scenario.default(**common, target_xy=(span, 0.0))
    sc = Scenario.default(terrain="jacksboro", R=49.0, **common)
    x0, x1, y0, y1 = sc.terrain_model().extent
    start = (x0 + 0.1 * (x1 - x0), 0.5 * (y0 + y1))
    sc = sc.replace(start=start, target_xy=(start[0] + span, start[1]))
    return sc.placed_on(sc.terrain_model())


def study(sc: Scenario, out: Path, jobs: int = 1) -> dict:
    """Run (or resume) one campaign, write its figures, return its summary."""
    res = run_campaign(sc, ("fisher", "straight"), out, jobs=jobs)
    runs = load_runs(f for files in res.run_files.values() for f in files)
    save_campaign_figures(out, res.summary, runs, scenario_terrain(sc))
    return res.summary


def ratio_line(map_name: str, summary: dict) -> str:
    """The headline of one campaign: RMSEs and the ratio with its interval."""
    pol = summary["policies"]
    comp = summary["comparison"]
    ci = comp["intervals"]["rmse_horizontal_time_avg"]
    band = f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "n/a (fewer than 3 runs)"
    return (f"{map_name:>9}: time-averaged horizontal RMSE fisher "
            f"{pol['fisher']['rmse_horizontal_time_avg']:.1f} m, straight "
            f"{pol['straight']['rmse_horizontal_time_avg']:.1f} m; ratio "
            f"{comp['rmse_horizontal_time_avg']:.2f}, 95% BCa {band} over "
            f"{comp['intervals']['pairs']} paired runs")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    size = ap.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="the tests' size (seconds)")
    size.add_argument("--full", action="store_true", help="20 runs at N = 2000, Ns = 50")
    ap.add_argument("--runs", type=int, default=None, help="paired runs per map")
    ap.add_argument("--maps", nargs="+", default=["default", "jacksboro"],
                    choices=sorted(SPEED), help="maps to fly")
    ap.add_argument("--out", default="fixed_wing_out", help="output directory")
    ap.add_argument("--jobs", type=int, default=1, help="parallel processes (-1: all)")
    args = ap.parse_args(argv)
    size_name = "quick" if args.quick else ("full" if args.full else "default")
    for map_name in args.maps:
        sc = template_scenario(map_name, size_name, args.runs)
        summary = study(sc, Path(args.out) / map_name, args.jobs)
        print(ratio_line(map_name, summary))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
