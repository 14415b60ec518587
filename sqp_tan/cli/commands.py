"""The commands of ``sqp-tan`` (``run``, ``sweep``, ``export``, ``infomap``): each turns
parsed arguments into work and an exit code. The parser and the entry point are in
:mod:`sqp_tan.cli`."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import SqpTanError

if TYPE_CHECKING:
    from argparse import Namespace

    from ..campaign.scenario import Scenario
    from ..world.terrain import Terrain

__all__: list = []


class _InputError(Exception):
    """Bad user input found after parsing (reported with exit code 2)."""


def _cmd_infomap(args: Namespace) -> int:
    import json

    import numpy as np

    from .._io import check_output_dir
    from ..campaign.plots import frame_caption
    from ..campaign.scenario import Scenario, load_scenario
    from ..world.infomap import information_map, plot_information_map
    from ..world.style import figure_path

    paths = None
    try:
        if not str(args.out).strip() or Path(args.out).is_dir() \
                or figure_path(args.out).is_dir():
            raise _InputError(f"--out {str(args.out)!r} is not a file name; give an image "
                              "file such as infomap.png")
        out_png = figure_path(args.out)  # the file written, reported as it is
        check_output_dir(out_png.parent, subdirs=())
        if args.campaign is not None:
            camp = Path(args.campaign)
            summ = camp / "summary.json"
            if not summ.is_file():
                raise _InputError(f"campaign folder {str(camp)!r} has no summary.json")
            try:
                scen = json.loads(summ.read_text(encoding="utf-8-sig"))["scenario"]
                scen = dict(scen)
            except (ValueError, UnicodeDecodeError) as exc:
                raise _InputError(f"{str(summ)!r} is not valid JSON ({exc}); is it the "
                                  "summary.json of a campaign?") from None
            except (KeyError, TypeError):
                raise _InputError(f"{str(summ)!r} has no 'scenario' table; it is not the "
                                  "summary.json of a sqp-tan campaign") from None
            keep = {k: scen[k] for k in ("terrain", "R", "P0", "m0", "target", "start",
                                         "target_xy", "T", "dt", "u_max") if k in scen}
            if args.terrain is not None:
                keep["terrain"] = args.terrain
            sc = Scenario(**keep)
            from ..campaign.summary import load_runs

            groups = load_runs(sorted((camp / "runs").glob("*.npz")))
            paths = {p: [r.x_true[:, r.layout.horizontal_index] for r in rs]
                     for p, rs in groups.items()}
        else:
            sc = load_scenario(args.config, terrain=args.terrain, start=args.start,
                               target_xy=args.target, start_lonlat=args.start_lonlat,
                               target_lonlat=args.target_lonlat)
        ter = sc.terrain_model()
        R = sc.R if args.R is None else args.R
        i, j = sc.layout.horizontal
        scale = args.scale if args.scale is not None else \
            float(np.sqrt(0.5 * (sc.P0[i, i] + sc.P0[j, j])))
        extent = getattr(ter, "extent", None)
        if extent is None:   # analytic map: a box around start and target
            pts = np.array([sc.m0[[i, j]], sc.target[[i, j]]])
            lo, hi = pts.min(axis=0), pts.max(axis=0)
            pad = 0.3 * max(float(np.max(hi - lo)), 1000.0)
            extent = (lo[0] - pad, hi[0] + pad, lo[1] - pad, hi[1] + pad)
        imap = information_map(ter, R, scale, extent=extent, resolution=args.resolution)
        plot_information_map(imap, out_png, quantity=args.quantity, start=sc.m0[[i, j]],
                             target=sc.target[[i, j]], paths=paths, caption=frame_caption(ter),
                             title=f"information map of {Path(str(sc.terrain)).name}: "
                                   f"R = {R:g} m$^2$, smoothed at {scale:g} m")
    except (SqpTanError, ValueError, OSError, KeyError) as exc:
        raise _InputError(str(exc)) from exc
    print(f"information map written to {out_png} (max {args.quantity}: "
          f"{float(np.max(imap.trace if args.quantity == 'trace' else imap.min_eig)):.3g} "
          "1/m^2)")
    return 0


# ----------------------------------------------------------------------------- run
def _scenario(args: Namespace) -> tuple[Scenario, Terrain]:
    from ..campaign.scenario import load_scenario
    from ..loop.provenance import scenario_terrain

    overrides = dict(runs=args.runs, seed=args.seed, T=args.T, dt=args.dt, N=args.particles,
                     Ns=args.ns, alpha=args.alpha, beta=args.beta, gamma=args.gamma,
                     terrain=args.terrain, start=args.start, target_xy=args.target,
                     start_lonlat=args.start_lonlat, target_lonlat=args.target_lonlat,
                     solver=args.solver, fisher_model=args.fisher_model, R=args.R,
                     estimator=args.estimator, converged_n=args.converged_n)
    # load_scenario places start and target on a map with an extent unless given
    sc = load_scenario(args.config, **overrides)
    ter = scenario_terrain(sc)
    sc.check_on_map(ter)
    return sc, ter


def _fmt(v: float | None, spec: str = ".1f") -> str:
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
                 "NEES: horizontal, /2, pooled mean (1 when consistent) and median of run "
                 "medians (ln 2 = 0.69 when consistent).")
    if "comparison" in summary:
        cmp_ = summary["comparison"]
        ci = cmp_.get("intervals") or {}
        lines.append(
            f"fisher/straight: RMSE_h avg x{_fmt(cmp_['rmse_horizontal_time_avg'], '.2f')}"
            f"{_ci(ci.get('rmse_horizontal_time_avg'), '.2f')}, RMSE_h end "
            f"x{_fmt(cmp_['rmse_horizontal_final'], '.2f')}"
            f"{_ci(ci.get('rmse_horizontal_final'), '.2f')}")
    per = [f"{name} RMSE_h avg{_ci(p['intervals'].get('rmse_horizontal_time_avg'))}, NEES"
           f"{_ci(p['intervals'].get('nees_pooled_mean'), '.2f')}"
           for name, p in summary["policies"].items() if p.get("intervals")]
    if per:
        lines.append("paired 95% intervals over the worlds (runs resampled; '[-]' with fewer "
                     "than 3 runs): " + "; ".join(per))
    return "\n".join(lines)


def _ci(lo_hi: Sequence[float] | None, spec: str = ".1f") -> str:
    """`` [lo, hi]`` of an interval from summary.json (`` [-]`` when it is null)."""
    if not lo_hi:
        return " [-]"
    return f" [{format(lo_hi[0], spec)}, {format(lo_hi[1], spec)}]"


def _new_folders(out: Path) -> list[Path]:
    """The folders of a campaign's ``out`` that do not exist yet (deepest first)."""
    new = []
    for d in (out / "runs", out):
        try:
            if not d.exists():
                new.append(d)
        except OSError:  # a path the system cannot look up (too long): check_output_dir says so
            pass
    return new


