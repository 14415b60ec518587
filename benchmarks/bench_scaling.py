"""How the cost grows with the work: PF step, SCP solve, campaign workers.

Run from the repository root::

    python benchmarks/bench_scaling.py [--quick] [--out benchmarks/results/scaling.md]
                                       [--figure docs/figures/scaling.png]

Cases (wall times, medians over repeats; every problem is seeded):

* **particle filter**: one ``predict`` + ``update`` of
  :class:`~sqp_tan.estimation.filter.ParticleFilter` on the default map (default options)
  against ``N`` = 10^3 ... 10^6;
* **SCP**: :func:`~sqp_tan.planning.scp.solve_scp` with the default options on ``P_CF^0``
  of the default scenario (``beta = 1e-2``, particles drawn from the prior,
  uniform weights) against the horizon ``T`` (10 ... 80, ``N_s = 100``) and
  against ``N_s`` (25 ... 400, ``T = 20``): the *first* solve from straight
  guidance, and a *warm-started* one (the same particles with a fresh noise
  sample, started from the first answer, as a receding step is). Also the
  pieces: one true-cost evaluation with its gradient (``ocp.evaluate``: the
  Fisher recursion and its control Jacobian) and the QP time per iteration;
* **campaign**: :func:`~sqp_tan.campaign.runner.run_campaign` of the default
  scenario (both policies) with 1 and 2 local processes (joblib) and on a
  Dask ``LocalCluster`` of 2 workers.

Each series gets a fitted exponent ``p`` of ``time ~ size^p`` (least squares
on the log-log points). ``--quick`` uses fewer sizes and repeats (N up to
10^6 all the same, T up to 80, N_s up to 400, 4 runs per policy).
``--campaign-only --campaign-runs R`` times only the campaign against the
workers, with ``R`` paired runs, and prints its table (no figure; ``--out``
gets the table).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), os.pardir))

from sqp_tan.campaign.scenario import Scenario  # noqa: E402
from sqp_tan.estimation.filter import FilterOptions, ParticleFilter  # noqa: E402
from sqp_tan.planning.problem import ParticleOCP  # noqa: E402
from sqp_tan.planning.scp import solve_scp  # noqa: E402
from sqp_tan.world.measurement import Altimeter  # noqa: E402


def fit_exponent(sizes, times) -> float:
    """Slope of ``log(time)`` against ``log(size)`` (least squares)."""
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


# ----------------------------------------------------------------------------- filter
def pf_step(n: int, steps: int, seed: int = 0) -> float:
    """Median wall time (s) of one predict + update at ``n`` particles."""
    sc = Scenario.default()
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    rng = np.random.default_rng(seed)
    pf = ParticleFilter(dyn, meas, n, np.random.default_rng(seed + 1), FilterOptions())
    pf.initialize(sc.m0, sc.P0)
    x = sc.m0 + np.linalg.cholesky(sc.P0) @ rng.standard_normal(6)
    u = np.zeros(3)
    times = []
    for k in range(steps + 2):
        x = dyn.step(x, u, dyn.sample_noise(rng, ()))
        z = float(meas.predict(x)) + np.sqrt(sc.R) * rng.standard_normal()
        t0 = time.perf_counter()
        pf.predict(u)
        pf.update(z)
        if k >= 2:   # two warm-up steps
            times.append(time.perf_counter() - t0)
    return float(np.median(times))


# ----------------------------------------------------------------------------- SCP
def scp_instance(T: int, ns: int, seed: int, beta: float = 1e-2):
    """``P_CF^0`` of the default scenario with horizon ``T`` and ``ns`` prior particles."""
    sc = Scenario.default(T=T, Ns=ns, beta=beta)
    rng = np.random.default_rng(seed)
    parts = sc.m0 + rng.standard_normal((ns, 6)) @ np.linalg.cholesky(sc.P0).T
    dyn = sc.dynamics_model()
    w = np.full(ns, 1.0 / ns)

    def make(noise_rng):
        return ParticleOCP(sc, parts, w, dyn.sample_noise(noise_rng, (T, ns)), sc.P0)

    return make(rng), make(np.random.default_rng(seed + 1000))


def scp_case(T: int, ns: int, seeds) -> dict:
    """Medians over ``seeds`` of the first and warm solves and of their pieces."""
    rows = []
    for seed in seeds:
        first_ocp, next_ocp = scp_instance(T, ns, seed)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            t0 = time.perf_counter()
            first = solve_scp(first_ocp)
            t_first = time.perf_counter() - t0
            t0 = time.perf_counter()
            warm = solve_scp(next_ocp, first.u)
            t_warm = time.perf_counter() - t0
        u = first.u
        ev = []
        for _ in range(5):
            next_ocp._cache = None       # time the evaluation, not the cache
            t0 = time.perf_counter()
            next_ocp.evaluate(u, derivatives=True)
            ev.append(time.perf_counter() - t0)
        nit = first.nit + warm.nit
        rows.append(dict(first_s=t_first, warm_s=t_warm, first_nit=first.nit,
                         iter_s=(t_first + t_warm) / max(first.nit + warm.nit, 1),
                         warm_nit=warm.nit, evaluate_s=float(np.median(ev)),
                         qp_s=(first.timings["solver_s"] + warm.timings["solver_s"])
                         / max(nit, 1),
                         cvxpy_s=(first.timings["cvxpy_s"] + warm.timings["cvxpy_s"])
                         / max(nit, 1),
                         first_status=first.status, warm_status=warm.status))
    out = {k: float(np.median([r[k] for r in rows])) for k in rows[0]
           if not k.endswith("status")}
    out["unconverged"] = sum(r["first_status"] != "converged" for r in rows) + \
        sum(r["warm_status"] != "converged" for r in rows)
    return out


# ----------------------------------------------------------------------------- campaign
def campaign(jobs: int, dask: str | None, runs: int) -> float:
    """Wall time (s) of a fresh default campaign of ``runs`` paired runs."""
    from sqp_tan.campaign.runner import run_campaign

    sc = Scenario.default(runs=runs)
    with tempfile.TemporaryDirectory() as out, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t0 = time.perf_counter()
        run_campaign(sc, ("fisher", "straight"), out, jobs=jobs, dask_address=dask,
                     resume=False, progress=False)
        return time.perf_counter() - t0


# ----------------------------------------------------------------------------- report
def plot(results: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2))
    pf = results["pf"]
    ax = axes[0]
    ax.loglog(pf["N"], np.array(pf["step_s"]) * 1e3, "o-", label="predict + update")
    ax.set(xlabel="particles N", ylabel="ms", title=f"PF step (p = {pf['p']:.2f})")
    for ax, key, xlabel in ((axes[1], "T", "horizon T (N_s = 100)"),
                            (axes[2], "Ns", "particles in the OCP N_s (T = 20)")):
        s = results[key]
        x = s["size"]
        for name, style in (("first_s", "o-"), ("warm_s", "s-"), ("iter_s", "d:"),
                            ("evaluate_s", "^--"), ("qp_s", "v--")):
            ax.loglog(x, np.array(s[name]) * 1e3, style,
                      label=f"{name[:-2]} (p = {s['p'][name]:.2f})")
        ax.set(xlabel=xlabel, ylabel="ms", title="SCP solve and its pieces")
        ax.set_xticks(x, [str(v) for v in x])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.legend(fontsize=7)
    c = results["campaign"]
    ax = axes[3]
    ax.bar(c["label"], c["wall_s"])
    ax.set(ylabel="s", title=f"campaign, {c['runs']} paired runs")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Scaling (2 cores, load average {results['load']} at the start)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown(results: dict) -> str:
    pf, c = results["pf"], results["campaign"]
    lines = [f"Machine: {platform.machine()}, {os.cpu_count()} cores, load average "
             f"{results['load']} at the start (a first value near or above the "
             f"core count means other jobs shared the cores); "
             f"`{results['command']}`", "",
             "| N | PF step ms |", "|---:|---:|"]
    lines += [f"| {n:.0e} | {t * 1e3:.3f} |" for n, t in zip(pf["N"], pf["step_s"],
                                                             strict=True)]
    lines += ["", f"PF step exponent in N: **{pf['p']:.2f}**", ""]
    for key, label in (("T", "T (N_s = 100)"), ("Ns", "N_s (T = 20)")):
        s = results[key]
        lines += [f"| {label} | first ms | first nit | warm ms | warm nit | ms/iter | "
                  "evaluate ms | QP ms/iter | CVXPY ms/iter |",
                  "|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
        for i, n in enumerate(s["size"]):
            lines.append(f"| {n} | {s['first_s'][i] * 1e3:.1f} | {s['first_nit'][i]:.0f} | "
                         f"{s['warm_s'][i] * 1e3:.1f} | {s['warm_nit'][i]:.0f} | "
                         f"{s['iter_s'][i] * 1e3:.1f} | "
                         f"{s['evaluate_s'][i] * 1e3:.2f} | {s['qp_s'][i] * 1e3:.2f} | "
                         f"{s['cvxpy_s'][i] * 1e3:.2f} |")
        lines += ["", f"Exponents in {key}: " + ", ".join(
            f"{k[:-2]} **{v:.2f}**" for k, v in s["p"].items()), ""]
    lines += campaign_table(c)
    return "\n".join(lines) + "\n"


def campaign_table(c: dict) -> list[str]:
    """The campaign-against-workers table, as markdown lines."""
    return ["| campaign | wall s |", "|---|---:|",
            *(f"| {lab} | {t:.1f} |" for lab, t in zip(c["label"], c["wall_s"], strict=True))]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true",
                   help="fewer sizes, seeds and repeats (for a loaded machine)")
    p.add_argument("--out", default="benchmarks/results/scaling.md")
    p.add_argument("--figure", default="docs/figures/scaling.png")
    p.add_argument("--skip-campaign", action="store_true")
    p.add_argument("--campaign-only", action="store_true",
                   help="only the campaign against the workers")
    p.add_argument("--campaign-runs", type=int, default=None,
                   help="paired runs of each timed campaign (default 4 with --quick, else 10)")
    p.add_argument("--replot", metavar="JSON",
                   help="only re-render the table and figure from a saved results file")
    args = p.parse_args(argv)
    if args.replot:
        with open(args.replot) as fh:
            results = json.load(fh)
        for key in ("T", "Ns"):
            s = results[key]
            if "iter_s" not in s:   # files written before the per-iteration column
                s["iter_s"] = [(f + w) / (a + b) for f, w, a, b in
                               zip(s["first_s"], s["warm_s"], s["first_nit"], s["warm_nit"],
                                   strict=True)]
                s["p"]["iter_s"] = fit_exponent(s["size"], s["iter_s"])
        return _write(results, args)
    quick = args.quick
    results = dict(load=", ".join(f"{v:.1f}" for v in os.getloadavg()),
                   command="python benchmarks/bench_scaling.py" + (" --quick" if quick else ""))
    runs = args.campaign_runs or (4 if quick else 10)
    if args.campaign_only:
        results["campaign"] = campaign_series(runs)
        text = "\n".join([f"Machine: {platform.machine()}, {os.cpu_count()} cores, load "
                          f"average {results['load']} at the start; `python "
                          f"benchmarks/bench_scaling.py --campaign-only --campaign-runs "
                          f"{runs}`", "", *campaign_table(results["campaign"])]) + "\n"
        print(text)
        if args.out:
            with open(args.out, "w") as fh:
                fh.write(text)
        return results

    Ns_pf = [10**3, 10**4, 10**5, 10**6]
    steps = {10**3: 20, 10**4: 20, 10**5: 6, 10**6: 3} if quick else \
        {10**3: 100, 10**4: 100, 10**5: 20, 10**6: 6}
    pf_times = []
    for n in Ns_pf:
        pf_times.append(pf_step(n, steps[n]))
        print(f"PF N={n:.0e}: {pf_times[-1] * 1e3:.3f} ms", flush=True)
    results["pf"] = dict(N=Ns_pf, step_s=pf_times, p=fit_exponent(Ns_pf, pf_times))

    seeds = (0, 1) if quick else (0, 1, 2, 3)
    keys = ("first_s", "warm_s", "iter_s", "evaluate_s", "qp_s", "cvxpy_s")
    for key, sizes in (("T", [10, 20, 40, 80]), ("Ns", [25, 50, 100, 200, 400])):
        series = {k: [] for k in keys + ("first_nit", "warm_nit", "unconverged")}
        for n in sizes:
            r = scp_case(n, 100, seeds) if key == "T" else scp_case(20, n, seeds)
            for k in series:
                series[k].append(r[k])
            print(f"SCP {key}={n}: " + ", ".join(f"{k} {r[k]:.4g}" for k in series),
                  flush=True)
        series["size"] = sizes
        series["p"] = {k: fit_exponent(sizes, series[k]) for k in keys}
        results[key] = series

    results["campaign"] = (dict(label=[], wall_s=[], runs=runs) if args.skip_campaign
                           else campaign_series(runs))
    return _write(results, args)


def campaign_series(runs: int) -> dict:
    """Wall times of the default campaign with 1 and 2 processes and Dask local:2."""
    labels, walls = [], []
    for label, jobs, dask in (("jobs=1", 1, None), ("jobs=2", 2, None),
                              ("dask local:2", 1, "local:2")):
        walls.append(campaign(jobs, dask, runs))
        labels.append(label)
        print(f"campaign {label}: {walls[-1]:.1f} s", flush=True)
    return dict(label=labels, wall_s=walls, runs=runs)


def _write(results: dict, args) -> dict:
    text = markdown(results)
    print(text)
    if args.out:
        os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
        with open(args.out, "w") as fh:
            fh.write(text)
        if not args.replot:
            with open(os.path.splitext(args.out)[0] + ".json", "w") as fh:
                json.dump(results, fh, indent=1)
    if args.figure:
        plot(results, args.figure)
    return results


if __name__ == "__main__":
    main()
