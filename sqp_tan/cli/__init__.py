"""The ``sqp-tan`` command line (also ``python -m sqp_tan``).

``sqp-tan run`` flies a paired Monte Carlo campaign of the ``fisher`` and
``straight`` policies and writes ``summary.json``, PNG figures and one ``.npz``
per run into ``--out``; docs/contracts.md documents every flag, key and file.
With no options it runs the embedded default scenario (:meth:`Scenario.default`)
in well under a minute.

Exit codes: 0 success, 1 a failure during the campaign, 2 bad input (a clear
message on stderr, no traceback), 130 interrupted (finished runs are kept; run
the same command again to resume), 143 terminated by SIGTERM (the same).

>>> from sqp_tan.cli import build_parser
>>> args = build_parser().parse_args(["run", "--runs", "2", "--start", "0,500"])
>>> args.runs, args.start
(2, (0.0, 500.0))
"""

from __future__ import annotations

import argparse
import re
import sys
import warnings
from collections.abc import Callable, Sequence
from types import FrameType
from typing import Any, TextIO

from ..errors import SqpTanError
from .commands import (
    _cmd_export,
    _cmd_infomap,
    _cmd_run,
    _cmd_sweep,
    _InputError,
)

__all__ = ["main", "build_parser"]

_PROG = "sqp-tan"


_EXIT_CODES = """exit codes:
  0    success
  1    a failure during the work (message on stderr)
  2    bad input: a usage error or an unusable option or file (message on stderr)
  130  interrupted (Ctrl-C): finished runs are kept; rerun the command to resume
  143  terminated (SIGTERM): as 130"""

_RUN_FILES = """files written in OUT:
  summary.json          the campaign summary (RMSE, PCRB, NEES, SCP statistics, events)
  runs/<policy>_<r>.npz one record per run (states, estimates, controls, SCP and
                        filter diagnostics); sqp_tan.open_campaign(OUT) reads them all
  trajectories.png      paths and particle clouds over the terrain (unless --no-plots)
  rmse.png              RMSE of x1 and x2 against time, with the PCRB
  scp.png               SCP iterations and solve time per step
  nees.png              filter consistency (NEES)"""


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


def _lonlat(text: str) -> tuple[float, float]:
    parts = [p.strip() for p in str(text).split(",")]
    try:
        if len(parts) != 2:
            raise ValueError
        lon, lat = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected two numbers LON,LAT in degrees (e.g. -84.25,36.30); got {text!r}"
        ) from None
    if not (-180.0 <= lon <= 180.0 and -90.0 <= lat <= 90.0):
        raise argparse.ArgumentTypeError(
            f"LON must be in [-180, 180] and LAT in [-90, 90] degrees; got {text!r}")
    return lon, lat


def _int_type(what: str, ok: Callable[[int], bool]) -> Callable[[str], int]:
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
    from ..campaign.scenario import Scenario

    d = Scenario.default()
    parser = argparse.ArgumentParser(
        prog=_PROG,
        description="Dual control for terrain-aided navigation: Fisher-information particle "
                    "output feedback by sequential convex programming.")
    from .. import __version__

    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--verbose", "-v", action="count", default=0,
                        help="more messages on stderr (-v progress, -vv debug)")
    parser.epilog = _EXIT_CODES
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    _add_run_parser(sub, d)
    _add_sweep_parser(sub, d)
    from ..compare.cli import add_compare_parser

    compare = add_compare_parser(sub)
    compare.epilog = (compare.epilog + "\n\n" if compare.epilog else "") + _EXIT_CODES
    compare.formatter_class = argparse.RawDescriptionHelpFormatter
    _verbose(compare)
    _add_export_parser(sub)
    _add_infomap_parser(sub, d)
    return parser


