"""Benchmark: a model derived by SymbolicDynamics against the hand-written one.

Run:  python benchmarks/bench_symbolic.py [--repeats 5] [--ns 100] [--T 20]

Two tables, numbers to docs/performance.md:

1. one call of each protocol method on ``Ns`` particles: the hand-written
   :class:`~sqp_tan.world.dynamics.DragDoubleIntegrator` and the same step written once
   for :class:`~sqp_tan.world.symbolic.SymbolicDynamics` (backends ``compiled`` and
   ``casadi``), and the fixed-wing aircraft (compiled);
2. the per-iteration cost of the SCP on ``P_CF^0`` of the default scenario
   (``Ns`` particles from the prior, horizon ``T``, beta = 1e-2, fisher model
   ``hessian``): one evaluation with derivatives (what an SCP iteration calls per
   trial point) and a whole ``solve_scp`` divided by its iterations, for the
   double integrator (hand-written and derived: both take the compiled kernel),
   the drag model (hand-written and derived: both the NumPy reference path) and the
   fixed-wing aircraft.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import casadi as ca
import numpy as np

from sqp_tan import Altimeter, ParticleOCP, Scenario
from sqp_tan.planning.options import SCPOptions
from sqp_tan.planning.scp import solve_scp
from sqp_tan.world.dynamics import DoubleIntegrator, DragDoubleIntegrator
from sqp_tan.world.fixed_wing import FixedWing, fixed_wing_noise_cov, fixed_wing_prior
from sqp_tan.world.symbolic import SymbolicDynamics

METHODS = ("step", "jac_x", "jac_u", "jac_x_dx", "jac_x_du")


def drag_step(dt: float, c: float):
    """The drag model's step, written once with CasADi."""
    def f(x, u):
        v = x[3:]
        acc = u - c * ca.norm_2(v) * v
        return ca.vertcat(x[:3] + dt * v + 0.5 * dt**2 * acc, v + dt * acc)
    return f


def best_of(fun, repeats: int) -> float:
    """Smallest wall time of ``repeats`` calls (s)."""
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        fun()
        best = min(best, time.perf_counter() - t0)
    return best


def method_table(ns: int, repeats: int) -> None:
    sc = Scenario.default(dynamics="drag")
    rng = np.random.default_rng(0)
    X = sc.m0 + rng.standard_normal((ns, 6)) * np.sqrt(np.diag(sc.P0))
    u = rng.standard_normal(3)
    models = {
        "drag, hand-written": DragDoubleIntegrator(sc.dt, sc.Q, drag=sc.world.drag),
        "drag, derived (compiled)": SymbolicDynamics(drag_step(sc.dt, sc.world.drag), 6, 3,
                                                     sc.dt, sc.Q, backend="compiled"),
        "drag, derived (casadi map)": SymbolicDynamics(drag_step(sc.dt, sc.world.drag), 6, 3,
                                                       sc.dt, sc.Q, backend="casadi"),
        "fixed-wing (compiled)": FixedWing(sc.dt, fixed_wing_noise_cov(sc.dt, 0.03)),
    }
    Xfw = np.array(FixedWing.typical_state[0]) + rng.standard_normal((ns, 6)) * 0.01
    print(f"\n### One call on Ns = {ns} particles (microseconds, best of {repeats})\n")
    print("| model | " + " | ".join(METHODS) + " |")
    print("|---|" + "---:|" * len(METHODS))
    for name, dyn in models.items():
        xs = Xfw if name.startswith("fixed") else X
        cells = [f"{1e6 * best_of(lambda m=m, d=dyn, s=xs: getattr(d, m)(s, u), repeats):.0f}"
                 for m in METHODS]
        print(f"| {name} | " + " | ".join(cells) + " |")


def ocp_for(sc: Scenario, dyn, ns: int, T: int, seed: int = 1) -> ParticleOCP:
    rng = np.random.default_rng(seed)
    parts = sc.m0 + rng.standard_normal((ns, 6)) * np.sqrt(np.diag(sc.P0))
    noise = dyn.sample_noise(rng, (T, ns))
    return ParticleOCP(sc.costs, parts, np.full(ns, 1.0 / ns), noise, sc.P0, dynamics=dyn,
                       measurement=Altimeter(sc.terrain_model(), sc.R))


def scp_table(ns: int, T: int, repeats: int) -> None:
    base = Scenario.default(T=T, Ns=ns, beta=1e-2)
    drag = base.replace(dynamics="drag")
    fw = base.replace(dynamics="fixed-wing", P0=fixed_wing_prior())
    cases = {
        "double integrator, hand-written": (base, DoubleIntegrator(base.dt, base.Q)),
        "double integrator, derived (RK4)": (base, SymbolicDynamics(
            lambda x, u: ca.vertcat(x[3:], u), 6, 3, base.dt, base.Q, time="continuous")),
        "drag, hand-written": (drag, drag.dynamics_model()),
        "drag, derived": (drag, SymbolicDynamics(drag_step(drag.dt, drag.world.drag), 6, 3,
                                                 drag.dt, drag.Q)),
        "fixed-wing, derived": (fw, fw.dynamics_model()),
    }
    opts = SCPOptions(fisher_model="hessian")
    print(f"\n### SCP on P_CF^0, Ns = {ns}, T = {T} (milliseconds, best of {repeats})\n")
    print("| model | backend | evaluation with derivatives | SCP iterations | "
          "SCP time / iteration |")
    print("|---|---|---:|---:|---:|")
    for name, (sc, dyn) in cases.items():
        ocp = ocp_for(sc, dyn, ns, T)
        u0 = ocp.straight_guidance()

        def evaluate(ocp=ocp, u0=u0):
            ocp._cache = None
            ocp.evaluate(u0 + 1e-3, derivatives=True)

        t_ev = best_of(evaluate, repeats)
        nit, t_it = 0, np.inf
        for _ in range(max(1, repeats // 2)):
            ocp = ocp_for(sc, dyn, ns, T)
            t0 = time.perf_counter()
            res = solve_scp(ocp, u0, options=opts)
            dt = time.perf_counter() - t0
            nit = int(res.nit)
            t_it = min(t_it, dt / max(nit, 1))
        print(f"| {name} | {ocp.backend} | {1e3 * t_ev:.1f} | {nit} | {1e3 * t_it:.1f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--ns", type=int, default=100)
    ap.add_argument("--T", type=int, default=20)
    args = ap.parse_args(argv)
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"Python {platform.python_version()}, CasADi {ca.__version__}")
    method_table(args.ns, args.repeats)
    scp_table(args.ns, args.T, args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
