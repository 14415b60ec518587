"""The campaign summary: ``summary.json`` computed from run files alone.

:func:`summarize` reads the run files of a campaign (:func:`load_runs`) and
returns the per-policy statistics (RMSE, NEES, the Monte Carlo PCRB, events,
health, the estimator records, target miss) and the ``fisher / straight``
comparison, as documented in ``docs/contracts.md``. Every number except those
under ``time_s`` is a deterministic function of the run files.
:mod:`sqp_tan.experiments` writes it after a campaign and re-exports these
names.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .._io import atomic_write
from .._typing import PathLike
from ..loop.record import RunResult
from .intervals import (
    CONFIDENCE_LEVEL,
    METHOD,
    N_RESAMPLES,
    SEED,
    comparison_intervals,
    policy_intervals,
)

__all__ = ["summarize", "load_runs", "write_json_atomic", "rmse_over_runs", "HEALTH_THRESHOLD"]

log = logging.getLogger(__name__)

def load_runs(run_files: Iterable) -> dict[str, list[RunResult]]:
    """Load run files, grouped by policy and sorted by run index (an unreadable
    one is skipped with a warning naming it, :func:`~sqp_tan.loop.record.load_run_files`)."""
    from ..loop.record import load_run_files

    groups: dict[str, list[RunResult]] = {}
    for r in load_run_files(run_files):  # an unreadable file: skipped with a warning
        groups.setdefault(r.policy, []).append(r)
    for p in groups:
        groups[p].sort(key=lambda r: r.run_index)
    return groups


def _clean(v: Any) -> Any:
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


def _flight_models(scen: dict[str, Any]) -> tuple[Any, Any, np.ndarray] | None:
    """``(dynamics, altimeter, P0)`` of a run's scenario dict, or ``None`` when it
    cannot be rebuilt here (e.g. a user's dynamics not registered, a moved map)."""
    from ..world.measurement import Altimeter
    from ..world.state_layout import state_layout
    from .scenario import Scenario

    names = set(Scenario.keys())
    try:
        sc = Scenario(**{k: v for k, v in scen.items() if k in names})
        dyn = sc.dynamics_model()
        return dyn, Altimeter(sc.terrain_model(), sc.R, state_layout(dyn)), sc.P0
    except Exception as exc:  # noqa: BLE001 - the summary must not fail on this
        log.warning("Monte Carlo PCRB not computed: the scenario's models could not be "
                    "rebuilt (%s: %s)", type(exc).__name__, exc)
        return None


def _mc_pcrb(runs: list[RunResult], models: tuple[Any, Any, np.ndarray] | None
             ) -> dict[str, Any] | None:
    """``sqrt(diag J^-1)`` of the Monte Carlo PCRB over the runs' true states."""
    if models is None:
        return None
    from ..estimation.pcrb import monte_carlo_pcrb

    dyn, meas, P0 = models
    X = np.stack([r.x_true for r in runs])
    U = np.stack([r.u for r in runs])
    M = np.stack([r.measured for r in runs])
    Ji = np.linalg.inv(monte_carlo_pcrb(dyn, meas, P0, X, U, M))
    i, j = runs[0].layout.horizontal
    return {"x1": np.sqrt(Ji[:, i, i]), "x2": np.sqrt(Ji[:, j, j]),
            "horizontal": np.sqrt(Ji[:, i, i] + Ji[:, j, j])}


_PCRB_DEFINITIONS = {
    "pcrb_mc_std": "posterior CRB (Tichavsky et al. 1998) of the policy, expectations over "
                   "the runs' true states: sqrt(diag J^-1); the bound on the RMSE",
    "pcrb_std": "filter-conditioned: the mean over runs of sqrt(diag J_r^-1), J_r the same "
                "recursion over run r's own filter particles; not the bound",
}


def rmse_over_runs(errors: ArrayLike,
                   horizontal: tuple[int, int] = (0, 1)) -> dict[str, np.ndarray]:
    """Per-step RMSE over runs of the position errors: the campaign's one definition.

    Parameters
    ----------
    errors : array (K, T+1, d)
        Estimate minus truth of ``K`` runs.
    horizontal : (int, int)
        The components of the horizontal position (metres; the state layout's
        ``horizontal``, components 0 and 1 for the 6-state models), reported as ``x1``
        and ``x2``.

    Returns
    -------
    dict
        ``x1``, ``x2`` and ``horizontal`` (``sqrt(mean(e1^2 + e2^2))``), each (T+1,).
    """
    E = np.asarray(errors, dtype=float)
    i, j = horizontal
    return {"x1": np.sqrt(np.mean(E[..., i] ** 2, axis=0)),
            "x2": np.sqrt(np.mean(E[..., j] ** 2, axis=0)),
            "horizontal": np.sqrt(np.mean(E[..., i] ** 2 + E[..., j] ** 2, axis=0))}


def _policy_summary(runs: list[RunResult], models: tuple[Any, Any, np.ndarray] | None = None
                    ) -> dict[str, Any]:
    lay = runs[0].layout
    i, j = lay.horizontal
    E = np.stack([r.error for r in runs])                         # (K, T+1, n_x)
    rmse = rmse_over_runs(E, lay.horizontal)
    rmse_x1, rmse_x2, rmse_h = rmse["x1"], rmse["x2"], rmse["horizontal"]
    pcrb = np.stack([r.pcrb_std for r in runs])                   # (K, T+1, n_x)
    jinv = np.stack([np.linalg.inv(r.J) for r in runs])
    pcrb_h = np.mean(np.sqrt(jinv[..., i, i] + jinv[..., j, j]), axis=0)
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
    out = {
        "runs": len(runs),
        "run_indices": [r.run_index for r in runs],
        "rmse": {"x1": rmse_x1, "x2": rmse_x2, "horizontal": rmse_h},
        "pcrb_std": {"x1": pcrb[:, :, i].mean(axis=0), "x2": pcrb[:, :, j].mean(axis=0),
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
    if not lay.is_default():    # another state: the RMSE of every named component
        out["rmse_by_component"] = {name: np.sqrt(np.mean(E[..., c] ** 2, axis=0))
                                    for c, name in enumerate(lay.names)}
    return out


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


def summarize(run_files: Iterable, scenario: dict | None = None, *,
              converged: dict | None = None) -> dict[str, Any]:
    """The campaign summary (the content of ``summary.json``) from run files alone.

    Parameters
    ----------
    run_files : iterable of path-like or RunResult
        Run files written by :meth:`~sqp_tan.run_record.RunResult.save` (any
        policies; all from the same scenario), or records already read.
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
    for p, block in policies.items():
        mc = block.get("pcrb_mc_std") or {}
        block["intervals"] = policy_intervals(groups[p], pcrb_h=mc.get("horizontal"))
    for p, block in (converged or {}).items():
        if p in policies:
            policies[p]["converged"] = block
    summary: dict[str, Any] = {"scenario": scen, "policies": policies}
    if first.state:      # a state other than the 6-state one: its names and units
        summary["state"] = dict(first.state)
    alarms = _health_warnings(policies)
    from ..world.model import implausible_speed

    try:
        fast = implausible_speed(scen["m0"], scen["target"], scen["T"], scen["dt"],
                                 first.layout)
    except (KeyError, TypeError, ValueError):  # a foreign scenario dict: nothing to say
        fast = None
    if fast is not None:
        alarms.insert(0, fast)
    if alarms:
        summary["warnings"] = alarms
    if "fisher" in policies and "straight" in policies:
        f, s = policies["fisher"], policies["straight"]

        def ratio(a: float, b: float) -> float:
            return float(a) / float(b) if float(b) != 0 else float("nan")

        summary["comparison"] = {
            "definition": "fisher / straight",
            "rmse_horizontal_time_avg": ratio(f["rmse_horizontal_time_avg"],
                                              s["rmse_horizontal_time_avg"]),
            "rmse_horizontal_final": ratio(f["rmse_horizontal_final"],
                                           s["rmse_horizontal_final"]),
            "target_miss_mean": ratio(f["target_miss_m"]["mean"], s["target_miss_m"]["mean"]),
            "intervals": comparison_intervals(groups["fisher"], groups["straight"]),
        }
    summary["intervals"] = {
        "method": METHOD, "confidence_level": CONFIDENCE_LEVEL, "n_resamples": N_RESAMPLES,
        "seed": SEED,
        "definition": "95% intervals over the choice of worlds: runs resampled with "
                      "replacement, the same run indices for every policy; null with fewer "
                      "than 3 runs. rmse_over_pcrb_horizontal holds the PCRB at its "
                      "campaign value (its own Monte Carlo error is not included)"}
    try:
        from .. import __version__
    except ImportError:  # pragma: no cover
        __version__ = "unknown"
    summary["sqp_tan_version"] = __version__
    return _clean(summary)


def write_json_atomic(path: PathLike, data: Any) -> Path:
    """Write ``data`` as indented JSON to ``path`` atomically (temp file + os.replace)."""
    text = json.dumps(data, indent=2, sort_keys=False, allow_nan=False) + "\n"
    return atomic_write(path, lambda fh: fh.write(text), binary=False, suffix=".json")