def _remove_empty(folders: list[Path]) -> None:
    """Remove the folders this command created, if they are still empty (a refusal
    before any run leaves nothing behind; a folder with anything in it is kept)."""
    for d in folders:
        try:
            d.rmdir()
        except OSError:
            pass


@contextmanager
def _refused(created: list[Path], errors: tuple[type[BaseException], ...]) -> Iterator[None]:
    """Bad input (``errors``) as a one-line :class:`_InputError`, after removing the
    output folders the command created (:func:`_remove_empty`)."""
    try:
        yield
    except errors as exc:
        _remove_empty(created)
        raise _InputError(str(exc)) from exc


@contextmanager
def _campaign_errors(out: Path, created: list[Path], kept: str) -> Iterator[None]:
    """What a running campaign or sweep raises, as one line: a refusal (the folders the
    command created removed) or a failed write (``kept`` says what is kept)."""
    from ..errors import OutputDirError, ParameterError

    try:
        yield
    except (OutputDirError, ParameterError) as exc:  # (an OutputDirError is an OSError)
        _remove_empty(created)
        raise _InputError(str(exc)) from exc
    except OSError as exc:  # e.g. the disk filled up: what is finished is kept
        raise _InputError(f"cannot write the results in {str(out)!r}: {exc}; {kept}, "
                          "run the same command again to resume") from exc


def _cmd_run(args: Namespace) -> int:
    from .._io import check_output_dir
    from ..campaign.runner import describe_recomputed, run_campaign
    from ..campaign.summary import load_runs

    out = Path(args.out)
    created = _new_folders(out)
    with _refused(created, (SqpTanError, ValueError, OSError)):
        check_output_dir(out)  # before any work: a bad --out fails at once
        sc, ter = _scenario(args)
    policies = ("fisher", "straight") if args.policy == "both" else (args.policy,)
    t0 = time.perf_counter()
    with _campaign_errors(out, created, "finished run files are kept"):
        res = run_campaign(sc, policies, out, jobs=args.jobs, dask_address=args.dask,
                           resume=args.resume, progress=False if args.quiet else None,
                           accept_versions=args.accept_versions)
    if args.plots:
        from ..campaign.plots import save_campaign_figures

        groups = load_runs(f for p in policies for f in res.run_files[p])
        save_campaign_figures(out, res.summary, groups, ter)
    wall = time.perf_counter() - t0
    if res.recomputed and not args.quiet:
        print(f"{sum(res.recomputed.values())} run(s) recomputed: "
              f"{describe_recomputed(res.recomputed)}", file=sys.stderr)
    if not args.quiet:
        print(_table(res.summary))
        print(f"{res.computed} run(s) computed, {res.reused} reused; {wall:.1f} s; "
              f"results in {out}/ (summary.json, runs/*.npz"
              f"{', *.png' if args.plots else ''})")
    return 0


