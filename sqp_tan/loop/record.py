"""The record of one closed-loop run, saved atomically and loaded back."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .._io import atomic_write
from .._validation import compact_repr

if TYPE_CHECKING:
    from ..world.state_layout import StateLayout

__all__ = ["RunResult", "RecordField", "RUN_ARRAYS", "RUN_FIELDS", "run_arrays_table",
           "load_run_files"]


@dataclass(frozen=True)
class RecordField:
    """One array of a run record: its name, shape, dtype, unit and meaning.

    ``shape`` names its axes (``"T+1"``: the filter's steps ``k = 0..T``; ``"T"``:
    the receding steps ``l = 0..T-1``; ``"S"``, ``"M"``: snapshots and particles per
    snapshot; ``"n_x"``: the state components of the model's layout, 6 for the
    built-in models; integers: fixed sizes). ``source`` says who fills it: the loop's
    :class:`~sqp_tan.loop.parts.Recorder` (``"recorder"``, which allocates it with
    ``fill``) or the simulated world and the scenario (``"world"``).
    """

    name: str
    shape: tuple
    dtype: str
    unit: str
    meaning: str
    source: str = "recorder"
    fill: object = 0

    @property
    def axis(self) -> str | None:
        """``"k"`` for arrays over the filter's steps, ``"l"`` over the receding
        steps, else None."""
        head = self.shape[0] if self.shape else None
        return {"T+1": "k", "T": "l"}.get(head)  # type: ignore[arg-type]

    def allocate(self, T: int, S: int = 0, M: int = 0, n_x: int = 6) -> np.ndarray:
        """A new array of this field for ``T`` steps (``S`` snapshots of ``M``) of a state
        of ``n_x`` components."""
        sizes = {"T+1": T + 1, "T": T, "S": S, "M": M, "n_x": n_x}
        shape = tuple(sizes.get(d, d) for d in self.shape)
        return np.full(shape, self.fill, dtype=self.dtype)


_F, _I, _B = "float64", "int64", "bool"
_NAN = float("nan")

#: the arrays of a run record, in file order: the one definition that the recorder,
#: the writer and reader (:meth:`RunResult.save`, :meth:`RunResult.load`), the xarray
#: view (:func:`sqp_tan.campaign.analysis.open_campaign`) and the contracts page use
RUN_ARRAYS: tuple[RecordField, ...] = (
    RecordField("x_true", ("T+1", "n_x"), _F, "state", "true states", "world"),
    RecordField("x_est", ("T+1", "n_x"), _F, "state",
                "filter estimates: the weighted mean of the updated cloud, before "
                "resampling and jitter", fill=_NAN),
    RecordField("P", ("T+1", "n_x", "n_x"), _F, "state x state",
                "covariance of the estimate (weighted covariance of the same cloud)",
                fill=_NAN),
    RecordField("J", ("T+1", "n_x", "n_x"), _F, "1 / (state x state)",
                "filter-conditioned information matrices: the PCRB recursion over this "
                "run's filter particles (not the bound itself)", fill=_NAN),
    RecordField("u", ("T", 3), _F, "m/s^2", "applied controls", fill=_NAN),
    RecordField("z", ("T+1",), _F, "m", "altimeter measurements", fill=_NAN),
    RecordField("measured", ("T+1",), _B, "1",
                "whether the filter used z[k] (false: dropout, outlier or collapse)",
                fill=False),
    RecordField("ess", ("T+1",), _F, "1",
                "effective sample size after the measurement update, before any "
                "resampling", fill=_NAN),
    RecordField("ess_final", ("T+1",), _F, "1",
                "effective sample size of the filter's final weights at step k (N after "
                "a resampling)", fill=_NAN),
    RecordField("resampled", ("T+1",), _B, "1", "the filter resampled at step k",
                fill=False),
    RecordField("tempering_stages", ("T+1",), _I, "1",
                "intermediate likelihood-tempering stages of the update (0: one step)"),
    RecordField("collapse_detected", ("T+1",), _B, "1",
                "the filter's collapse detector fired", fill=False),
    RecordField("nees", ("T+1",), _F, "1",
                "horizontal NEES divided by 2, e^T P[h,h]^-1 e / 2 over the horizontal "
                "position h (1 on average when consistent)", fill=_NAN),
    RecordField("scp_nit", ("T",), _I, "1", "SCP iterations of each receding step"),
    RecordField("scp_success", ("T",), _B, "1", "whether the SCP solve reported success",
                fill=False),
    RecordField("scp_status", ("T",), "<U32", "", "the planner's status", fill=""),
    RecordField("scp_message", ("T",), "<U200", "",
                "why the SCP stopped, or the exception it raised", fill=""),
    RecordField("scp_cost", ("T",), _F, "1", "cost of the returned plan", fill=_NAN),
    RecordField("seeded", ("T",), _B, "1", "whether the solve was given seeded starts",
                fill=False),
    RecordField("fallback", ("T",), _I, "1",
                "control applied: 0 the plan, 1 the previous plan shifted, 2 straight "
                "guidance, 3 zero acceleration"),
    RecordField("step_time", ("T",), _F, "s",
                "wall time of each receding step, planning and filter", fill=_NAN),
    RecordField("scp_time", ("T",), _F, "s",
                "the planner's wall time (NaN where the planner does not report it)",
                fill=_NAN),
    RecordField("solver_time", ("T",), _F, "s",
                "time inside the convex solver (NaN where not reported)", fill=_NAN),
    RecordField("cvxpy_time", ("T",), _F, "s",
                "CVXPY's own time around the solver (NaN where not reported)", fill=_NAN),
    RecordField("linearize_time", ("T",), _F, "s",
                "time evaluating the cost and its derivatives (NaN where not reported)",
                fill=_NAN),
    RecordField("process_noise", ("T", "n_x"), _F, "state",
                "the true process noise (shared by the policies of one run index)",
                "world"),
    RecordField("measurement_noise", ("T+1",), _F, "m", "the true measurement noise",
                "world"),
    RecordField("target", ("n_x",), _F, "state", "the target state", "world"),
    RecordField("snapshot_steps", ("S",), _I, "1",
                "steps at which a particle subsample was kept (5 by default, including 0 "
                "and T)"),
    RecordField("snapshot_particles", ("S", "M", "n_x"), _F, "state",
                "a deterministic particle subsample (300 by default)", fill=_NAN),
    RecordField("snapshot_weights", ("S", "M"), _F, "1", "their weights, as in the filter",
                fill=_NAN),
)
RUN_FIELDS = {f.name: f for f in RUN_ARRAYS}
_ARRAY_FIELDS = tuple(RUN_FIELDS)


def run_arrays_table() -> str:
    """The markdown table of :data:`RUN_ARRAYS` (the contracts page shows it). A unit
    ``state`` is each component's own unit (the run's ``state`` record: ``m`` and ``m/s``
    for the 6-state models)."""
    rows = ["| array | shape, dtype | unit | meaning |", "|---|---|---|---|"]
    kind = {_F: "float", _I: "int", _B: "bool"}
    for f in RUN_ARRAYS:
        shape = "(" + ", ".join(map(str, f.shape)) + ("," if len(f.shape) == 1 else "") + ")"
        rows.append(f"| `{f.name}` | {shape} {kind.get(f.dtype, 'str')} | {f.unit or '-'} "
                    f"| {f.meaning} |")
    return "\n".join(rows)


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
    x_true, x_est : array (T+1, n_x)
        True states and filter estimates: the weighted mean of the updated cloud
        before any resampling and jitter.
    P : array (T+1, n_x, n_x)
        The estimate's covariance (weighted covariance of the same cloud).
    J : array (T+1, n_x, n_x)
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
        ``e^T P[h,h]^{-1} e / 2`` over the horizontal position ``h`` (1 on average for
        a consistent filter).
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
    process_noise : array (T, n_x)
    measurement_noise : array (T+1,)
        The true noise sequences (shared across the policies of one run index).
    target : array (n_x,)
    snapshot_steps : int array (S,)
    snapshot_particles : array (S, M, n_x)
    snapshot_weights : array (S, M)
        A deterministic particle subsample (weights as in the filter) at a few steps.
    events : dict
        Counts of :data:`EVENT_NAMES`.
    scenario : dict
        ``sc.to_dict()`` of the producing scenario, plus ``terrain_source`` (the
        terrain's description: analytic map name or file path).
    provenance : dict
        :func:`~sqp_tan.loop.provenance.run_provenance`: digests of the scenario, the
        terrain's data, the options and the package version (empty for a file
        written by a version that did not record them).
    versions : dict
        :func:`~sqp_tan.loop.provenance.dependency_versions` of the process that
        flew the run: numpy, scipy, cvxpy, osqp, clarabel, numba, Python, platform
        (empty for a file written by a version that did not record them).
    estimator : dict
        :func:`~sqp_tan.estimators.estimator_record`: the estimator's name,
        class, particles, planning-set rule, options and end-of-run counters
        (empty for a file written by a version that did not record them).
    state : dict
        The model's :class:`~sqp_tan.world.state_layout.StateLayout` (``to_dict``: the
        components' names, units, and which are the horizontal position, the height
        and an altimeter bias); empty for the 6-state
        :data:`~sqp_tan.world.state_layout.POSITION_VELOCITY_LAYOUT`, which a file then
        does not record (every file written before layouts existed). :attr:`layout`
        reads it.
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
    versions: dict = field(default_factory=dict)
    estimator: dict = field(default_factory=dict)
    state: dict = field(default_factory=dict)

    # -------------------------------------------------------------- derived
    @property
    def layout(self) -> StateLayout:
        """The :class:`~sqp_tan.world.state_layout.StateLayout` of the run's state."""
        from ..world.state_layout import POSITION_VELOCITY_LAYOUT, StateLayout

        return StateLayout.from_dict(self.state) if self.state else POSITION_VELOCITY_LAYOUT

    @property
    def T(self) -> int:
        """Number of control steps."""
        return self.u.shape[0]

    @property
    def error(self) -> np.ndarray:
        """Estimation error ``x_est - x_true`` (T+1, n_x)."""
        return self.x_est - self.x_true

    @property
    def pcrb_std(self) -> np.ndarray:
        """``sqrt(diag(J_k^{-1}))`` (T+1, n_x) of the filter-conditioned recursion
        :attr:`J` (not the PCRB of the policy: see
        :func:`sqp_tan.pcrb.monte_carlo_pcrb`)."""
        return np.sqrt(np.diagonal(np.linalg.inv(self.J), axis1=1, axis2=2))

    @property
    def target_miss(self) -> float:
        """3-D distance (m) of the true final position to the target position."""
        pos = list(self.layout.position)
        return float(np.linalg.norm(self.x_true[-1, pos] - self.target[pos]))

    @property
    def target_miss_horizontal(self) -> float:
        """Horizontal distance (m) of the true final position to the target."""
        hor = self.layout.horizontal_index
        return float(np.linalg.norm(self.x_true[-1, hor] - self.target[hor]))

    # -------------------------------------------------------------- I/O
    def save(self, path: str | os.PathLike[str]) -> str:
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
        arrays["versions_json"] = np.array(json.dumps(self.versions, sort_keys=True))
        arrays["estimator_json"] = np.array(json.dumps(self.estimator, sort_keys=True))
        if self.state:     # the 6-state default is not recorded (files as they always were)
            arrays["state_json"] = np.array(json.dumps(self.state, sort_keys=True))
        arrays["complete"] = np.array(True)
        atomic_write(path, lambda fh: np.savez(fh, **arrays), binary=True, suffix=".npz")  # type: ignore[arg-type]
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> RunResult:
        """Read a run written by :meth:`save`.

        Raises
        ------
        FileNotFoundError
            No file at ``path``.
        RunFileError
            Anything else that keeps the file from being a complete run record (a
            truncated or damaged archive, a foreign ``.npz``, a missing array), with
            the file named: the one verdict every reader of run files shares.
        """
        from ..errors import RunFileError

        try:
            return cls._load(path)
        except FileNotFoundError:
            raise
        except RunFileError:
            raise
        except Exception as exc:  # noqa: BLE001 - zip, zlib, numpy, json, key errors alike
            raise RunFileError(f"{os.fspath(path)}: not a readable run record "
                               f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]})"
                               ) from exc

    @classmethod
    def _load(cls, path: str | os.PathLike[str]) -> RunResult:
        from ..errors import RunFileError

        with np.load(os.fspath(path), allow_pickle=False) as f:
            if "complete" not in f.files or not bool(f["complete"]):
                raise RunFileError(f"{path}: not a complete run record")
            missing = [k for k in _ARRAY_FIELDS if k not in f.files]
            if missing:
                raise RunFileError(f"{path}: not a run record of this version "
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
            kw["versions"] = (json.loads(str(f["versions_json"]))
                              if "versions_json" in f.files else {})
            kw["estimator"] = (json.loads(str(f["estimator_json"]))
                               if "estimator_json" in f.files else {})
            kw["state"] = (json.loads(str(f["state_json"]))
                           if "state_json" in f.files else {})
        n_x = len(kw["state"].get("names", ())) if kw["state"] else 6
        if np.shape(kw["x_true"])[-1:] != (n_x,):
            raise RunFileError(f"{path}: x_true has shape {np.shape(kw['x_true'])}, its state "
                               f"record {n_x} components")
        return cls(**kw)

    def __repr__(self) -> str:
        return compact_repr(
            self, ["policy", "run_index", "scenario_hash", "wall_time", "u", "x_est"])


def load_run_files(paths: Iterable[str | os.PathLike[str] | RunResult]) -> list[RunResult]:
    """The run records of ``paths`` that can be read; each one that cannot is skipped
    with one :class:`~sqp_tan.errors.SqpTanWarning` naming the file and why.

    A :class:`RunResult` among ``paths`` is taken as it is. The verdict every reader
    of a campaign's run files shares (``open_campaign``,
    ``sqp-tan export``, ``sqp-tan infomap --campaign``, the figures); a campaign run
    itself recomputes such a file instead (``unreadable or incomplete``).
    """
    import warnings

    from ..errors import RunFileError, SqpTanWarning

    out: list[RunResult] = []
    skipped: list[str] = []
    for p in paths:
        if isinstance(p, RunResult):   # already read (e.g. a Dataset's records)
            out.append(p)
            continue
        try:
            out.append(RunResult.load(p))
        except (RunFileError, OSError) as exc:
            skipped.append(" ".join(str(exc).split())[:300])
    if skipped:
        warnings.warn(f"{len(skipped)} unreadable run file(s) skipped (run the campaign "
                      f"again to recompute them): {'; '.join(skipped[:3])}"
                      + (" ..." if len(skipped) > 3 else ""), SqpTanWarning, stacklevel=2)
    return out
