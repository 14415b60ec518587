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
:func:`summarize` from the run files only (:mod:`sqp_tan.campaign_summary`,
re-exported here with :func:`load_runs`).

Runs are spread over local processes with joblib (``jobs``) or, for big
campaigns, over a Dask cluster through joblib's ``dask`` backend
(``dask_address``; optional extra ``sqp_tan[dask]``; the workers need
``sqp_tan`` installed and, for a terrain file, the same path).

>>> import sqp_tan.experiments as ex
>>> ex.run_file_name("fisher", 3)
'fisher_0003.npz'
"""

from __future__ import annotations

import logging
import os
import shutil
import sys
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._io import OutputLock, check_output_dir, clean_stale_temps
from .._progress import advance, progress_bar
from .._validation import available_memory, check_memory, compact_repr, flag, positive_int
from .._workers import parent_marked, watch_parent
from ..errors import ParameterError, SqpTanWarning
from ..estimation.estimators import estimator_name
from ..loop.closed_loop import ClosedLoopOptions, run_closed_loop, run_provenance, scenario_hash
from ..loop.provenance import version_changes
from ..loop.record import RunResult
from ..planning.policies import make_planner, policy_names
from ..planning.status import TextEnum
from .dask_address import check_dask_address, connect, local_cluster
from .summary import HEALTH_THRESHOLD, rmse_over_runs, summarize, write_json_atomic
from .terrain_paths import TERRAIN_PATHS_KEY, terrain_paths

if TYPE_CHECKING:
    from distributed import Client

    from .._typing import PathLike
    from .scenario import Scenario

__all__ = [
    "CampaignResult",
    "run_campaign",
    "run_seed",
    "run_file_name",
    "RunFileVerdict",
    "check_resources",
    "estimate_run_memory",
    "estimate_run_file_size",
    "describe_recomputed",
    "DEFAULT_POLICIES",
    "HEALTH_THRESHOLD",
]

DEFAULT_POLICIES = ("fisher", "straight")

logger = logging.getLogger(__name__)


def run_file_name(policy: str, r: int) -> str:
    """File name of run ``r`` of ``policy`` inside ``<out>/runs``."""
    return f"{policy}_{int(r):04d}.npz"


def run_seed(sc: Scenario, r: int) -> np.random.SeedSequence:
    """Root seed of run ``r``: ``SeedSequence(sc.seed, spawn_key=(r,))``.

    Equal to ``SeedSequence(sc.seed).spawn(K)[r]`` for every ``K > r``.
    """
    return np.random.SeedSequence(int(sc.seed), spawn_key=(int(r),))


def _run_one(sc: Scenario, policy: str, r: int, options: ClosedLoopOptions | None
             ) -> RunResult:
    """One run (a module-level function so that joblib/Dask can pickle it)."""
    watch_parent()  # a local worker ends with its campaign (kill -9 leaves no orphans)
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

    def __repr__(self) -> str:
        return compact_repr(
            self, ["out", "computed", "reused", "recomputed", "run_files", "summary"])


class RunFileVerdict(TextEnum):
    """Why a run file found on disk is not reused (its value is the message)."""

    UNREADABLE = "unreadable or incomplete"
    MISLABELLED = "not the run its name says"
    OLDER_VERSION = "written by an older version"
    DEPENDENCIES_CHANGED = "numerical dependencies changed"
    FRESH_REQUESTED = "fresh requested"
    SCENARIO_CHANGED = "scenario changed"
    TERRAIN_CHANGED = "terrain contents changed"
    OPTIONS_CHANGED = "options changed"
    VERSION_CHANGED = "package version changed"


#: why a run file is not reused, by the provenance key that differs
_REASONS = {"scenario": RunFileVerdict.SCENARIO_CHANGED,
            "terrain": RunFileVerdict.TERRAIN_CHANGED,
            "options": RunFileVerdict.OPTIONS_CHANGED,
            "version": RunFileVerdict.VERSION_CHANGED}
#: verdicts that are not a change of scenario or version (no "from another scenario" warning)
_NOT_STALE = (RunFileVerdict.UNREADABLE, RunFileVerdict.FRESH_REQUESTED,
              RunFileVerdict.MISLABELLED)


def _recompute_key(verdicts: tuple) -> str:
    """The key of :attr:`CampaignResult.recomputed`: the verdict, or several joined."""
    return verdicts[0] if len(verdicts) == 1 else ", ".join(verdicts)


def _stale_reasons(path: Path, h: str, prov: dict, policy: str, r: int,
                   accept_versions: bool = False, changes: dict | None = None) -> tuple:
    """``()`` when ``path`` is a finished run of this campaign, else the
    :class:`RunFileVerdict` s that say why not.

    The whole record is read (:meth:`RunResult.load`, which checks every array's
    CRC), not only its header fields: a file damaged anywhere is recomputed here
    rather than failing later in :func:`summarize`.
    """
    try:
        run = RunResult.load(path)
    except Exception:  # noqa: BLE001 - anything unreadable is simply not finished
        return (RunFileVerdict.UNREADABLE,)
    if run.policy != policy or run.run_index != r:
        return (RunFileVerdict.MISLABELLED,)
    if run.scenario_hash == h:
        moved = {} if accept_versions else version_changes(run.versions)
        if moved:
            if changes is not None:
                changes.update(moved)
            return (RunFileVerdict.DEPENDENCIES_CHANGED,)
        return ()
    if not run.provenance:
        return (RunFileVerdict.OLDER_VERSION,)
    diff = tuple(v for k, v in _REASONS.items() if run.provenance.get(k) != prov.get(k))
    return diff or (RunFileVerdict.SCENARIO_CHANGED,)


def _results(tasks: list[tuple[Any, ...]], jobs: int, dask_address: str | Client | None
             ) -> Iterator[RunResult]:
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

        cluster = local_cluster(distributed, dask_address)
        own = not isinstance(dask_address, distributed.Client)
        try:
            client = dask_address if not own else connect(distributed, cluster, dask_address)
            try:
                with parallel_config(backend="dask"):
                    yield from Parallel(n_jobs=-1, return_as="generator_unordered")(calls)
            finally:
                if own:
                    client.close()  # type: ignore[union-attr]
        finally:
            if cluster is not None:
                cluster.close()
        return
    yield from _local_results(calls, jobs)


def _local_results(calls: list[Any], jobs: int) -> Iterator[Any]:
    """Results of joblib ``delayed`` calls in completion order: in this process for
    ``jobs == 1`` (or a single call), else over ``jobs`` local processes."""
    from joblib import Parallel

    if jobs == 1 or len(calls) <= 1:
        for fn, args, kw in calls:
            yield fn(*args, **kw)
        return
    with parent_marked():  # the workers spawned now end when this process dies
        yield from Parallel(n_jobs=jobs, return_as="generator_unordered")(calls)


# ----------------------------------------------------------------------------- resources
def estimate_run_memory(sc: Scenario) -> int:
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


def estimate_run_file_size(sc: Scenario, options: ClosedLoopOptions | None = None) -> int:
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


def check_resources(sc: Scenario, n_runs: int, runs_dir: PathLike, *, jobs: int = 1,
                    options: ClosedLoopOptions | None = None) -> None:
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
    avail = available_memory()
    held = max(1, int(jobs)) if jobs != -1 else (os.cpu_count() or 1)
    if avail is not None and mem * held > avail:
        at_once = f" ({held} at once: {_gb(mem * held)})" if held > 1 else ""
        raise ParameterError(
            f"a run with N={sc.N} particles, T={sc.T} steps and Ns={sc.Ns} needs about "
            f"{_gb(mem)} of memory{at_once}, more than the {_gb(avail)} available; "
            "lower N, T or Ns" + (" or jobs" if held > 1 else ""))
    n_conv = getattr(sc, "converged_n", None)
    if n_conv:  # the converged re-runs come after every run: judged before the first
        check_memory(held * estimate_run_memory(sc.replace(N=int(n_conv))),
                     f"the converged re-run with converged_n={n_conv} particles"
                     + (f" ({held} at once)" if held > 1 else ""),
                     "lower converged_n" + (" or jobs" if held > 1 else ""), avail)
    disk = estimate_run_file_size(sc, options) * int(n_runs)
    try:
        free = shutil.disk_usage(runs_dir).free
    except OSError:  # pragma: no cover
        return
    if disk > free:
        raise ParameterError(
            f"{n_runs} run file(s) of T={sc.T} steps need about {_gb(disk)} of disk, more "
            f"than the {_gb(free)} free in {str(runs_dir)!r}; lower runs or T")


def check_fisher_beta(policies: Sequence[str], sc: Scenario) -> None:
    """Refuse the ``fisher`` policy with ``beta = 0``: it would fly the straight policy
    under the name ``fisher`` (and a paired comparison would compare it with itself)."""
    if isinstance(policies, str):
        policies = (policies,)
    if "fisher" in policies and float(sc.beta) == 0.0:
        raise ParameterError(
            "policy 'fisher' with beta=0 has no Fisher term and would fly the straight "
            "policy under the name 'fisher'; give beta > 0 (e.g. --beta 0.01) or fly "
            "only the policy 'straight' (--policy straight)")


def run_campaign(sc: Scenario, policies: str | Sequence[str] = DEFAULT_POLICIES,
                 out: PathLike = "sqp_tan_out", *, jobs: int = 1,
                 dask_address: str | Client | None = None, resume: bool = True,
                 progress: bool | None = None,
                 options: ClosedLoopOptions | None = None,
                 accept_versions: bool = False) -> CampaignResult:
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
        Keep the finished run files whose :func:`~sqp_tan.loop.provenance.scenario_hash`
        matches (same scenario, terrain data, options and package version) and that
        were flown with the same numerical dependencies (numpy, scipy, cvxpy, osqp,
        clarabel, numba, Python, platform; a file that recorded none, written before
        0.2, is reused as it is) (default); ``False`` recomputes (and replaces)
        every requested run.
    progress : bool or None
        Show a tqdm progress bar; ``None``: only when stderr is a terminal.
    options : ClosedLoopOptions, optional
        Closed-loop settings (seeding rule, snapshots).
    accept_versions : bool
        Reuse run files flown with other versions of the numerical dependencies
        (default ``False``: they are recomputed, with a warning naming the versions).

    Returns
    -------
    CampaignResult
    """
    from .scenario import Scenario
    from .terrain_cache import forget_file_digests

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
    check_fisher_beta(policies, sc)
    check_dask_address(dask_address, estimate_run_memory(sc))
    if not isinstance(jobs, (int, np.integer)) or isinstance(jobs, bool) or jobs == 0 \
            or jobs < -1:
        raise ParameterError(f"jobs must be a positive integer or -1; got {jobs!r}")
    if options is not None and not isinstance(options, ClosedLoopOptions):
        raise ParameterError(
            f"options must be a ClosedLoopOptions; got {type(options).__name__}")
    options = options or ClosedLoopOptions()
    resume, accept_versions = flag("resume", resume), flag("accept_versions", accept_versions)
    if progress is not None:
        progress = flag("progress", progress)
    K = positive_int("runs", sc.runs)
    forget_file_digests()  # a map edited in place since the last campaign is read again
    sc.check_on_map()
    out = check_output_dir(out)
    runs_dir = out / "runs"
    with OutputLock(out, " ".join(sys.argv)):
        for d in (out, runs_dir):
            clean_stale_temps(d)
        check_resources(sc, K * len(policies), runs_dir, jobs=jobs, options=options)
        return _campaign_locked(sc, policies, out, K, jobs, dask_address, resume, progress,
                                options, accept_versions)


