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
``resume=True`` keeps the files whose scenario hash matches and recomputes the
rest, so an interrupted campaign loses nothing it had finished. ``summary.json``
(DESIGN.md section 4) is computed by :func:`summarize` from the run files only.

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
import math
import sys
import warnings
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ._io import atomic_write
from ._validation import positive_int
from .closed_loop import (
    ClosedLoopOptions,
    RunResult,
    make_planner,
    policy_names,
    run_closed_loop,
    scenario_hash,
)
from .errors import ParameterError, SqpTanWarning

__all__ = [
    "CampaignResult",
    "run_campaign",
    "run_seed",
    "run_file_name",
    "summarize",
    "write_json_atomic",
    "load_runs",
    "DEFAULT_POLICIES",
]

DEFAULT_POLICIES = ("fisher", "straight")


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
    """

    summary: dict
    out: Path
    run_files: dict
    computed: int
    reused: int


def _is_finished(path: Path, h: str, policy: str, r: int) -> bool:
    """A complete run file of this scenario, policy and run index?

    The whole record is read (:meth:`RunResult.load`, which checks every array's
    CRC), not only its header fields: a file damaged anywhere is recomputed here
    rather than failing later in :func:`summarize`.
    """
    try:
        run = RunResult.load(path)
    except Exception:  # noqa: BLE001 - anything unreadable is simply not finished
        return False
    return run.scenario_hash == h and run.policy == policy and run.run_index == r


def _progress(total: int, enabled):
    if enabled is None:
        enabled = sys.stderr.isatty()
    if not enabled or total == 0:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # pragma: no cover - tqdm is optional
        return None
    return tqdm(total=total, desc="runs", unit="run", file=sys.stderr, leave=False)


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

        own = not isinstance(dask_address, distributed.Client)
        client = distributed.Client(dask_address) if own else dask_address
        try:
            with parallel_config(backend="dask"):
                yield from Parallel(n_jobs=-1, return_as="generator_unordered")(calls)
        finally:
            if own:
                client.close()
        return
    if jobs == 1 or len(calls) <= 1:
        for c in calls:
            fn, args, kw = c
            yield fn(*args, **kw)
        return
    yield from Parallel(n_jobs=jobs, return_as="generator_unordered")(calls)


def run_campaign(sc, policies: Sequence[str] = DEFAULT_POLICIES, out="sqp_tan_out", *,
                 jobs: int = 1, dask_address=None, resume: bool = True, progress=None,
                 options: ClosedLoopOptions | None = None) -> CampaignResult:
    """Run (or resume) a paired Monte Carlo campaign and write ``summary.json``.

    Parameters
    ----------
    sc : Scenario
        The scenario; ``sc.runs`` runs per policy, root seed ``sc.seed``.
    policies : sequence of str
        Registered policy names (:func:`~sqp_tan.closed_loop.policy_names`).
    out : path-like
        Output directory: ``runs/<policy>_<r:04d>.npz`` and ``summary.json``.
    jobs : int
        Local parallel processes (joblib; ``-1``: all cores; ``1``: in-process).
    dask_address : str or distributed.Client, optional
        Run on this Dask cluster instead (joblib's dask backend).
    resume : bool
        Keep finished run files of the same scenario (default); ``False``
        recomputes every run.
    progress : bool or None
        Show a tqdm progress bar; ``None``: only when stderr is a terminal.
    options : ClosedLoopOptions, optional
        Closed-loop settings (seeding rule, snapshots).

    Returns
    -------
    CampaignResult
    """
    policies = tuple(dict.fromkeys(policies))
    if not policies:
        raise ParameterError("policies must name at least one policy")
    for p in policies:
        if p not in policy_names():
            make_planner(p, sc)  # raises UnknownNameError listing the valid names
    if not isinstance(jobs, (int, np.integer)) or isinstance(jobs, bool) or jobs == 0 \
            or jobs < -1:
        raise ParameterError(f"jobs must be a positive integer or -1; got {jobs!r}")
    options = options or ClosedLoopOptions()
    out = Path(out)
    runs_dir = out / "runs"
    runs_dir.mkdir(parents=True, exist_ok=True)
    for tmp in runs_dir.glob(".tmp_*.npz"):  # leftovers of an interrupted write
        tmp.unlink(missing_ok=True)
    h = scenario_hash(sc)
    K = positive_int("runs", sc.runs)
    files = {p: [runs_dir / run_file_name(p, r) for r in range(K)] for p in policies}
    todo, reused = [], 0
    for p in policies:
        for r, f in enumerate(files[p]):
            if resume and f.exists():
                if _is_finished(f, h, p, r):
                    reused += 1
                    continue
                warnings.warn(f"{f} is incomplete or from another scenario; recomputing it",
                              SqpTanWarning, stacklevel=2)
            todo.append((sc, p, r, options))
    # interleave policies so that a partial campaign has both halves of many pairs
    todo.sort(key=lambda t: (t[2], policies.index(t[1])))
    bar = _progress(len(todo), progress)
    computed = 0
    try:
        for res in _results(todo, jobs, dask_address):
            res.save(runs_dir / run_file_name(res.policy, res.run_index))
            computed += 1
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    all_files = [f for p in policies for f in files[p]]
    summary = summarize(all_files)
    write_json_atomic(out / "summary.json", summary)
    return CampaignResult(summary=summary, out=out, run_files=files, computed=computed,
                          reused=reused)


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


def _policy_summary(runs: list[RunResult]) -> dict[str, Any]:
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
    steps = np.concatenate([r.step_time for r in runs])
    scp_t = np.concatenate([r.scp_time for r in runs])
    solver_t = np.concatenate([r.solver_time for r in runs])
    return {
        "runs": len(runs),
        "run_indices": [r.run_index for r in runs],
        "rmse": {"x1": rmse_x1, "x2": rmse_x2, "horizontal": rmse_h},
        "pcrb_std": {"x1": pcrb[:, :, 0].mean(axis=0), "x2": pcrb[:, :, 1].mean(axis=0),
                     "horizontal": pcrb_h},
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
            "definition": "horizontal position, e^T P^-1 e / 2 (1 when consistent)",
            "mean": nees.mean(axis=0),
            "pooled_mean": nees.mean(),
            "run_median": run_median,
            "median_of_run_medians": np.median(run_median),
        },
        "events": events,
        "time_s": {
            "total": float(sum(r.wall_time for r in runs)),
            "step_median": float(np.median(steps)),
            "run_median": float(np.median([r.wall_time for r in runs])),
            "scp_total": float(np.nansum(scp_t)),
            "solver_total": float(np.nansum(solver_t)),
        },
    }


def summarize(run_files: Iterable, scenario: dict | None = None) -> dict[str, Any]:
    """The campaign summary (the content of ``summary.json``) from run files alone.

    Parameters
    ----------
    run_files : iterable of path-like
        Run files written by :meth:`~sqp_tan.closed_loop.RunResult.save` (any
        policies; all from the same scenario).
    scenario : dict, optional
        Scenario dict to report; default the one stored in the run files, with
        ``runs`` set to the number of runs found per policy.

    Returns
    -------
    dict
        ``{"scenario": {...}, "policies": {name: {...}}, "comparison": {...}}``
        with the keys of DESIGN.md section 4 and extras: ``rmse.horizontal``,
        final and time-averaged horizontal RMSE, NEES (pooled mean per step and
        per-run medians, robust to a collapsed run), event counts, target miss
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
    policies = {p: _policy_summary(groups[p]) for p in sorted(groups)}
    summary: dict[str, Any] = {"scenario": scen, "policies": policies}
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