def _sweep_grid(args: Namespace) -> dict[str, list[Any]]:
    """The grid of ``sqp-tan sweep``: ``--grid``, else the ``[sweep]`` table of ``--config``."""
    from ..campaign.sweep import parse_grid, sweep_table

    if args.grid:
        return parse_grid(args.grid)
    # the file was read by load_scenario already (which reports an unreadable one)
    toml = args.config is not None and Path(args.config).suffix.lower() != ".json"
    table = sweep_table(args.config) if toml else None
    if table is not None:
        return table
    raise _InputError("sqp-tan sweep needs a grid: --grid KEY=V1,V2 ... or a [sweep] table "
                      "in --config")


def _cmd_sweep(args: Namespace) -> int:
    from .._io import check_output_dir
    from ..campaign.sweep import check_grid, plot_sweep, run_sweep

    out = Path(args.out)
    created = _new_folders(out)
    with _refused(created, (SqpTanError, ValueError, OSError)):
        sc, _ = _scenario(args)
        grid = _sweep_grid(args)
        points = check_grid(sc, grid)  # a bad grid fails before any work, and any folder
        check_output_dir(out)
    policies = ("fisher", "straight") if args.policy == "both" else (args.policy,)
    t0 = time.perf_counter()
    with _campaign_errors(out, created, "finished points and runs are kept"):
        res = run_sweep(sc, grid, policies, out, jobs=args.jobs, dask_address=args.dask,
                        resume=args.resume, progress=False if args.quiet else None,
                        accept_versions=args.accept_versions)
    if args.plots:
        plot_sweep(out, out / "sweep.png")
    if not args.quiet:
        for rec in res.points:
            c = rec["comparison"] or {}
            line = f"{rec['folder']}: "
            if c:
                line += (f"fisher/straight RMSE_h avg x{_fmt(c['rmse_horizontal_time_avg'], '.2f')}"
                         f"{_ci(c.get('rmse_horizontal_time_avg_interval'), '.2f')}, end "
                         f"x{_fmt(c['rmse_horizontal_final'], '.2f')}"
                         f"{_ci(c.get('rmse_horizontal_final_interval'), '.2f')}")
            print(line + f" ({rec['computed']} computed, {rec['reused']} reused)")
        print(f"{len(points)} point(s), {res.computed} run(s) computed, {res.reused} reused; "
              f"{time.perf_counter() - t0:.1f} s; results in {out}/ (sweep.json, sweep.csv"
              f"{', sweep.png' if args.plots else ''})")
    return 0


def _cmd_export(args: Namespace) -> int:
    from ..campaign.analysis import check_netcdf_target
    from ..campaign.gis import check_geojson_target

    if args.netcdf is None and args.geojson is None:
        raise _InputError("export needs --netcdf FILE, --geojson FILE or both")
    try:
        # before reading: a bad target fails at once
        if args.netcdf is not None:
            check_netcdf_target(args.netcdf, args.out)
        if args.geojson is not None:
            check_geojson_target(args.geojson, args.out)
            if (args.netcdf is not None
                    and Path(args.netcdf).resolve() == Path(args.geojson).resolve()):
                raise _InputError("--netcdf and --geojson name the same file")
    except SqpTanError as exc:
        raise _InputError(str(exc)) from exc
    geojson = _export_geojson(args) if args.geojson is not None else None
    if args.netcdf is not None:
        _export_netcdf(args)
    if geojson is not None:
        _write_export(args.geojson, geojson)
    return 0


def _export_geojson(args: Namespace) -> str:
    """The GeoJSON text of the campaign (refused, before anything is written, for a
    campaign that is not geo-referenced)."""
    import json

    from ..campaign.gis import campaign_geojson

    try:
        return json.dumps(campaign_geojson(args.out), allow_nan=False) + "\n"
    except SqpTanError as exc:
        raise _InputError(str(exc)) from exc


def _write_export(target: str | Path, text: str) -> None:
    from .._io import _describe_os_error, atomic_write

    try:
        path = atomic_write(Path(target), lambda fh: fh.write(text), binary=False,
                            suffix=".geojson")
    except OSError as exc:
        raise _InputError(f"cannot write {str(target)!r}: {_describe_os_error(exc)}; "
                          "an existing file there is left as it was") from exc
    logging.getLogger("sqp_tan").info("wrote %s", path)


def _export_netcdf(args: Namespace) -> None:
    from .._io import _describe_os_error
    from ..campaign.analysis import open_campaign, write_netcdf

    try:
        ds = open_campaign(args.out)
    except (ImportError, SqpTanError) as exc:
        raise _InputError(str(exc)) from exc
    try:
        path = write_netcdf(ds, args.netcdf)
    except SqpTanError as exc:
        raise _InputError(str(exc)) from exc
    except OSError as exc:  # e.g. a full disk: the temporary file is gone, the target intact
        raise _InputError(f"cannot write {str(args.netcdf)!r}: {_describe_os_error(exc)}; "
                          "an existing file there is left as it was") from exc
    logging.getLogger("sqp_tan").info("wrote %s (%s)", path, ", ".join(
        f"{d} {n}" for d, n in ds.sizes.items()))

#: a value that starts with "-" but is a number or a list of numbers ("-5e3", "-50000,700")
