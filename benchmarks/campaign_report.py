"""Run a paired campaign of both policies, time it, and write a markdown report.

This is the script behind ``docs/results.md``: it runs (fresh) the campaign of a
scenario, measures the wall time of the whole campaign, writes the figures, and
prints a markdown section with the numbers of ``summary.json``; nothing is
copied by hand.

    python benchmarks/campaign_report.py --preset paper --beta 1e-2 --jobs 2 \\
        --out /tmp/paper --label paper-b1e-2 --figdir docs/figures --md section.md

Machine facts (cores, load average) are recorded with the numbers.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import time
from pathlib import Path

import numpy as np

from sqp_tan.campaign.plots import save_campaign_figures
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario, load_scenario
from sqp_tan.campaign.summary import load_runs
from sqp_tan.estimation.estimators import planning_set_rule
from sqp_tan.loop.provenance import scenario_terrain


def build_scenario(args) -> Scenario:
    """The campaign's scenario from a preset or a TOML file plus overrides."""
    over = dict(beta=args.beta, runs=args.runs, terrain=args.terrain, R=args.R, N=args.N,
                Ns=args.Ns, seed=args.seed, fisher_model=args.fisher_model,
                planning_set=args.planning_set, receding_window=args.receding_window,
                estimator=args.estimator, converged_n=args.converged_n,
                horizon=(None if args.horizon is None else
                         args.horizon if args.horizon == "shrinking" else int(args.horizon)))
    over = {k: v for k, v in over.items() if v is not None}
    if args.config:
        return load_scenario(args.config, **over)
    base = Scenario.paper() if args.preset == "paper" else Scenario.default()
    sc = base.replace(**over)
    ter = sc.terrain_model()
    if getattr(ter, "extent", None) is not None and sc.start is None:
        sc = sc.placed_on(ter)
    return sc


def _mean(pc) -> str:
    """Time average of the Monte Carlo PCRB's horizontal curve, or n/a."""
    return "n/a" if not pc else f"{np.mean(pc['horizontal']):.1f}"


def section(label: str, sc: Scenario, summary: dict, wall: float, cmd: str, figs) -> str:
    """Markdown section with the campaign's headline numbers."""
    pol = summary["policies"]
    lines = [f"### {label}", "", f"Command: `{cmd}`", "",
             f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
             f"{platform.python_version()}; load average after the run "
             f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())}.", "",
             f"Scenario: terrain `{sc.terrain}`, T={sc.T}, dt={sc.dt:g} s, N={sc.N}, "
             f"Ns={sc.Ns}, runs={sc.runs} per policy, alpha={sc.alpha:g}, beta={sc.beta:g}, "
             f"gamma={sc.gamma:g}, R={sc.R:g} m^2, solver {sc.solver}, Fisher model "
             f"{sc.fisher_model}, seed {sc.seed}, planning set {planning_set_rule(sc)} "
             f"({sc.planning_set}), horizon "
             f"{sc.horizon}, estimator {sc.estimator}.", "",
             f"Wall time of the whole campaign (both policies): **{wall:.1f} s**.", "",
             "| policy | RMSE_h time-avg (m) | RMSE_h final (m) | target miss mean / median (m) "
             "| NEES/2 pooled mean (1) | NEES/2 median of run medians (ln 2 = 0.69) "
             "| PCRB_h time-avg (m) | SCP it. median / first-step median / max "
             "| run time median (s) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, p in pol.items():
        it = p["scp_iterations"]
        lines.append(
            f"| {name} | {p['rmse_horizontal_time_avg']:.1f} | {p['rmse_horizontal_final']:.1f} "
            f"| {p['target_miss_m']['mean']:.1f} / {p['target_miss_m']['median']:.1f} "
            f"| {p['nees']['pooled_mean']:.2f} | {p['nees']['median_of_run_medians']:.2f} "
            f"| {_mean(p.get('pcrb_mc_std'))} | {it['median']:g} / "
            f"{it.get('first_step_median', float('nan')):g} / "
            f"{it['max']:g} | {p['time_s'].get('run_median', float('nan')):.2f} |")
    comp = summary.get("comparison")
    if comp:
        lines += ["", "fisher / straight: time-averaged RMSE_h "
                  f"**x{comp['rmse_horizontal_time_avg']:.2f}**, "
                  f"final RMSE_h **x{comp['rmse_horizontal_final']:.2f}**, mean target miss "
                  f"**x{comp['target_miss_mean']:.2f}**."]
        ev = {k: v for k, v in pol.get("fisher", {}).get("events", {}).items() if v}
        lines += ["", f"Events (fisher): {ev}."]
    for f in figs:
        lines += ["", f"![{label} {f.stem}](figures/{f.name})"]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", choices=("paper", "default"), default="paper")
    ap.add_argument("--config", default=None)
    ap.add_argument("--beta", type=float)
    ap.add_argument("--runs", type=int)
    ap.add_argument("--terrain")
    ap.add_argument("--R", type=float)
    ap.add_argument("--N", type=int)
    ap.add_argument("--Ns", type=int)
    ap.add_argument("--seed", type=int)
    ap.add_argument("--fisher-model", dest="fisher_model")
    ap.add_argument("--planning-set", dest="planning_set")
    ap.add_argument("--estimator", help="registered estimator (pf, mpf)")
    ap.add_argument("--horizon", help="'shrinking' (CL) or the m of m-MF")
    ap.add_argument("--receding-window", dest="receding_window", type=int)
    ap.add_argument("--converged-n", dest="converged_n", type=int,
                    help="particles of the converged-filter yardstick (off by default)")
    ap.add_argument("--resume", action="store_true",
                    help="keep the finished run files of the same scenario in --out")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", required=True)
    ap.add_argument("--label", default="campaign")
    ap.add_argument("--figdir", default=None)
    ap.add_argument("--md", default=None, help="write the markdown section here")
    args = ap.parse_args(argv)
    sc = build_scenario(args)
    t0 = time.perf_counter()
    res = run_campaign(sc, ("fisher", "straight"), args.out, jobs=args.jobs, resume=args.resume,
                       progress=False)
    wall = time.perf_counter() - t0
    runs = load_runs(f for files in res.run_files.values() for f in files)
    written = save_campaign_figures(args.out, res.summary, runs, scenario_terrain(sc))
    figs = []
    if args.figdir:
        Path(args.figdir).mkdir(parents=True, exist_ok=True)
        for f in written:
            if f.stem in ("rmse", "trajectories"):
                dst = Path(args.figdir) / f"{args.label}-{f.name}"
                shutil.copyfile(f, dst)
                figs.append(dst)
    cmd = "python benchmarks/campaign_report.py " + " ".join(
        a for a in (argv if argv is not None else __import__("sys").argv[1:]))
    text = section(args.label, sc, res.summary, wall, cmd, figs)
    if args.md:
        Path(args.md).write_text(text)
    print(text)
    assert np.isfinite(wall)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
