"""The record of one closed-loop run, saved atomically and loaded back."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from .._io import atomic_write
from .._validation import compact_repr

__all__ = ["RunResult"]


_ARRAY_FIELDS = (
    "x_true", "x_est", "P", "J", "u", "z", "measured", "ess", "ess_final", "resampled",
    "tempering_stages", "collapse_detected", "nees", "scp_nit", "scp_success",
    "scp_status", "scp_message", "scp_cost", "seeded", "fallback", "step_time", "scp_time",
    "solver_time", "cvxpy_time", "linearize_time", "process_noise",
    "measurement_noise", "target", "snapshot_steps", "snapshot_particles",
    "snapshot_weights",
)
_SCALAR_FIELDS = ("policy", "run_index", "scenario_hash", "wall_time")


@dataclass(frozen=True, eq=False)
class RunResult:
    """Record of one closed-loop run (arrays indexed by step ``k``).

    Attributes
    ----------
    policy : str
        Policy name.
    run_index : int
        Run index ``r`` in its campaign.
    scenario_hash : str
        :func:`scenario_hash` of the scenario that produced it.
    wall_time : float
        Wall time of the whole run (s).
    x_true, x_est : array (T+1, 6)
        True states and filter estimates: the weighted mean of the updated cloud
        before any resampling and jitter.
    P : array (T+1, 6, 6)
        The estimate's covariance (weighted covariance of the same cloud).
    J : array (T+1, 6, 6)
        Filter-conditioned information matrices: the PCRB recursion with its
        expectations over this run's filter particles (not the PCRB itself, see
        :func:`sqp_tan.pcrb.monte_carlo_pcrb`).
    u : array (T, 3)
        Applied controls.
    z : array (T+1,)
        Measurements.
    measured : bool array (T+1,)
        Whether the filter used ``z[k]`` (False: dropout, outlier or collapse).
    ess : array (T+1,)
        Effective sample size after the measurement update, before any
        resampling (the degeneracy the update caused).
    ess_final : array (T+1,)
        ESS of the filter's final weights at step k (``N`` after a resampling).
    resampled, collapse_detected : bool array (T+1,)
    tempering_stages : int array (T+1,)
        Intermediate likelihood-tempering stages of each update (0: one step).
    nees : array (T+1,)
        Horizontal-position NEES normalised by the dimension,
        ``e^T P[:2,:2]^{-1} e / 2`` (1 on average for a consistent filter).
    scp_nit : int array (T,)
    scp_success : bool array (T,)
    scp_status : str array (T,)
    scp_message : str array (T,)
        The planner's message (why the SCP stopped, or the exception it raised).
    scp_cost : array (T,)
    seeded : bool array (T,)
        Whether the solve was given seeded starts.
    fallback : int array (T,)
        0 planned control applied, 1 previous plan, 2 straight guidance, 3 zero.
    step_time : array (T,)
        Wall time of each receding step (planning + filter), s.
    scp_time, solver_time, cvxpy_time, linearize_time : array (T,)
        The planner's time split (s; NaN where the planner does not report it).
    process_noise : array (T, 6)
    measurement_noise : array (T+1,)
        The true noise sequences (shared across the policies of one run index).
    target : array (6,)
    snapshot_steps : int array (S,)
    snapshot_particles : array (S, M, 6)
    snapshot_weights : array (S, M)
        A deterministic particle subsample (weights as in the filter) at a few steps.
    events : dict
        Counts of :data:`EVENT_NAMES`.
    scenario : dict
        ``sc.to_dict()`` of the producing scenario, plus ``terrain_source`` (the
        terrain's description: analytic map name or file path).
    provenance : dict
        :func:`~sqp_tan.closed_loop.run_provenance`: digests of the scenario, the
        terrain's data, the options and the package version (empty for a file
        written by a version that did not record them).
    estimator : dict
        :func:`~sqp_tan.estimators.estimator_record`: the estimator's name,
        class, particles, planning-set rule, options and end-of-run counters
        (empty for a file written by a version that did not record them).
    """

    policy: str
    run_index: int
    scenario_hash: str
    wall_time: float
    x_true: np.ndarray
    x_est: np.ndarray
    P: np.ndarray
    J: np.ndarray
    u: np.ndarray
    z: np.ndarray
    measured: np.ndarray
    ess: np.ndarray
    ess_final: np.ndarray
    resampled: np.ndarray
    tempering_stages: np.ndarray
    collapse_detected: np.ndarray
    nees: np.ndarray
    scp_nit: np.ndarray
    scp_success: np.ndarray
    scp_status: np.ndarray
    scp_message: np.ndarray
    scp_cost: np.ndarray
    seeded: np.ndarray
    fallback: np.ndarray
    step_time: np.ndarray
    scp_time: np.ndarray
    solver_time: np.ndarray
    cvxpy_time: np.ndarray
    linearize_time: np.ndarray
    process_noise: np.ndarray
    measurement_noise: np.ndarray
    target: np.ndarray
    snapshot_steps: np.ndarray
    snapshot_particles: np.ndarray
    snapshot_weights: np.ndarray
    events: dict
    scenario: dict
    provenance: dict = field(default_factory=dict)
    estimator: dict = field(default_factory=dict)

    # -------------------------------------------------------------- derived
    @property
    def T(self) -> int:
        """Number of control steps."""
        return self.u.shape[0]

    @property
    def error(self) -> np.ndarray:
        """Estimation error ``x_est - x_true`` (T+1, 6)."""
        return self.x_est - self.x_true

    @property
    def pcrb_std(self) -> np.ndarray:
        """``sqrt(diag(J_k^{-1}))`` (T+1, 6) of the filter-conditioned recursion
        :attr:`J` (not the PCRB of the policy: see
        :func:`sqp_tan.pcrb.monte_carlo_pcrb`)."""
        return np.sqrt(np.diagonal(np.linalg.inv(self.J), axis1=1, axis2=2))

    @property
    def target_miss(self) -> float:
        """3-D distance (m) of the true final position to the target position."""
        return float(np.linalg.norm(self.x_true[-1, :3] - self.target[:3]))

    @property
    def target_miss_horizontal(self) -> float:
        """Horizontal distance (m) of the true final position to the target."""
        return float(np.linalg.norm(self.x_true[-1, :2] - self.target[:2]))

    # -------------------------------------------------------------- I/O
    def save(self, path) -> str:
        """Write to ``path`` (``.npz``) atomically: a temporary file in the same
        directory, flushed and fsynced, then :func:`os.replace`. A reader never
        sees a half-written file under the final name."""
        path = os.fspath(path)
        arrays = {k: np.asarray(getattr(self, k)) for k in _ARRAY_FIELDS}
        arrays["policy"] = np.array(self.policy)
        arrays["run_index"] = np.array(self.run_index)
        arrays["scenario_hash"] = np.array(self.scenario_hash)
        arrays["wall_time"] = np.array(self.wall_time)
        arrays["events_json"] = np.array(json.dumps(self.events, sort_keys=True))
        arrays["scenario_json"] = np.array(json.dumps(self.scenario, sort_keys=True))
        arrays["provenance_json"] = np.array(json.dumps(self.provenance, sort_keys=True))
        arrays["estimator_json"] = np.array(json.dumps(self.estimator, sort_keys=True))
        arrays["complete"] = np.array(True)
        atomic_write(path, lambda fh: np.savez(fh, **arrays), binary=True, suffix=".npz")
        return path

    @classmethod
    def load(cls, path) -> RunResult:
        """Read a run written by :meth:`save` (raises ``ValueError``/``OSError`` when
        the file is not a complete run record)."""
        with np.load(os.fspath(path), allow_pickle=False) as f:
            if "complete" not in f.files or not bool(f["complete"]):
                raise ValueError(f"{path}: not a complete run record")
            missing = [k for k in _ARRAY_FIELDS if k not in f.files]
            if missing:
                raise ValueError(f"{path}: not a run record of this version "
                                 f"(missing {', '.join(missing)})")
            kw = {k: f[k] for k in _ARRAY_FIELDS}
            kw["policy"] = str(f["policy"])
            kw["run_index"] = int(f["run_index"])
            kw["scenario_hash"] = str(f["scenario_hash"])
            kw["wall_time"] = float(f["wall_time"])
            kw["events"] = json.loads(str(f["events_json"]))
            kw["scenario"] = json.loads(str(f["scenario_json"]))
            kw["provenance"] = (json.loads(str(f["provenance_json"]))
                                if "provenance_json" in f.files else {})
            kw["estimator"] = (json.loads(str(f["estimator_json"]))
                               if "estimator_json" in f.files else {})
        return cls(**kw)

    def __repr__(self) -> str:
        return compact_repr(
            self, ["policy", "run_index", "scenario_hash", "wall_time", "u", "x_est"])
