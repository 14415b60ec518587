"""The ``sqp-tan`` command line (also ``python -m sqp_tan``).

``sqp-tan run`` flies a paired Monte Carlo campaign of the ``fisher`` and
``straight`` policies (DESIGN.md section 4) and writes ``summary.json``, PNG
figures and one ``.npz`` per run into ``--out``. With no options it runs the
embedded default scenario (:meth:`Scenario.default`) in well under a minute.

Exit codes: 0 success, 1 a failure during the campaign, 2 bad input (a clear
message on stderr, no traceback), 130 interrupted (finished runs are kept; run
the same command again to resume).

>>> from sqp_tan.cli import build_parser
>>> args = build_parser().parse_args(["run", "--runs", "2", "--start", "0,500"])
>>> args.runs, args.start
(2, (0.0, 500.0))
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from .errors import SqpTanError

__all__ = ["main", "build_parser"]

_PROG = "sqp-tan"


class _InputError(Exception):
    """Bad user input found after parsing (reported with exit code 2)."""


# ----------------------------------------------------------------------------- types
def _xy(text: str) -> tuple[float, float]:
    parts = [p.strip() for p in str(text).split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected two numbers X,Y in metres (e.g. 0,1500); got {text!r}") from None
    if not (abs(x) < float("inf") and abs(y) < float("inf")):
        raise argparse.ArgumentTypeError(f"X,Y must be finite; got {text!r}")
    return x, y


def _int_type(what: str, ok):
    """An argparse type: an integer for which ``ok(v)`` holds, else "expected <what>"."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}; got {text!r}") from None
        if not ok(v):
            raise argparse.ArgumentTypeError(f"expected {what}; got {text!r}")
        return v

    return parse


_pos_int = _int_type("a positive integer", lambda v: v >= 1)
_nonneg_int = _int_type("an integer >= 0", lambda v: v >= 0)
_jobs = _int_type("a positive integer or -1 (all cores)", lambda v: v >= 1 or v == -1)


