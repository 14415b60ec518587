"""Monte Carlo campaigns: paired runs of several policies, saved, resumable, summarised.

A campaign flies ``K = sc.runs`` closed-loop runs (:func:`~sqp_tan.closed_loop.run_closed_loop`)
of every policy with **paired randomness**: run ``r`` of every policy uses the
same root ``SeedSequence(sc.seed, spawn_key=(r,))`` (that is
``SeedSequence(sc.seed).spawn(K)[r]``), from which the true initial state, the
true process and measurement noise, the filter's and the controller's streams
are drawn. So both policies see the same world, results do not depend on the
number of jobs or on the order in which runs finish, and a campaign can be
extended to more runs.

Every finished run is written atomically to ``<out>/runs/<policy>_<r:04d>.npz``
(temporary file in the same directory, then :func:`os.replace`); a rerun with
``resume=True`` keeps the files whose hash matches
(:func:`~sqp_tan.closed_loop.scenario_hash`: scenario, terrain data, options and
package version) and recomputes the rest, saying why
(:attr:`CampaignResult.recomputed`), so an interrupted campaign loses nothing it
had finished. The output folder is locked while a campaign writes into it, and
only the requested run files are ever replaced. ``summary.json`` is computed by
:func:`summarize` from the run files only.

Runs are spread over local processes with joblib (``jobs``) or, for big
campaigns, over a Dask cluster through joblib's ``dask`` backend
(``dask_address``; optional extra ``sqp_tan[dask]``; the workers need
``sqp_tan`` installed and, for a terrain file, the same path).

>>> import sqp_tan.experiments as ex
>>> ex.run_file_name("fisher", 3)
'fisher_0003.npz'
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import sys
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._io import OutputLock, atomic_write, check_output_dir, clean_stale_temps
from ._progress import advance, progress_bar
from ._validation import positive_int
from .closed_loop import ClosedLoopOptions, run_closed_loop, run_provenance, scenario_hash
from .errors import ParameterError, SqpTanWarning
from .policies import make_planner, policy_names
from .run_record import RunResult

log = logging.getLogger(__name__)

__all__ = [
    "CampaignResult",
    "run_campaign",
    "run_seed",
    "run_file_name",
    "summarize",
    "write_json_atomic",
    "load_runs",
    "check_resources",
    "estimate_run_memory",
    "estimate_run_file_size",
    "describe_recomputed",
    "DEFAULT_POLICIES",
]

DEFAULT_POLICIES = ("fisher", "straight")

logger = logging.getLogger(__name__)


def run_file_name(policy: str, r: int) -> str:
    """File name of run ``r`` of ``policy`` inside ``<out>/runs``."""
    return f"{policy}_{int(r):04d}.npz"


def run_seed(sc, r: int) -> np.random.SeedSequence:
    """Root seed of run ``r``: ``SeedSequence(sc.seed, spawn_key=(r,))``.

    Equal to ``SeedSequence(sc.seed).spawn(K)[r]`` for every ``K > r``.
    """
    return np.random.SeedSequence(int(sc.seed), spawn_key=(int(r),))


def _run_one(sc, policy: str, r: int, options) -> RunResult:
    """One run (a module-level function so that joblib/Dask can pickle it)."""
    return run_closed_loop(sc, policy, rng=run_seed(sc, r), run_index=r, options=options)


@dataclass(frozen=True)
class CampaignResult:
    """What :func:`run_campaign` did.

    Attributes
    ----------
    summary : dict
        The content of ``summary.json``.
    out : pathlib.Path
        Output directory.
    run_files : dict
        ``policy -> [Path of run r]`` for r = 0..K-1.
    computed : int
        Runs computed by this call.
    reused : int
        Finished runs found on disk and kept.
    recomputed : dict
        ``reason -> count`` of the run files found on disk and replaced (e.g.
        ``"terrain contents changed"``, ``"unreadable or incomplete"``,
        ``"fresh requested"``); runs that had no file are not counted here.
    """

    summary: dict
    out: Path
    run_files: dict
    computed: int
    reused: int
    recomputed: dict = field(default_factory=dict)


#: why a run file is not reused, by the provenance key that differs
_REASONS = {"scenario": "scenario changed", "terrain": "terrain contents changed",
            "options": "options changed", "version": "package version changed"}


def _stale_reason(path: Path, h: str, prov: dict, policy: str, r: int) -> str | None:
    """``None`` when ``path`` is a finished run of this campaign, else why not.

    The whole record is read (:meth:`RunResult.load`, which checks every array's
    CRC), not only its header fields: a file damaged anywhere is recomputed here
    rather than failing later in :func:`summarize`.
    """
    try:
        run = RunResult.load(path)
    except Exception:  # noqa: BLE001 - anything unreadable is simply not finished
        return "unreadable or incomplete"
    if run.policy != policy or run.run_index != r:
        return "not the run its name says"
    if run.scenario_hash == h:
        return None
    if not run.provenance:
        return "written by an older version"
    diff = [_REASONS[k] for k in _REASONS if run.provenance.get(k) != prov.get(k)]
    return ", ".join(diff) or "scenario changed"


def _local_cluster(distributed, address):
    """A process ``LocalCluster`` for ``address = "local"`` or ``"local:N"``, else ``None``."""
    if not isinstance(address, str) or address.split(":")[0] != "local":
        return None
    n_text = address[len("local:"):] if address.startswith("local:") else ""
    try:
        n = int(n_text) if n_text else (os.cpu_count() or 1)
    except ValueError:
        n = 0
    if n < 1:
        raise ParameterError(f"dask_address {address!r}: expected 'local' or 'local:N' with "
                             "N >= 1 worker processes")
    logger.info("starting a Dask LocalCluster of %d worker process(es)", n)
    return distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                    dashboard_address=None)


def _results(tasks: list, jobs: int, dask_address):
    """Yield finished :class:`RunResult` s in completion order."""
    from joblib import Parallel, delayed

    calls = [delayed(_run_one)(*t) for t in tasks]
    if dask_address is not None:
        try:
            import distributed
        except ImportError as exc:
            raise ParameterError(
                "dask_address needs the optional dask extra: pip install 'sqp_tan[dask]'"
            ) from exc
        from joblib import parallel_config

        cluster = _local_cluster(distributed, dask_address)
        own = not isinstance(dask_address, distributed.Client)
        try:
            client = (dask_address if not own else
                      distributed.Client(cluster if cluster is not None else dask_address))
            try:
                with parallel_config(backend="dask"):
                    yield from Parallel(n_jobs=-1, return_as="generator_unordered")(calls)
            finally:
                if own:
                    client.close()
        finally:
            if cluster is not None:
                cluster.close()
        return
    if jobs == 1 or len(calls) <= 1:
        for c in calls:
            fn, args, kw = c
            yield fn(*args, **kw)
        return
    yield from Parallel(n_jobs=jobs, return_as="generator_unordered")(calls)


# ----------------------------------------------------------------------------- resources
def estimate_run_memory(sc) -> int:
    """A rough upper estimate of one run's peak memory (bytes).

    The filter's particles and their working copies (``N``), the per-step
    records (``T``), and the planner's sensitivities of ``Ns`` particles over the
    horizon (``Ns T^2``) and its condensed QP (``T^2``).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    int
    """
    N, T, Ns = int(sc.N), int(sc.T), int(sc.Ns)
    return int(50e6 + 1000 * N + 2000 * (T + 1) + 200 * Ns * T * (T + 1) + 1000 * T * T)


def estimate_run_file_size(sc, options=None) -> int:
    """A rough upper estimate of one run file's size (bytes).

    Parameters
    ----------
    sc : Scenario
    options : ClosedLoopOptions, optional

    Returns
    -------
    int
    """
    options = options or ClosedLoopOptions()
    T = int(sc.T)
    snaps = min(int(options.n_snapshots), T + 1)
    m = min(int(options.snapshot_particles), int(sc.N))
    return int(20_000 + 1500 * (T + 1) + 7 * 8 * snaps * m)


def _gb(n: float) -> str:
    return f"{n / 1e9:.3g} GB"


def _available_memory() -> int | None:
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):  # pragma: no cover - not POSIX
        return None


def check_resources(sc, n_runs: int, runs_dir, *, jobs: int = 1, options=None) -> None:
    """Refuse, before any work, a campaign that cannot fit in memory or on disk.

    Parameters
    ----------
    sc : Scenario
    n_runs : int
        Run files the campaign will write.
    runs_dir : path-like
        Where they go (its free space is checked).
    jobs : int
        Runs held in memory at once.
    options : ClosedLoopOptions, optional

    Raises
    ------
    ParameterError
        With the estimate, what is available and what to lower.
    """
    mem = estimate_run_memory(sc)
    avail = _available_memory()
    held = max(1, int(jobs)) if jobs != -1 else (os.cpu_count() or 1)
    if avail is not None and mem * held > avail:
        at_once = f" ({held} at once: {_gb(mem * held)})" if held > 1 else ""
        raise ParameterError(
            f"a run with N={sc.N} particles, T={sc.T} steps and Ns={sc.Ns} needs about "
            f"{_gb(mem)} of memory{at_once}, more than the {_gb(avail)} available; "
            "lower N, T or Ns" + (" or jobs" if held > 1 else ""))
    disk = estimate_run_file_size(sc, options) * int(n_runs)
    try:
        free = shutil.disk_usage(runs_dir).free
    except OSError:  # pragma: no cover
        return
    if disk > free:
        raise ParameterError(
            f"{n_runs} run file(s) of T={sc.T} steps need about {_gb(disk)} of disk, more "
            f"than the {_gb(free)} free in {str(runs_dir)!r}; lower runs or T")


def run_campaign(sc, policies: str | Sequence[str] = DEFAULT_POLICIES, out="sqp_tan_out", *,
                 jobs: int = 1, dask_address=None, resume: bool = True, progress=None,
                 options: ClosedLoopOptions | None = None) -> CampaignResult:
    """Run (or resume) a paired Monte Carlo campaign and write ``summary.json``.

    The output folder is locked for the whole call (a second campaign on the
    same folder gets :class:`~sqp_tan.errors.OutputLockedError` naming the
    holder), checked writable and the memory and disk needs estimated before
    any run starts, and the temporary files of dead writers removed. Only the
    run files of the requested policies and runs are ever replaced; nothing
    else in ``out`` is deleted.

    Parameters
    ----------
    sc : Scenario
        The scenario; ``sc.runs`` runs per policy, root seed ``sc.seed``.
    policies : str or sequence of str
        A registered policy name or several (:func:`~sqp_tan.policies.policy_names`).
    out : path-like
        Output directory: ``runs/<policy>_<r:04d>.npz`` and ``summary.json``.
    jobs : int
        Local parallel processes (joblib; ``-1``: all cores; ``1``: in-process).
    dask_address : str or distributed.Client, optional
        Run on this Dask cluster instead (joblib's dask backend): a scheduler
        address (``"tcp://host:8786"``), a ``Client``, or ``"local"`` /
        ``"local:N"`` to start (and close afterwards) a ``LocalCluster`` of N
        single-threaded worker processes (default: one per core).
    resume : bool
        Keep the finished run files whose :func:`~sqp_tan.closed_loop.scenario_hash`
        matches: same scenario, terrain data, options and package version
        (default); ``False`` recomputes (and replaces) every requested run.
    progress : bool or None
        Show a tqdm progress bar; ``None``: only when stderr is a terminal.
    options : ClosedLoopOptions, optional
        Closed-loop settings (seeding rule, snapshots).

    Returns
    -------
    CampaignResult
    """
    from .scenario import Scenario

    if not isinstance(sc, Scenario):
        raise ParameterError(f"sc must be a Scenario; got {type(sc).__name__}")
    if isinstance(policies, str):
        policies = (policies,)
    try:
        policies = tuple(dict.fromkeys(policies))
    except TypeError:
        raise ParameterError(
            f"policies must be a policy name or a sequence of names; got {policies!r}"
        ) from None
    if not policies:
        raise ParameterError("policies must name at least one policy")
    for p in policies:
        if not isinstance(p, str):
            raise ParameterError(f"policies must be names (str); got {p!r}")
        if p not in policy_names():
            make_planner(p, sc)  # raises UnknownNameError listing the valid names
    if not isinstance(jobs, (int, np.integer)) or isinstance(jobs, bool) or jobs == 0 \
            or jobs < -1:
        raise ParameterError(f"jobs must be a positive integer or -1; got {jobs!r}")
    if options is not None and not isinstance(options, ClosedLoopOptions):
        raise ParameterError(
            f"options must be a ClosedLoopOptions; got {type(options).__name__}")
    options = options or ClosedLoopOptions()
    K = positive_int("runs", sc.runs)
    sc.check_on_map()
    out = check_output_dir(out)
    runs_dir = out / "runs"
    with OutputLock(out, " ".join(sys.argv)):
        for d in (out, runs_dir):
            clean_stale_temps(d)
        check_resources(sc, K * len(policies), runs_dir, jobs=jobs, options=options)
        return _campaign_locked(sc, policies, out, K, jobs, dask_address, resume, progress,
                                options)


def _campaign_locked(sc, policies, out: Path, K: int, jobs, dask_address, resume, progress,
                     options) -> CampaignResult:
    runs_dir = out / "runs"
    prov = run_provenance(sc, options)
    h = scenario_hash(sc, options)
    files = {p: [runs_dir / run_file_name(p, r) for r in range(K)] for p in policies}
    todo, reused = [], 0
    recomputed: dict[str, int] = {}
    for p in policies:
        for r, f in enumerate(files[p]):
            if f.exists():
                why = _stale_reason(f, h, prov, p, r) if resume else "fresh requested"
                if why is None:
                    reused += 1
                    continue
                recomputed[why] = recomputed.get(why, 0) + 1
                if why == "unreadable or incomplete":
                    warnings.warn(f"{f} is incomplete or unreadable; recomputing it",
                                  SqpTanWarning, stacklevel=3)
                elif why == "not the run its name says":
                    warnings.warn(f"{f} holds another run than its name says; recomputing it",
                                  SqpTanWarning, stacklevel=3)
            todo.append((sc, p, r, options))
    stale = {k: v for k, v in recomputed.items()
             if k not in ("unreadable or incomplete", "fresh requested",
                          "not the run its name says")}
    if stale:
        warnings.warn(f"{sum(stale.values())} run file(s) from another scenario or version "
                      f"recomputed: {describe_recomputed(stale)}", SqpTanWarning,
                      stacklevel=3)
    # interleave policies so that a partial campaign has both halves of many pairs
    todo.sort(key=lambda t: (t[2], policies.index(t[1])))
    bar = progress_bar(len(todo), progress)
    if todo:
        logger.info("%d run(s) to compute, %d reused, in %s", len(todo), reused, runs_dir)
    computed = 0
    try:
        for res in _results(todo, jobs, dask_address):
            res.save(runs_dir / run_file_name(res.policy, res.run_index))
            computed += 1
            advance(bar)
            logger.debug("run %s %d written", res.policy, res.run_index)
    finally:
        if bar is not None:
            bar.close()
    all_files = [f for p in policies for f in files[p]]
    n_conv = getattr(sc, "converged_n", None)
    converged = (converged_summary(sc, files, n_conv, jobs=jobs, options=options)
                 if n_conv else None)
    summary = summarize(all_files, converged=converged)
    for msg in summary.get("warnings", []):
        warnings.warn(msg, SqpTanWarning, stacklevel=3)
    write_json_atomic(out / "summary.json", summary)
    return CampaignResult(summary=summary, out=out, run_files=files, computed=computed,
                          reused=reused, recomputed=recomputed)


def describe_recomputed(recomputed: dict) -> str:
    """``"3 terrain contents changed, 1 unreadable or incomplete"`` (largest first).

    Parameters
    ----------
    recomputed : dict
        :attr:`CampaignResult.recomputed`.

    Returns
    -------
    str
    """
    items = sorted(recomputed.items(), key=lambda kv: (-kv[1], kv[0]))
    if len(items) == 1:
        return items[0][0]
    return ", ".join(f"{n} {why}" for why, n in items)


# ----------------------------------------------------------------------------- summary
def load_runs(run_files: Iterable) -> dict[str, list[RunResult]]:
    """Load run files, grouped by policy and sorted by run index."""
    groups: dict[str, list[RunResult]] = {}
    for f in run_files:
        r = RunResult.load(f)
        groups.setdefault(r.policy, []).append(r)
    for p in groups:
        groups[p].sort(key=lambda r: r.run_index)
    return groups


def _clean(v):
    """JSON-safe plain Python (non-finite floats become null)."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if isinstance(v, np.ndarray):
        return _clean(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return v if math.isfinite(v) else None
    return v


def _flight_models(scen: dict):
    """``(dynamics, altimeter, P0)`` of a run's scenario dict, or ``None`` when it
    cannot be rebuilt here (e.g. a user's dynamics not registered, a moved map)."""
    from .measurement import Altimeter
    from .scenario import Scenario

    names = set(Scenario.keys())
    try:
        sc = Scenario(**{k: v for k, v in scen.items() if k in names})
        return sc.dynamics_model(), Altimeter(sc.terrain_model(), sc.R), sc.P0
    except Exception as exc:  # noqa: BLE001 - the summary must not fail on this
        log.warning("Monte Carlo PCRB not computed: the scenario's models could not be "
                    "rebuilt (%s: %s)", type(exc).__name__, exc)
        return None


def _mc_pcrb(runs: list[RunResult], models) -> dict[str, Any] | None:
    """``sqrt(diag J^-1)`` of the Monte Carlo PCRB over the runs' true states."""
    if models is None:
        return None
    from .pcrb import monte_carlo_pcrb

    dyn, meas, P0 = models
    X = np.stack([r.x_true for r in runs])
    U = np.stack([r.u for r in runs])
    M = np.stack([r.measured for r in runs])
    Ji = np.linalg.inv(monte_carlo_pcrb(dyn, meas, P0, X, U, M))
    return {"x1": np.sqrt(Ji[:, 0, 0]), "x2": np.sqrt(Ji[:, 1, 1]),
            "horizontal": np.sqrt(Ji[:, 0, 0] + Ji[:, 1, 1])}


_PCRB_DEFINITIONS = {
    "pcrb_mc_std": "posterior CRB (Tichavsky et al. 1998) of the policy, expectations over "
                   "the runs' true states: sqrt(diag J^-1); the bound on the RMSE",
    "pcrb_std": "filter-conditioned: the mean over runs of sqrt(diag J_r^-1), J_r the same "
                "recursion over run r's own filter particles; not the bound",
}


def _policy_summary(runs: list[RunResult], models=None) -> dict[str, Any]:
    E = np.stack([r.error for r in runs])                         # (K, T+1, 6)
    rmse_x1 = np.sqrt(np.mean(E[..., 0] ** 2, axis=0))
    rmse_x2 = np.sqrt(np.mean(E[..., 1] ** 2, axis=0))
    rmse_h = np.sqrt(np.mean(E[..., 0] ** 2 + E[..., 1] ** 2, axis=0))
    pcrb = np.stack([r.pcrb_std for r in runs])                   # (K, T+1, 6)
    jinv = np.stack([np.linalg.inv(r.J) for r in runs])
    pcrb_h = np.mean(np.sqrt(jinv[..., 0, 0] + jinv[..., 1, 1]), axis=0)
    miss = np.array([r.target_miss for r in runs])
    miss_h = np.array([r.target_miss_horizontal for r in runs])
    nit = np.concatenate([r.scp_nit for r in runs]).astype(float)
    nees = np.stack([r.nees for r in runs])                       # (K, T+1)
    run_median = np.median(nees, axis=1)
    events: dict[str, int] = {}
    for r in runs:
        for k, v in r.events.items():
            events[k] = events.get(k, 0) + int(v)
    succ = np.concatenate([r.scp_success for r in runs])
    n_meas = sum(r.z.shape[0] for r in runs)
    trouble = sum(events.get(k, 0) for k in _FILTER_TROUBLE)
    fell_back = float(np.mean(np.concatenate([r.fallback for r in runs]) != 0))
    steps = np.concatenate([r.step_time for r in runs])
    scp_t = np.concatenate([r.scp_time for r in runs])
    solver_t = np.concatenate([r.solver_time for r in runs])
    return {
        "runs": len(runs),
        "run_indices": [r.run_index for r in runs],
        "rmse": {"x1": rmse_x1, "x2": rmse_x2, "horizontal": rmse_h},
        "pcrb_std": {"x1": pcrb[:, :, 0].mean(axis=0), "x2": pcrb[:, :, 1].mean(axis=0),
                     "horizontal": pcrb_h},
        "pcrb_mc_std": _mc_pcrb(runs, models),
        "pcrb_definitions": _PCRB_DEFINITIONS,
        "rmse_horizontal_final": rmse_h[-1],
        "rmse_horizontal_time_avg": rmse_h.mean(),
        "target_miss_m": {"mean": miss.mean(), "median": np.median(miss),
                          "metric": "3-D distance of the true final position to the target"},
        "target_miss_horizontal_m": {"mean": miss_h.mean(), "median": np.median(miss_h)},
        "scp_iterations": {"median": np.median(nit), "max": nit.max(),
                           "mean": nit.mean(), "first_step_median":
                           np.median([r.scp_nit[0] for r in runs])},
        "scp_success_rate": succ.mean(),
        "nees": {
            "definition": "horizontal position, e^T P^-1 e / 2: a consistent filter has "
                          "mean 1 and median ln 2 = 0.69 (chi^2_2 / 2)",
            "mean": nees.mean(axis=0),
            "median": np.median(nees, axis=0),
            "consistent_values": {"mean": 1.0, "median": math.log(2.0)},
            "pooled_mean": nees.mean(),
            "run_median": run_median,
            "median_of_run_medians": np.median(run_median),
        },
        "events": events,
        "estimator": _estimator_summary(runs, events),
        "health": {
            "definition": "share of measurement steps where the filter collapsed or "
                          "rejected the measurement; share of control steps that fell back",
            "filter_trouble_rate": trouble / max(1, n_meas),
            "fallback_rate": fell_back,
        },
        "time_s": {
            "total": float(sum(r.wall_time for r in runs)),
            "step_median": float(np.median(steps)),
            "run_median": float(np.median([r.wall_time for r in runs])),
            "scp_total": float(np.nansum(scp_t)),
            "solver_total": float(np.nansum(solver_t)),
        },
    }


def _estimator_summary(runs: list[RunResult], events: dict) -> dict[str, Any]:
    """The estimator of a policy's runs: what it was (the first run's record) and
    what it did (counters summed over the runs, ESS after the updates)."""
    recs = [r.estimator for r in runs if r.estimator]
    first = recs[0] if recs else {}
    diag: dict[str, int] = {}
    for rec in recs:
        for k, v in rec.get("diagnostics", {}).items():
            diag[k] = diag.get(k, 0) + int(v)
    ess = np.concatenate([r.ess for r in runs])
    n = first.get("n_particles") or runs[0].scenario.get("N")
    out: dict[str, Any] = {
        "name": first.get("name", runs[0].scenario.get("estimator", "pf")),
        "class": first.get("class"),
        "n_particles": n,
        "planning_set": first.get("planning_set", runs[0].scenario.get("planning_set")),
        "options": first.get("options", {}),
        "diagnostics": diag,
        "ess_after_update": {"min": float(np.nanmin(ess)), "median": float(np.nanmedian(ess)),
                             "min_fraction": float(np.nanmin(ess)) / n if n else None},
        "resampled_steps": int(sum(int(np.sum(r.resampled)) for r in runs)),
        "collapse_detections": int(events.get("filter_collapse_detected", 0)),
        "reinitializations": int(events.get("filter_reinitialized", 0)),
    }
    stds = [rec["extra"]["linear_std"] for rec in recs
            if (rec.get("extra") or {}).get("linear_std") is not None]
    if stds:
        out["linear_std_final_median"] = np.median(np.asarray(stds, float), axis=0)
    return out


#: events that mean a measurement did not inform the filter as it should
_FILTER_TROUBLE = ("filter_collapse_detected", "filter_collapse_error", "measurement_outlier")
#: above this share of steps, a campaign's results are flagged as unreliable
HEALTH_THRESHOLD = 0.5


def _health_warnings(policies: dict) -> list[str]:
    out = []
    for name, p in policies.items():
        h = p["health"]
        if h["filter_trouble_rate"] > HEALTH_THRESHOLD:
            out.append(
                f"{name}: the filter collapsed or rejected the measurement at "
                f"{100 * h['filter_trouble_rate']:.0f}% of the steps; its estimates are not "
                "trustworthy (check R, the terrain and the start)")
        if h["fallback_rate"] > HEALTH_THRESHOLD:
            out.append(
                f"{name}: the planner fell back at {100 * h['fallback_rate']:.0f}% of the "
                "steps (see the scp_status of the run files)")
    return out


def _converged_one(sc, path, n: int, options):
    """One run's converged re-run (module level: joblib pickles it)."""
    from .fixed_flight import converged_errors

    run = RunResult.load(path)
    return run.policy, run.run_index, converged_errors(sc, run, n, options=options)


def converged_summary(sc, run_files: dict, n_particles: int, *, jobs: int = 1,
                      options: ClosedLoopOptions | None = None) -> dict[str, Any]:
    """The converged-filter yardstick of a campaign, per policy.

    Every run's recorded controls and readings are filtered again by the
    scenario's estimator with ``n_particles`` particles
    (:func:`~sqp_tan.fixed_flight.converged_errors`: :func:`~sqp_tan.fixed_flight.estimate`,
    the closed loop's gate, a stream of its own per run index); the RMSE of those
    estimates over the runs is what a filter that has converged in ``N`` would
    reach on the same flights.

    Parameters
    ----------
    sc : Scenario
        The campaign's scenario.
    run_files : dict
        ``policy -> [run file]`` (as :attr:`CampaignResult.run_files`).
    n_particles : int
        Particles of the re-run (e.g. 10^5).
    jobs : int
        Local parallel processes (joblib; 1: in-process).
    options : ClosedLoopOptions, optional
        The gate's settings.

    Returns
    -------
    dict
        ``policy -> {"estimator", "n_particles", "runs", "rmse": {"x1", "x2",
        "horizontal"}, "rmse_horizontal_time_avg", "rmse_horizontal_final",
        "definition"}`` (the ``converged`` entry of ``summary.json``'s policies).
    """
    from joblib import Parallel, delayed

    n = positive_int("converged_n", n_particles)
    calls = [delayed(_converged_one)(sc, f, n, options)
             for files in run_files.values() for f in files]
    if jobs == 1 or len(calls) <= 1:
        done = [fn(*a, **kw) for fn, a, kw in calls]
    else:
        done = Parallel(n_jobs=jobs)(calls)
    errors: dict[str, list] = {}
    for policy, _r, e in sorted(done, key=lambda t: (t[0], t[1])):
        errors.setdefault(policy, []).append(e)
    out = {}
    for policy, es in errors.items():
        E = np.stack(es)                                            # (K, T+1, 6)
        rmse_h = np.sqrt(np.mean(E[..., 0] ** 2 + E[..., 1] ** 2, axis=0))
        out[policy] = {
            "definition": "RMSE over the runs of the scenario's estimator re-run with "
                          "n_particles particles on each run's recorded controls and "
                          "readings (its own random stream)",
            "estimator": str(sc.estimator),
            "n_particles": n,
            "runs": int(E.shape[0]),
            "rmse": {"x1": np.sqrt(np.mean(E[..., 0] ** 2, axis=0)),
                     "x2": np.sqrt(np.mean(E[..., 1] ** 2, axis=0)),
                     "horizontal": rmse_h},
            "rmse_horizontal_time_avg": rmse_h.mean(),
            "rmse_horizontal_final": rmse_h[-1],
        }
    return out


def summarize(run_files: Iterable, scenario: dict | None = None, *,
              converged: dict | None = None) -> dict[str, Any]:
    """The campaign summary (the content of ``summary.json``) from run files alone.

    Parameters
    ----------
    run_files : iterable of path-like
        Run files written by :meth:`~sqp_tan.run_record.RunResult.save` (any
        policies; all from the same scenario).
    scenario : dict, optional
        Scenario dict to report; default the one stored in the run files, with
        ``runs`` set to the number of runs found per policy.
    converged : dict, optional
        :func:`converged_summary` of the same runs: each policy's block goes in
        as its ``converged`` entry.

    Returns
    -------
    dict
        ``{"scenario": {...}, "policies": {name: {...}}, "comparison": {...}}``
        with the keys listed in docs/contracts.md: ``rmse.horizontal``,
        final and time-averaged horizontal RMSE, NEES (pooled mean per step and
        per-run medians, robust to a collapsed run), event counts, ``health``
        (the share of steps where the filter collapsed or rejected the
        measurement, and where the planner fell back; ``warnings`` lists the
        policies where either is above :data:`HEALTH_THRESHOLD`, and an
        implausible flight speed,
        :meth:`~sqp_tan.scenario.Scenario.implausible_speed`), target miss
        (3-D, and horizontal as an extra) and, when both ``fisher`` and
        ``straight`` are present, ``fisher / straight`` ratios. Every number
        except those under ``time_s`` is a deterministic function of the run
        files.

    Raises
    ------
    ValueError
        No run files, or runs of different scenarios.
    """
    groups = load_runs(run_files)
    if not groups:
        raise ValueError("summarize needs at least one run file")
    hashes = {r.scenario_hash for g in groups.values() for r in g}
    if len(hashes) > 1:
        raise ValueError(f"run files come from different scenarios (hashes {sorted(hashes)})")
    first = next(iter(groups.values()))[0]
    scen = dict(scenario if scenario is not None else first.scenario)
    scen["runs"] = max(len(g) for g in groups.values())
    scen["scenario_hash"] = first.scenario_hash
    models = _flight_models(first.scenario)
    policies = {p: _policy_summary(groups[p], models) for p in sorted(groups)}
    for p, block in (converged or {}).items():
        if p in policies:
            policies[p]["converged"] = block
    summary: dict[str, Any] = {"scenario": scen, "policies": policies}
    alarms = _health_warnings(policies)
    from .scenario import implausible_speed

    try:
        fast = implausible_speed(scen["m0"], scen["target"], scen["T"], scen["dt"])
    except (KeyError, TypeError, ValueError):  # a foreign scenario dict: nothing to say
        fast = None
    if fast is not None:
        alarms.insert(0, fast)
    if alarms:
        summary["warnings"] = alarms
    if "fisher" in policies and "straight" in policies:
        f, s = policies["fisher"], policies["straight"]

        def ratio(a, b):
            return float(a) / float(b) if float(b) != 0 else float("nan")

        summary["comparison"] = {
            "definition": "fisher / straight",
            "rmse_horizontal_time_avg": ratio(f["rmse_horizontal_time_avg"],
                                              s["rmse_horizontal_time_avg"]),
            "rmse_horizontal_final": ratio(f["rmse_horizontal_final"],
                                           s["rmse_horizontal_final"]),
            "target_miss_mean": ratio(f["target_miss_m"]["mean"], s["target_miss_m"]["mean"]),
        }
    try:
        from . import __version__
    except ImportError:  # pragma: no cover
        __version__ = "unknown"
    summary["sqp_tan_version"] = __version__
    return _clean(summary)


def write_json_atomic(path, data) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically (temp file + os.replace)."""
    text = json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n"
    return atomic_write(path, lambda fh: fh.write(text), binary=False, suffix=".json")