def _campaign_locked(sc: Scenario, policies: Sequence[str], out: Path, K: int, jobs: int,
                     dask_address: str | Client | None, resume: bool, progress: bool | None,
                     options: ClosedLoopOptions | None,
                     accept_versions: bool = False) -> CampaignResult:
    runs_dir = out / "runs"
    prov = run_provenance(sc, options)
    h = scenario_hash(sc, options)
    files = {p: [runs_dir / run_file_name(p, r) for r in range(K)] for p in policies}
    todo, reused = [], 0
    recomputed: dict[str, int] = {}
    changes: dict[str, tuple] = {}
    for p in policies:
        for r, f in enumerate(files[p]):
            if f.exists():
                why = (_stale_reasons(f, h, prov, p, r, accept_versions, changes) if resume
                       else (RunFileVerdict.FRESH_REQUESTED,))
                if not why:
                    reused += 1
                    continue
                key = _recompute_key(why)
                recomputed[key] = recomputed.get(key, 0) + 1
                if RunFileVerdict.UNREADABLE in why:
                    warnings.warn(f"{f} is incomplete or unreadable; recomputing it",
                                  SqpTanWarning, stacklevel=3)
                elif RunFileVerdict.MISLABELLED in why:
                    warnings.warn(f"{f} holds another run than its name says; recomputing it",
                                  SqpTanWarning, stacklevel=3)
            todo.append((sc, p, r, options))
    if changes:
        moved = ", ".join(f"{k} {a} -> {b}" for k, (a, b) in sorted(changes.items()))
        warnings.warn(f"run files written with other versions of the numerical dependencies "
                      f"({moved}) are recomputed: those versions can move the numbers; pass "
                      "--accept-versions (accept_versions=True) to reuse them",
                      SqpTanWarning, stacklevel=3)
    stale = {k: v for k, v in recomputed.items() if k not in _NOT_STALE}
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
    paths = terrain_paths(str(sc.terrain), out, prov["terrain"])
    if paths is not None:
        summary["scenario"][TERRAIN_PATHS_KEY] = paths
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
def _converged_one(sc: Scenario, path: PathLike, n: int, options: ClosedLoopOptions | None
                   ) -> tuple[str, int, np.ndarray]:
    """One run's converged re-run (module level: joblib pickles it)."""
    from ..loop.fixed_flight import converged_errors

    run = RunResult.load(path)
    return run.policy, run.run_index, converged_errors(sc, run, n, options=options)


def converged_summary(sc: Scenario, run_files: dict[str, list[Path]], n_particles: int, *,
                      jobs: int = 1,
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
    from joblib import delayed

    n = positive_int("converged_n", n_particles)
    calls = [delayed(_converged_one)(sc, f, n, options)
             for files in run_files.values() for f in files]
    done = list(_local_results(calls, jobs))
    errors: dict[str, list] = {}
    for policy, _r, e in sorted(done, key=lambda t: (t[0], t[1])):
        errors.setdefault(policy, []).append(e)
    out = {}
    for policy, es in errors.items():
        E = np.stack(es)                                            # (K, T+1, n_x)
        rmse = rmse_over_runs(E, sc.layout.horizontal)
        rmse_h = rmse["horizontal"]
        out[policy] = {
            "definition": "RMSE over the runs of the scenario's estimator re-run with "
                          "n_particles particles on each run's recorded controls and "
                          "readings (its own random stream)",
            "estimator": estimator_name(sc),
            "n_particles": n,
            "runs": int(E.shape[0]),
            "rmse": rmse,
            "rmse_horizontal_time_avg": rmse_h.mean(),
            "rmse_horizontal_final": rmse_h[-1],
        }
    return out