def _pos_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0; got {text!r}") from None
    if not (0 < v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0; got {text!r}")
    return v


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 0; got {text!r}") from None
    if not (0 <= v < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0; got {text!r}")
    return v


# ----------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``sqp-tan`` (subcommand ``run``; room for more)."""
    from .scenario import FISHER_MODELS, Scenario

    d = Scenario.default()
    parser = argparse.ArgumentParser(
        prog=_PROG,
        description="Dual control for terrain-aided navigation: Fisher-information particle "
                    "output feedback by sequential convex programming.")
    from . import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    run = sub.add_parser(
        "run", help="run a paired Monte Carlo campaign (fisher vs straight)",
        description="Run a paired Monte Carlo campaign: run r of every policy shares the true "
                    "initial state and noise. Writes OUT/summary.json, PNG figures and "
                    "OUT/runs/<policy>_<r>.npz; an interrupted campaign resumes where it "
                    "stopped. Options left unset take their value from --config, else from "
                    "the embedded default scenario (shown in brackets).",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    g = run.add_argument_group("campaign")
    g.add_argument("--policy", choices=("fisher", "straight", "both"), default="both",
                   help="policy to fly: fisher (beta > 0), straight (beta = 0) or both "
                        "[both]")
    g.add_argument("--runs", type=_pos_int, metavar="K",
                   help=f"Monte Carlo runs per policy [{d.runs}]")
    g.add_argument("--seed", type=_nonneg_int, metavar="S",
                   help=f"root seed of every random draw (integer >= 0) [{d.seed}]")
    g.add_argument("--config", metavar="PATH",
                   help="TOML scenario file (keys of DESIGN.md section 4, SI units); "
                        "command-line options override it")
    m = run.add_argument_group("model")
    m.add_argument("--T", type=_pos_int, metavar="T",
                   help=f"number of control steps; measurements at k = 0..T [{d.T}]")
    m.add_argument("--dt", type=_pos_float, metavar="DT", help=f"time step (s) [{d.dt:g}]")
    m.add_argument("--terrain", metavar="PATH",
                   help="terrain: 'default', a registered map name (e.g. flat, jacksboro) or "
                        "a file (.npz with x, y, z; .asc ESRI grid; .tif GeoTIFF), metres "
                        f"[{d.terrain}]")
    m.add_argument("--start", type=_xy, metavar="X,Y",
                   help="initial horizontal position (prior mean), metres "
                        f"[{d.m0[0]:g},{d.m0[1]:g}; placed from the map extent for a file]")
    m.add_argument("--target", type=_xy, metavar="X,Y",
                   help=f"target horizontal position, metres [{d.target[0]:g},"
                        f"{d.target[1]:g}; placed from the map extent for a file]")
    m.add_argument("--R", type=_pos_float, metavar="R",
                   help=f"altimeter noise variance (m^2) [{d.R:g}]")
    c = run.add_argument_group("controller and filter")
    c.add_argument("--particles", type=_pos_int, metavar="N",
                   help=f"particles of the filter [{d.N}]")
    from .estimators import estimator_names

    c.add_argument("--estimator", choices=estimator_names(),
                   help="state estimator: pf (regularised particle filter) or mpf "
                        "(marginalised particle filter, linear dynamics only) "
                        f"[{d.estimator}]")
    c.add_argument("--ns", type=_pos_int, metavar="NS",
                   help=f"most likely particles used by the controller (<= N) [{d.Ns}]")
    c.add_argument("--alpha", type=_pos_float, metavar="A",
                   help=f"control-effort weight of alpha |u_k|^2 (s^4/m^2) [{d.alpha:g}]")
    c.add_argument("--beta", type=_nonneg_float, metavar="B",
                   help="weight of the Fisher cost beta / tr(diag(w) J_k) (m^-2 with the "
                        f"default horizontal weights; 0 = straight) [{d.beta:g}]")
    c.add_argument("--gamma", type=_pos_float, metavar="G",
                   help=f"terminal weight of gamma |x_T - target|^2 (1/m^2) [{d.gamma:g}]")
    c.add_argument("--solver", choices=("osqp", "clarabel", "osqp-raw"), type=str.lower,
                   help="convex solver of the SCP subproblems: osqp or clarabel through "
                        "CVXPY, or osqp-raw (OSQP called directly: the same QPs and "
                        f"iterates, less overhead) [{d.solver}]")
    c.add_argument("--fisher-model", choices=FISHER_MODELS, dest="fisher_model",
                   help=f"SCP model of the Fisher term [{d.fisher_model}]")
    e = run.add_argument_group("execution and output")
    e.add_argument("--jobs", type=_jobs, default=1, metavar="J",
                   help="parallel local processes (joblib), -1 = all cores [1]")
    e.add_argument("--dask", metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS (e.g. tcp://host:8786; needs "
                        "the dask extra) instead of local processes")
    e.add_argument("--out", default="sqp_tan_out", metavar="DIR",
                   help="output directory [./sqp_tan_out]")
    rg = e.add_mutually_exclusive_group()
    rg.add_argument("--resume", dest="resume", action="store_true", default=True,
                    help="keep finished runs of the same scenario found in DIR/runs "
                         "[default]")
    rg.add_argument("--fresh", dest="resume", action="store_false",
                    help="recompute every run, overwriting DIR/runs")
    e.add_argument("--no-plots", dest="plots", action="store_false",
                   help="do not write the PNG figures")
    e.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar and no table, only errors")
    run.set_defaults(func=_cmd_run)
    from .compare import add_compare_parser

    add_compare_parser(sub)
    return parser


# ----------------------------------------------------------------------------- run
def _given_geometry(args) -> tuple[bool, bool]:
    """Whether the start / the target were given on the command line or in --config."""
    start = args.start is not None
    target = args.target is not None
    if args.config is not None:
        try:
            import tomllib
        except ModuleNotFoundError:  # pragma: no cover - Python 3.10
            import tomli as tomllib
        try:
            data = tomllib.loads(Path(args.config).read_text())
        except (OSError, ValueError):
            data = {}  # load_scenario reports the problem
        start = start or bool({"m0", "start"} & set(data))
        target = target or bool({"target", "target_xy"} & set(data))
    return start, target


def _scenario(args):
    from .closed_loop import scenario_terrain
    from .scenario import load_scenario
    from .terrain import terrain_names

    overrides = dict(runs=args.runs, seed=args.seed, T=args.T, dt=args.dt, N=args.particles,
                     Ns=args.ns, alpha=args.alpha, beta=args.beta, gamma=args.gamma,
                     terrain=args.terrain, start=args.start, target_xy=args.target,
                     solver=args.solver, fisher_model=args.fisher_model, R=args.R,
                     estimator=args.estimator)
    sc = load_scenario(args.config, **overrides)
    ter = scenario_terrain(sc)
    if sc.terrain in terrain_names() and getattr(ter, "extent", None) is not None:
        # a named map with an extent (e.g. a DEM): place start and target from it
        # unless given (load_scenario already does this for terrain files)
        has_start, has_target = _given_geometry(args)
        if not (has_start and has_target):
            placed = sc.placed_on(ter)
            keep = {}
            if has_start:
                keep.update(m0=sc.m0, start=sc.start)
            if has_target:
                keep.update(target=sc.target, target_xy=sc.target_xy)
            sc = placed.replace(**keep) if keep else placed
    return sc, ter


def _fmt(v, spec=".1f") -> str:
    return "-" if v is None else format(v, spec)


def _table(summary: dict) -> str:
    head = (f"{'policy':<10} {'runs':>4} {'RMSE_h avg':>11} {'RMSE_h end':>11} "
            f"{'miss mean':>10} {'NEES mean':>10} {'NEES med':>9} {'SCP it':>7} "
            f"{'wall s':>8}")
    lines = [head, "-" * len(head)]
    for name, p in summary["policies"].items():
        lines.append(
            f"{name:<10} {p['runs']:>4d} {_fmt(p['rmse_horizontal_time_avg']):>11} "
            f"{_fmt(p['rmse_horizontal_final']):>11} "
            f"{_fmt(p['target_miss_m']['mean']):>10} "
            f"{_fmt(p['nees']['pooled_mean'], '.2f'):>10} "
            f"{_fmt(p['nees']['median_of_run_medians'], '.2f'):>9} "
            f"{_fmt(p['scp_iterations']['median'], '.0f'):>7} "
            f"{_fmt(p['time_s']['total'], '.1f'):>8}")
    lines.append("RMSE_h: horizontal position RMSE over runs (m), time-averaged and at k = T; "
                 "miss: 3-D distance of the true final position to the target (m); "
                 "NEES: horizontal, /2 (1 = consistent), pooled mean and median of run "
                 "medians.")
    if "comparison" in summary:
        cmp_ = summary["comparison"]
        lines.append(f"fisher/straight: RMSE_h avg x{_fmt(cmp_['rmse_horizontal_time_avg'], '.2f')}"
                     f", RMSE_h end x{_fmt(cmp_['rmse_horizontal_final'], '.2f')}")
    return "\n".join(lines)


def _cmd_run(args) -> int:
    from .experiments import load_runs, run_campaign

    try:
        sc, ter = _scenario(args)
    except (SqpTanError, ValueError, OSError) as exc:
        raise _InputError(str(exc)) from exc
    policies = ("fisher", "straight") if args.policy == "both" else (args.policy,)
    out = Path(args.out)
    if not args.resume and (out / "runs").is_dir():
        shutil.rmtree(out / "runs")
    t0 = time.perf_counter()
    res = run_campaign(sc, policies, out, jobs=args.jobs, dask_address=args.dask,
                       resume=args.resume, progress=False if args.quiet else None)
    if args.plots:
        from .plots import save_campaign_figures

        groups = load_runs(f for p in policies for f in res.run_files[p])
        save_campaign_figures(out, res.summary, groups, ter)
    wall = time.perf_counter() - t0
    if not args.quiet:
        print(_table(res.summary))
        print(f"{res.computed} run(s) computed, {res.reused} reused; {wall:.1f} s; "
              f"results in {out}/ (summary.json, runs/*.npz"
              f"{', *.png' if args.plots else ''})")
    return 0


def main(argv=None) -> int:
    """Entry point of ``sqp-tan``; returns the exit code.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 1 failure, 2 bad input, 130 interrupted.
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    try:
        return int(args.func(args))
    except _InputError as exc:
        print(f"{_PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted; finished runs are kept, run the same command again to "
              "resume", file=sys.stderr)
        return 130
    except SqpTanError as exc:
        print(f"{_PROG}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