def _add_run_parser(sub: Any, d: Any) -> None:
    """The ``run`` subcommand: a paired Monte Carlo campaign."""
    run = sub.add_parser(
        "run", help="run a paired Monte Carlo campaign (fisher vs straight)",
        description="Run a paired Monte Carlo campaign: run r of every policy shares the true "
                    "initial state and noise. Writes OUT/summary.json, PNG figures and "
                    "OUT/runs/<policy>_<r>.npz; an interrupted campaign resumes where it "
                    "stopped. Options left unset take their value from --config, else from "
                    "the embedded default scenario (shown in brackets).",
        epilog=_RUN_FILES + "\n\n" + _EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    _add_run_campaign_args(run, d)
    _add_run_model_args(run, d)
    _add_run_controller_args(run, d)
    _add_run_output_args(run)
    _verbose(run)
    run.set_defaults(func=_cmd_run)


def _add_run_campaign_args(run: argparse.ArgumentParser, d: Any) -> None:
    """The ``campaign`` group of ``run``: policy, runs, seed, config file."""
    g = run.add_argument_group("campaign")
    from ..planning.policies import policy_names

    g.add_argument("--policy", choices=(*policy_names(), "both"), default="both",
                   help="policy to fly: fisher (beta > 0), straight (beta = 0) or both "
                        "[both]")
    g.add_argument("--runs", type=_pos_int, metavar="K",
                   help=f"Monte Carlo runs per policy [{d.runs}]")
    g.add_argument("--seed", type=_nonneg_int, metavar="S",
                   help=f"root seed of every random draw (integer >= 0) [{d.seed}]")
    g.add_argument("--config", metavar="PATH",
                   help="TOML scenario file (keys of docs/contracts.md, SI units); "
                        "command-line options override it")


def _add_run_model_args(run: argparse.ArgumentParser, d: Any) -> None:
    """The ``model`` group of ``run``: horizon, terrain, start and target, noise."""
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
    m.add_argument("--start-lonlat", type=_lonlat, metavar="LON,LAT", dest="start_lonlat",
                   help="initial position as longitude,latitude (degrees), for a terrain file "
                        "with a CRS (converted into its local frame); instead of --start. "
                        "Write --start-lonlat=-84.2,36.3 when LON is negative")
    m.add_argument("--target-lonlat", type=_lonlat, metavar="LON,LAT", dest="target_lonlat",
                   help="target as longitude,latitude (degrees); instead of --target")
    m.add_argument("--R", type=_pos_float, metavar="R",
                   help=f"altimeter noise variance (m^2) [{d.R:g}]")


def _add_run_controller_args(run: argparse.ArgumentParser, d: Any) -> None:
    """The ``controller and filter`` group of ``run``: particles, estimator, weights, solver."""
    from ..planning.fisher_models import fisher_model_names

    c = run.add_argument_group("controller and filter")
    c.add_argument("--particles", type=_pos_int, metavar="N",
                   help=f"particles of the filter [{d.N}]")
    from ..estimation.estimators import estimator_names

    c.add_argument("--estimator", choices=["auto", *estimator_names()],
                   help="state estimator: auto (mpf for linear dynamics, pf otherwise), "
                        "pf (regularised particle filter) or mpf (marginalised "
                        f"particle filter, linear dynamics only) [{d.estimator}]")
    c.add_argument("--converged-n", type=_pos_int, metavar="N", dest="converged_n",
                   help="also re-run the estimator with N particles on every run's "
                        "recorded controls and readings and report its RMSE (the "
                        "converged-filter yardstick, e.g. 100000; drawn in rmse.png) [off]")
    c.add_argument("--ns", type=_pos_int, metavar="NS",
                   help=f"most likely particles used by the controller (<= N) [{d.Ns}]")
    c.add_argument("--alpha", type=_pos_float, metavar="A",
                   help=f"control-effort weight of alpha |u_k|^2 (s^4/m^2) [{d.alpha:g}]")
    c.add_argument("--beta", type=_nonneg_float, metavar="B",
                   help="weight of the Fisher cost beta / tr(diag(w) J_k) (m^-2 with the "
                        f"default horizontal weights; 0 = straight) [{d.beta:g}]")
    c.add_argument("--gamma", type=_pos_float, metavar="G",
                   help=f"terminal weight of gamma |x_T - target|^2 (1/m^2) [{d.gamma:g}]")
    from ..planning.solvers import solver_names

    c.add_argument("--solver", choices=solver_names(), type=str.lower,
                   help="convex solver of the SCP subproblems: osqp or clarabel through "
                        "CVXPY, or osqp-raw (OSQP called directly: the same QPs and "
                        f"iterates, less overhead) [{d.solver}]")
    c.add_argument("--fisher-model", choices=fisher_model_names(), dest="fisher_model",
                   help=f"SCP model of the Fisher term [{d.fisher_model}]")


_SWEEP_FILES = """files written in OUT:
  sweep.json            the grid and, per point, its fisher/straight ratios and RMSE with
                        their paired 95% intervals; sqp_tan.open_sweep(OUT) reads it
  sweep.csv             the same, one row per point
  sweep.png             the ratio against each swept key, with bands (unless --no-plots)
  <key>=<value>__.../   one campaign per point (summary.json, runs/, figures), which
                        resumes like sqp-tan run"""


def _add_sweep_parser(sub: Any, d: Any) -> None:
    """The ``sweep`` subcommand: one paired campaign per point of a grid."""
    sw = sub.add_parser(
        "sweep", help="run a paired campaign at every point of a grid over scenario keys",
        description="Run the campaign of sqp-tan run at every point of a grid over scenario "
                    "keys (--grid beta=1e-3,1e-2 R=49,100, or a [sweep] table in --config). "
                    "Every point flies the same worlds (the same seed); each point is a "
                    "campaign in its own subfolder of OUT and resumes as sqp-tan run does, so "
                    "an interrupted sweep resumes point by point.",
        epilog=_SWEEP_FILES + "\n\n" + _EXIT_CODES,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("--grid", nargs="+", metavar="KEY=V1,V2",
                    help="the values of each swept scenario key (overrides the [sweep] "
                         "table of --config)")
    _add_run_campaign_args(sw, d)
    _add_run_model_args(sw, d)
    _add_run_controller_args(sw, d)
    _add_run_output_args(sw, default_out="sqp_tan_sweep")
    _verbose(sw)
    sw.set_defaults(func=_cmd_sweep)


def _add_run_output_args(run: argparse.ArgumentParser, default_out: str = "sqp_tan_out") -> None:
    """The ``execution and output`` group of ``run``: jobs, Dask, output directory, resume."""
    e = run.add_argument_group("execution and output")
    e.add_argument("--jobs", type=_jobs, default=1, metavar="J",
                   help="parallel local processes (joblib), -1 = all cores [1]")
    e.add_argument("--dask", metavar="ADDRESS",
                   help="run on the Dask scheduler at ADDRESS (e.g. tcp://host:8786), or "
                        "'local' / 'local:N' to start a local cluster of N worker processes "
                        "(default: one per core); needs the dask extra")
    e.add_argument("--out", default=default_out, metavar="DIR",
                   help=f"output directory [./{default_out}]")
    rg = e.add_mutually_exclusive_group()
    rg.add_argument("--resume", dest="resume", action="store_true", default=True,
                    help="keep finished runs of the same scenario found in DIR/runs "
                         "[default]")
    rg.add_argument("--fresh", dest="resume", action="store_false",
                    help="recompute the requested runs, replacing only their files in "
                         "DIR/runs (other files are never deleted)")
    e.add_argument("--accept-versions", action="store_true",
                   help="on resume, reuse run files flown with other versions of numpy, "
                        "scipy, cvxpy, osqp, clarabel, numba, Python or the platform "
                        "(default: recompute them, as those versions can move the numbers)")
    e.add_argument("--no-plots", dest="plots", action="store_false",
                   help="do not write the PNG figures")
    e.add_argument("--quiet", "-q", action="store_true",
                   help="no progress bar and no table, only errors")


def _add_export_parser(sub: Any) -> None:
    """The ``export`` subcommand: a campaign as one netCDF file and/or GeoJSON."""
    exp = sub.add_parser(
        "export", help="write a campaign as one CF netCDF file (needs the analysis extra) "
                       "and/or its trajectories as GeoJSON (geo-referenced campaigns)",
        description="Read the run files of a campaign (OUT/runs/*.npz) into one "
                    "xarray Dataset (sqp_tan.open_campaign) and write it as CF-1.10 "
                    "netCDF, and/or write the true and estimated trajectories, the start "
                    "and the target of every run in longitude/latitude as GeoJSON.",
        epilog=_EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    exp.add_argument("out", metavar="OUT", help="output directory of a campaign")
    exp.add_argument("--netcdf", metavar="FILE",
                     help="netCDF file to write (e.g. campaign.nc)")
    exp.add_argument("--geojson", metavar="FILE",
                     help="GeoJSON file of the trajectories to write (e.g. runs.geojson); "
                          "the campaign must be geo-referenced")
    _verbose(exp)
    exp.set_defaults(func=_cmd_export)


def _verbose(p: argparse.ArgumentParser) -> None:
    """``-v`` also after the subcommand (``sqp-tan run -v``)."""
    p.add_argument("--verbose", "-v", action="count", default=argparse.SUPPRESS,
                   help="more messages on stderr (-v progress, -vv debug)")


def _add_infomap_parser(sub: Any, d: Any) -> None:
    im = sub.add_parser(
        "infomap", help="draw the terrain's information map (where readings tell most)",
        description="Draw, per cell, the expected Fisher information of one altimeter reading "
                    "about horizontal position, E[grad h grad h^T] / R smoothed at the "
                    "prior's scale (its trace or smallest eigenvalue), with the start, the "
                    "target and, given a campaign folder, the flown paths on top.")
    im.add_argument("--terrain", metavar="PATH",
                    help="terrain name or file [the campaign's, else the default]")
    im.add_argument("--R", type=_pos_float, metavar="R",
                    help=f"altimeter noise variance (m^2) [the scenario's, {d.R:g}]")
    im.add_argument("--scale", type=_nonneg_float, metavar="M",
                    help="smoothing standard deviation (m) [the prior's horizontal standard "
                         "deviation]")
    im.add_argument("--quantity", choices=("trace", "min-eig"), default="trace",
                    help="show the trace or the smallest eigenvalue [trace]")
    im.add_argument("--config", metavar="PATH", help="TOML scenario (start, target, R, P0)")
    im.add_argument("--start", type=_xy, metavar="X,Y", help="start (m)")
    im.add_argument("--target", type=_xy, metavar="X,Y", help="target (m)")
    im.add_argument("--start-lonlat", type=_lonlat, metavar="LON,LAT", dest="start_lonlat",
                    help="start as longitude,latitude (degrees)")
    im.add_argument("--target-lonlat", type=_lonlat, metavar="LON,LAT", dest="target_lonlat",
                    help="target as longitude,latitude (degrees)")
    im.add_argument("--campaign", metavar="DIR",
                    help="campaign folder (summary.json, runs/): draw its flown paths")
    im.add_argument("--resolution", type=_pos_int, metavar="N",
                    help="grid points along the longer side [the map's grid, <= 600]")
    im.add_argument("--out", required=True, metavar="PNG", help="output image")
    _verbose(im)
    im.set_defaults(func=_cmd_infomap)


_NEGATIVE_VALUE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def _join_negative_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``["--start", "-50000,700"]`` -> ``["--start=-50000,700"]`` for options that take
    a value, so that negative numbers and coordinates work without ``=`` (argparse
    takes a token like ``-50000,700`` for an unknown option)."""
    takes_value: set[str] = set()
    stack = [parser]
    while stack:
        p = stack.pop()
        # argparse has no public way to list a parser's options or sub-parsers:
        # ``_actions`` and ``_SubParsersAction`` are private but stable (checked against
        # Python 3.10 to 3.13; test_cli exercises this on every run)
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                stack.extend(a.choices.values())
            elif a.option_strings and a.nargs != 0:
                takes_value.update(o for o in a.option_strings if o.startswith("--"))
    out, i = [], 0
    while i < len(argv):
        tok = argv[i]
        if tok in takes_value and i + 1 < len(argv) and _NEGATIVE_VALUE.match(argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line, at most 1000 characters."""
    text = " ".join(str(exc).split())
    return text if len(text) <= 1000 else text[:997] + "..."


def _show_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                  file: TextIO | None = None, line: str | None = None) -> None:
    """Warnings of the package as one ``sqp-tan: warning:`` line on stderr."""
    from ..errors import SqpTanWarning

    if issubclass(category, SqpTanWarning):
        print(f"{_PROG}: warning: {message}", file=sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


_default_showwarning = warnings.showwarning


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised where Ctrl-C would be: the same clean-up, exit code 143."""


def _on_sigterm(signum: int, frame: FrameType | None) -> None:
    raise _Terminated


def _handle_sigterm() -> Any:
    """Install the SIGTERM handler (main thread only); return the previous one."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _on_sigterm)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``sqp-tan``; returns the exit code.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 success, 1 failure, 2 bad input, 130 interrupted (Ctrl-C), 143 terminated
        (SIGTERM).
    """
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        args = parser.parse_args(_join_negative_values(parser, argv))
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    from .._progress import configure_logging

    configure_logging(args.verbose, quiet=getattr(args, "quiet", False))
    previous = _handle_sigterm()
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            # the command prints its own line on the recomputed runs
            warnings.filterwarnings("ignore", r"\d+ run file\(s\) from another scenario")
            return int(args.func(args))
    except _InputError as exc:
        print(f"{_PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except _Terminated:
        print(f"{_PROG}: terminated (SIGTERM); finished runs are kept, run the same command "
              "again to resume", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print(f"{_PROG}: interrupted; finished runs are kept, run the same command again to "
              "resume", file=sys.stderr)
        return 130
    except SqpTanError as exc:
        print(f"{_PROG}: error: {_one_line(exc)}", file=sys.stderr)
        return 1
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
