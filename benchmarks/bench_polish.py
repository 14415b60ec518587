"""Benchmark: ``solve_scp(..., polish="ipopt")`` on paper-size first solves.

Run:  python benchmarks/bench_polish.py [--seeds 0 1 2] [--beta 1e-3 1e-2]

Instances: ``P_CF^0`` at paper size (``N = 10^4`` prior particles weighted by
``Z_0``, the ``N_s = 100`` most likely, ``T = 20``; ``bench_scp.first_step_instance``)
on the default map and on the Jacksboro DEM (a :class:`~sqp_tan.world.dem.GridTerrain`,
start and target placed from its extent), for each beta and seed. For each:
the SCP alone (default options) and with the IPOPT polish: costs, which answer
was kept, IPOPT's iterations and the wall times (the polish time includes the
CasADi build on the first instance of a shape). Needs the ``[compare]`` extra.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
import warnings

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from bench_scp import first_step_instance  # noqa: E402

from sqp_tan import Scenario  # noqa: E402
from sqp_tan.planning.scp import solve_scp  # noqa: E402


def scenarios(beta: float) -> dict:
    jack = Scenario.default(terrain="jacksboro", R=49.0, T=20, N=10_000, Ns=100, beta=beta)
    return {"default": Scenario.default(T=20, N=10_000, Ns=100, beta=beta),
            "jacksboro": jack.placed_on(jack.terrain_model())}


def main(argv=None) -> list:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--beta", type=float, nargs="+", default=[1e-3, 1e-2])
    args = ap.parse_args(argv)
    print(f"{platform.machine()}, {os.cpu_count()} cores, load "
          f"{', '.join(f'{v:.1f}' for v in os.getloadavg())} (loaded machine)\n")
    print("| map | beta | seed | SCP status | SCP nit | SCP cost | IPOPT cost | IPOPT nit | "
          "kept | rel. gain | SCP s | polish s |")
    print("|---|---:|---:|---|---:|---:|---:|---:|---|---:|---:|---:|")
    rows = []
    for beta in args.beta:
        for name, sc in scenarios(beta).items():
            for seed in args.seeds:
                ocp = first_step_instance(sc, seed)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    t0 = time.perf_counter()
                    res = solve_scp(ocp, polish="ipopt")
                    wall = time.perf_counter() - t0
                p = res.polish
                gain = (p["scp_cost"] - res.cost) / abs(p["scp_cost"])
                rows.append(dict(map=name, beta=beta, seed=seed, **p))
                print(f"| {name} | {beta:g} | {seed} | {res.status} | {res.nit} | "
                      f"{p['scp_cost']:.10g} | {p['ipopt_cost']:.10g} | {p['ipopt_nit']} | "
                      f"{p['kept']} | {gain:.2e} | {wall - p['time_s']:.2f} | "
                      f"{p['time_s']:.2f} |", flush=True)
    return rows


if __name__ == "__main__":
    main()
