"""Benchmark: the particle-OCP evaluation backends, and the compile time of the kernel.

Run:  python benchmarks/bench_kernel.py [--repeats 200] [--compile]

Instance: the first receding step of the paper-size scenario (``bench_scp``'s
``first_step_instance``: N = 10^4, N_s = 100, T = 20, beta = 1e-2) on the default
map, at the straight nominal plus small seeded perturbations (every timed call
sees a new ``u``, so no cache is hit). For each ``ParticleOCP`` backend
(``reference``: forward mode, ``numpy``: the adjoint, ``numba``: the compiled
kernel) it prints the median process CPU time of ``evaluate(u, False)``,
``evaluate(u, True)`` and ``evaluate(u, True)`` followed by ``fisher_hessian(u)``,
and the split of the compiled path (particle propagation, terrain, kernel).

``--compile`` also times, in fresh processes, the first evaluation with an empty
numba cache (``NUMBA_CACHE_DIR`` set to a new folder: the compile) and a second
process on that cache.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_scp import first_step_instance  # noqa: E402

from sqp_tan import ParticleOCP, Scenario  # noqa: E402
from sqp_tan.estimation.fisher import propagate_particles  # noqa: E402


def cpu_median(fn, repeats: int) -> float:
    """Median process CPU time of ``fn()`` in ms."""
    ts = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        ts.append(time.process_time() - t)
    return 1e3 * float(np.median(ts))


def backend_rows(base: ParticleOCP, repeats: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    u0 = base.straight_guidance()
    us = u0 + 0.05 * rng.standard_normal((3 * repeats + 10,) + u0.shape)
    print("| backend | evaluate(u, False) ms | evaluate(u, True) ms | + fisher_hessian ms |")
    print("|---|---|---|---|")
    for backend in ("reference", "numpy", "numba"):
        ocp = ParticleOCP(base.costs, base.particles, base.weights, base.noise, base.P_l,
                          dynamics=base.dynamics, measurement=base.measurement,
                          backend=backend)
        it = iter(us)
        ocp.fisher_hessian(next(it))                     # warm-up (and the compile)

        def both(ocp=ocp, it=it):
            u = next(it)
            ocp.evaluate(u, True)
            ocp.fisher_hessian(u)
        a = cpu_median(lambda o=ocp, i=it: o.evaluate(next(i), False), repeats)
        b = cpu_median(lambda o=ocp, i=it: o.evaluate(next(i), True), repeats)
        c = cpu_median(both, max(repeats // 4, 5))
        print(f"| {backend} | {a:.3f} | {b:.3f} | {c:.3f} |", flush=True)


def split_rows(ocp: ParticleOCP, repeats: int) -> None:
    from sqp_tan import _ocp_kernel as K

    u = ocp.straight_guidance()
    X, _ = propagate_particles(ocp.dynamics, ocp.particles, ocp.noise, u,
                               sensitivities=False)
    pos = X[1:, :, :2]
    ter = ocp.measurement.terrain
    _, g, hess = ter.evaluate(pos, order=2)
    T3 = np.ascontiguousarray(ter.third_derivatives(pos))
    fe = ocp._fast
    head = (fe.F, fe.Q, ocp.J0, ocp.fisher_weights, fe.sel, fe.midx, 0, float(ocp.beta),
            ocp.weights / ocp.measurement.R, np.ascontiguousarray(g),
            np.ascontiguousarray(hess))
    tail = (fe.C, u.ravel().copy(), float(ocp.alpha), float(ocp.gamma), ocp.weights,
            X[-1] - ocp.target, fe.Sn)
    rows = [
        ("particle propagation", lambda: propagate_particles(
            ocp.dynamics, ocp.particles, ocp.noise, u, sensitivities=False)),
        ("terrain, order 1", lambda: ter.evaluate(pos, order=1)),
        ("terrain, order 2", lambda: ter.evaluate(pos, order=2)),
        ("terrain, third derivatives", lambda: ter.third_derivatives(pos)),
        ("kernel: cost", lambda: K.linear_ocp_kernel(*head, *tail, False, False)),
        ("kernel: cost + adjoint gradient", lambda: K.linear_ocp_kernel(*head, *tail, True,
                                                                       False)),
        ("kernel: + ds (forward tangents)", lambda: K.linear_ocp_kernel(*head, *tail, True,
                                                                       True)),
        ("kernel: + exact Hessian", lambda: K.linear_ocp_hessian(*head, T3, *tail)),
    ]
    print()
    print("| part of the compiled path | ms |")
    print("|---|---|")
    for name, fn in rows:
        print(f"| {name} | {cpu_median(fn, repeats):.3f} |")


_CHILD = """
import time
t = time.process_time(); w = time.perf_counter()
import numpy as np
from sqp_tan import Scenario, ParticleOCP
sc = Scenario.default(Ns=10, T=5)
rng = np.random.default_rng(0)
ocp = ParticleOCP(sc, sc.m0 + rng.normal(size=(10, 6)), np.full(10, 0.1),
                  sc.dynamics_model().sample_noise(rng, (5, 10)), sc.P0, backend="numba")
t1 = time.process_time(); w1 = time.perf_counter()
u = ocp.straight_guidance()
ocp.evaluate(u, False); ocp.evaluate(u + 0.1, True); ocp.fisher_hessian(u + 0.2)
print(f"{time.process_time() - t1:.3f} {time.perf_counter() - w1:.3f}")
"""


def compile_rows() -> None:
    print()
    print("| numba cache | first kernel calls, CPU s | wall s |")
    print("|---|---|---|")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for label in ("empty (compile)", "warm (second process)"):
            out = subprocess.run([sys.executable, "-c", _CHILD], env=env, check=True,
                                 capture_output=True, text=True).stdout.split()
            print(f"| {label} | {out[0]} | {out[1]} |", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    ap.add_argument("--compile", action="store_true")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    print(f"load average (1 min) at start: {load:.2f}; {os.cpu_count()} cores")
    ocp = first_step_instance(Scenario.paper().replace(beta=1e-2), seed=0)
    backend_rows(ocp, args.repeats)
    split_rows(ParticleOCP(ocp.costs, ocp.particles, ocp.weights, ocp.noise, ocp.P_l,
                           dynamics=ocp.dynamics, measurement=ocp.measurement,
                           backend="numba"), args.repeats)
    if args.compile:
        compile_rows()
    print(f"load average (1 min) at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
