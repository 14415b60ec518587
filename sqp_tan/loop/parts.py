"""The collaborators of the closed loop: world, measurement gate, control choice, recorder.

:func:`sqp_tan.closed_loop.run_closed_loop` is a short loop over these parts:

- :class:`World` simulates the truth and the altimeter from a run's pre-drawn
  :class:`~sqp_tan.closed_loop.Truth`;
- :class:`MeasurementGate` hands a measurement to the estimator, or rejects it
  (outlier, collapse) and re-initialises the estimator when rejections repeat;
- :func:`choose_control` is the pure rule that turns a planner's answer into
  the control sequence to apply, with a named :class:`Fallback`;
- :class:`Recorder` owns every per-step array and event count and builds the
  :class:`~sqp_tan.run_record.RunResult`.

The estimator is reached only through the small protocol these parts use:
``initialize(m0, P0)``, ``predict(u)``, ``update(z) -> UpdateInfo``,
``mean()``, ``cov()``, ``planning_set(ns, rng, rule)`` (or ``most_likely(ns)``),
``particles``, ``weights``, ``ess``.

>>> import numpy as np
>>> from sqp_tan.policies import Plan
>>> plan = Plan(u=np.full((3, 3), np.nan), success=False, status="solver_error")
>>> used, how = choose_control(plan, np.zeros((3, 3)), 3, accept_unconverged=True)
>>> how, how.event
(<Fallback.PREVIOUS: 1>, 'fallback_previous')
"""

from __future__ import annotations

import enum
import warnings
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import FilterCollapseError, MeasurementWarning
from ..planning.status import SCPStatus

if TYPE_CHECKING:
    from ..estimation.estimators import Estimator
    from ..estimation.filter import UpdateInfo
    from ..planning.policies import Plan
    from ..world.dynamics import Dynamics
    from ..world.measurement import Altimeter
    from ..world.state_layout import StateLayout
    from .options import ClosedLoopOptions
    from .record import RunResult
    from .streams import Truth

__all__ = ["EVENT_NAMES", "Fallback", "choose_control", "plan_is_finite", "World",
           "MeasurementGate", "Recorder"]

#: the fault / filter events counted in :attr:`RunResult.events`
EVENT_NAMES = (
    "scp_not_success",       # the planner reported success=False
    "scp_nonfinite",         # the planner returned a non-finite plan
    "scp_exception",         # the planner raised (the run goes on with a fallback)
    "fallback_previous",     # applied the previous plan's next control
    "fallback_straight",     # applied straight guidance
    "fallback_zero",         # applied zero acceleration (nothing finite was available)
    "control_clipped",       # the applied control was clipped to [-u_max, u_max]
    "seeded_solves",         # solves that were given seeded starts
    "filter_resampled",      # filter updates that resampled
    "filter_tempered",       # filter updates that needed likelihood tempering
    "filter_collapse_detected",  # the filter's collapse detector fired (and remedied)
    "filter_collapse_error",     # FilterCollapseError: the update was skipped
    "measurement_skipped",   # updates skipped by the filter (non-finite z)
    "measurement_outlier",   # measurements no particle explains (skipped, see outlier_sigma)
    "filter_reinitialized",  # the cloud was re-initialised after repeated rejections
    # subproblem solves of the SCP iterations of the reported (winning) start:
    "solver_errors",         # ... that failed (no solution)
    "solver_inaccurate",     # ... that returned "optimal_inaccurate"
    "solver_nonfinite",      # ... that returned a non-finite solution
)

#: SCP statuses whose (finite) plan is applied when ``accept_unconverged`` is set
UNCONVERGED_OK = (SCPStatus.ITERATION_LIMIT, SCPStatus.RADIUS_COLLAPSED)


class Fallback(enum.IntEnum):
    """Which control sequence was applied at a step (``RunResult.fallback``)."""

    PLANNED = 0
    """The planner's plan."""
    PREVIOUS = 1
    """The previous plan, shifted by one step."""
    STRAIGHT = 2
    """Straight guidance (the plan's ``nominal``)."""
    ZERO = 3
    """Zero acceleration: nothing finite was available."""

    @property
    def event(self) -> str | None:
        """The event counted for it (``None`` for :attr:`PLANNED`)."""
        return {1: "fallback_previous", 2: "fallback_straight", 3: "fallback_zero"}.get(
            int(self))


def _finite(a: np.ndarray | None, n: int) -> bool:
    return a is not None and a.shape == (n, 3) and bool(np.all(np.isfinite(a)))


def plan_is_finite(plan: Plan, n: int) -> bool:
    """Whether ``plan.u`` is a finite ``(n, 3)`` sequence."""
    return _finite(np.asarray(plan.u, dtype=float), n)


def choose_control(plan: Plan, warm: np.ndarray | None, n: int, *, accept_unconverged: bool
                   ) -> tuple[np.ndarray, Fallback]:
    """The control sequence to apply given the planner's answer (a pure rule).

    The plan is used when it is finite and successful, or (with
    ``accept_unconverged``) stopped at its iteration cap or with a collapsed
    trust region; otherwise the shifted previous plan ``warm``, else the plan's
    straight-guidance ``nominal``, else zeros.

    Parameters
    ----------
    plan : Plan
        The planner's answer; ``plan.u`` has the step's shape ``(n, 3)``.
    warm : numpy.ndarray (n, 3) or None
        The previous plan shifted by one step.
    n : int
        Number of controls of the step.
    accept_unconverged : bool
        See :attr:`ClosedLoopOptions.accept_unconverged
        <sqp_tan.closed_loop.ClosedLoopOptions.accept_unconverged>`.

    Returns
    -------
    used : numpy.ndarray (n, 3)
    fallback : Fallback
    """
    u = np.asarray(plan.u, dtype=float)
    usable = plan.success or (accept_unconverged and plan.status in UNCONVERGED_OK)
    if usable and _finite(u, n):
        return u, Fallback.PLANNED
    if warm is not None and _finite(warm, n):
        return warm, Fallback.PREVIOUS
    nominal = None if plan.nominal is None else np.asarray(plan.nominal, float)
    if nominal is not None and _finite(nominal, n):
        return nominal, Fallback.STRAIGHT
    return np.zeros((n, 3)), Fallback.ZERO


class World:
    """The simulated truth of one run: states, and altimeter readings with true noise.

    Parameters
    ----------
    truth : Truth
        The run's pre-drawn initial state and noise.
    dynamics : Dynamics
    measurement : Altimeter
    T : int
    """

    def __init__(self, truth: Truth, dynamics: Dynamics, measurement: Altimeter,
                 T: int) -> None:
        self.truth = truth
        self.dynamics = dynamics
        self.measurement = measurement
        self.x = np.empty((T + 1, np.shape(truth.x0)[-1]))
        self.x[0] = truth.x0

    def move(self, l: int, u: np.ndarray) -> None:
        """Apply ``u`` over step ``l`` with the true process noise."""
        self.x[l + 1] = self.dynamics.step(self.x[l], u, noise=self.truth.process_noise[l])

    def measure(self, k: int) -> float:
        """The altimeter reading at ``k`` (true noise)."""
        return float(self.measurement.predict(self.x[k])) + float(
            self.truth.measurement_noise[k])


class MeasurementGate:
    """Hand measurements to the estimator, reject what it cannot use, recover.

    A reading that no particle explains within ``outlier_sigma`` noise standard
    deviations is rejected (``measurement_outlier``), as is one for which the
    estimator raises :class:`~sqp_tan.errors.FilterCollapseError`; after
    ``reinit_after`` consecutive rejections the estimator is re-initialised
    around its estimate with covariance ``reinit_inflation * P + reinit_prior * P0``.

    Parameters
    ----------
    estimator : estimator
    measurement : Altimeter
    options : ClosedLoopOptions
    P0 : array (6, 6)
    events : dict
        The recorder's event counts (updated in place).
    """

    def __init__(self, estimator: Estimator, measurement: Altimeter,
                 options: ClosedLoopOptions, P0: np.ndarray, events: dict[str, int]) -> None:
        self.est = estimator
        self.measurement = measurement
        self.options = options
        self.P0 = np.asarray(P0)
        self.events = events
        self.sd = float(np.sqrt(measurement.R))
        self.rejected = 0                   # consecutive rejected measurements

    def _is_outlier(self, z: float) -> bool:
        sig = self.options.outlier_sigma
        if not (np.isfinite(z) and np.isfinite(sig)):
            return False
        with np.errstate(invalid="ignore", over="ignore"):
            miss = np.abs(z - self.measurement.predict(self.est.particles))
        miss = miss[np.isfinite(miss)]
        return bool(miss.size and float(miss.min()) > sig * self.sd)

    def _reject(self, event: str) -> None:
        self.events[event] += 1
        self.rejected += 1
        opt = self.options
        if opt.reinit_after and self.rejected >= opt.reinit_after:
            P = opt.reinit_inflation * self.est.cov() + opt.reinit_prior * self.P0
            self.est.initialize(self.est.mean(), 0.5 * (P + P.T))
            self.events["filter_reinitialized"] += 1
            self.rejected = 0

    def assimilate(self, z: float) -> UpdateInfo | None:
        """Update the estimator with ``z``; the :class:`~sqp_tan.filter.UpdateInfo`,
        or ``None`` when the reading was rejected."""
        if self._is_outlier(z):
            self._reject("measurement_outlier")
            return None
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MeasurementWarning)
                info = self.est.update(z)
        except FilterCollapseError:
            self._reject("filter_collapse_error")
            return None
        if not getattr(info, "skipped", False):
            self.rejected = 0
        return info


class Recorder:
    """Every per-step array and event count of one run, and the :class:`RunResult`.

    Parameters
    ----------
    T : int
    N : int
        Number of filter particles (for the snapshot subset).
    options : ClosedLoopOptions
    layout : StateLayout or None
        The model's state layout (sizes the state arrays; the horizontal position of
        the NEES); ``None``: the 6-state one.
    """

    #: the planner's timings -> the run-record array they go in
    _PLAN_TIMES = {"total_s": "scp_time", "solver_s": "solver_time", "cvxpy_s": "cvxpy_time",
                   "linearize_s": "linearize_time"}

    if TYPE_CHECKING:
        # the per-step arrays, set from the run record's schema (RUN_FIELDS)
        def __getattr__(self, name: str) -> np.ndarray: ...

    def __init__(self, T: int, N: int, options: ClosedLoopOptions,
                 layout: StateLayout | None = None) -> None:
        from ..world.state_layout import POSITION_VELOCITY_LAYOUT
        from .record import RUN_ARRAYS, RUN_FIELDS

        self.T = T
        self.layout = POSITION_VELOCITY_LAYOUT if layout is None else layout
        self.events = dict.fromkeys(EVENT_NAMES, 0)
        self.snapshot_steps = _snapshot_steps(T, options.n_snapshots)
        m = min(options.snapshot_particles, N)
        self.snap_idx = np.unique(np.linspace(0, N - 1, m).round().astype(int))
        S, M = self.snapshot_steps.size, self.snap_idx.size
        # every array the recorder fills, as the run record's schema defines it
        self._fields = [f.name for f in RUN_ARRAYS
                        if f.source == "recorder" and f.name != "snapshot_steps"]
        for name in self._fields:
            setattr(self, name, RUN_FIELDS[name].allocate(T, S, M, self.layout.n_x))

    def measurement(self, k: int, z: float, info: UpdateInfo | None,
                    estimator: Estimator) -> None:
        """Record step ``k``'s reading, the update (``None``: rejected) and the estimate:
        the update's mean and covariance before resampling, else the estimator's."""
        self.z[k] = z
        ev = self.events
        if info is not None:
            self.ess[k] = float(getattr(info, "ess_after", estimator.ess))
            self.resampled[k] = bool(getattr(info, "resampled", False))
            self.tempering_stages[k] = int(getattr(info, "tempering_stages", 0) or 0)
            self.collapse_detected[k] = bool(getattr(info, "collapse_detected", False))
            skipped = bool(getattr(info, "skipped", False))
            self.measured[k] = not skipped
            ev["filter_resampled"] += int(self.resampled[k])
            ev["filter_tempered"] += int(self.tempering_stages[k] > 0)
            ev["filter_collapse_detected"] += int(self.collapse_detected[k])
            ev["measurement_skipped"] += int(skipped)
        self.ess_final[k] = float(estimator.ess)
        if not np.isfinite(self.ess[k]):
            self.ess[k] = self.ess_final[k]
        mean, cov = getattr(info, "mean", None), getattr(info, "cov", None)
        if mean is None or cov is None:       # no update at k: the predicted cloud
            mean, cov = estimator.mean(), estimator.cov()
        self.x_est[k], self.P[k] = mean, cov
        hit = np.flatnonzero(self.snapshot_steps == k)
        if hit.size:
            self.snapshot_particles[hit[0]] = estimator.particles[self.snap_idx]
            self.snapshot_weights[hit[0]] = estimator.weights[self.snap_idx]

    def consistency(self, k: int, x_true: np.ndarray) -> None:
        """The horizontal NEES of step ``k`` against the true state."""
        self.nees[k] = _nees_horizontal(self.x_est[k] - x_true, self.P[k],
                                        self.layout.horizontal_index)

    def plan(self, l: int, plan: Plan, used_fallback: Fallback, seeded: bool,
             finite: bool) -> None:
        """Record the planner's answer at step ``l`` and the fallback taken."""
        ev = self.events
        self.scp_nit[l] = int(plan.nit)
        self.scp_success[l] = bool(plan.success)
        self.scp_status[l] = str(plan.status)[:32]
        self.scp_message[l] = str(plan.message)[:200]
        self.scp_cost[l] = float(plan.cost)
        self.seeded[l] = seeded
        self.fallback[l] = int(used_fallback)
        for key, name in self._PLAN_TIMES.items():
            if key in plan.timings:
                getattr(self, name)[l] = float(plan.timings[key])
        ev["seeded_solves"] += int(seeded)
        ev["scp_not_success"] += int(not plan.success)
        for key, v in (getattr(plan, "solver_events", None) or {}).items():
            if key in ev:
                ev[key] += int(v)
        ev["scp_nonfinite"] += int(not finite)
        if used_fallback.event:
            ev[used_fallback.event] += 1

    def result(self, **kw: Any) -> RunResult:
        """The :class:`~sqp_tan.loop.record.RunResult`; ``kw`` gives the identity
        fields (policy, run_index, scenario_hash, wall_time, x_true, truth, target,
        scenario, provenance, estimator)."""
        from .record import RunResult

        truth = kw.pop("truth")
        return RunResult(
            **kw, **{name: getattr(self, name) for name in self._fields},
            process_noise=np.asarray(truth.process_noise, float),
            measurement_noise=np.asarray(truth.measurement_noise, float),
            snapshot_steps=self.snapshot_steps, events=self.events,
            state={} if self.layout.is_default() else self.layout.to_dict())


def _nees_horizontal(err: np.ndarray, P: np.ndarray,
                     hor: slice | list[int] = slice(0, 2)) -> float:
    """``e^T P^{-1} e / 2`` of the horizontal position (1 on average when consistent)."""
    try:
        e, Ph = err[hor], (P[hor, hor] if isinstance(hor, slice) else P[np.ix_(hor, hor)])
        return float(e @ np.linalg.solve(Ph, e)) / 2.0
    except np.linalg.LinAlgError:
        return float("inf")


def _snapshot_steps(T: int, n: int) -> np.ndarray:
    if n <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.round(np.linspace(0, T, min(n, T + 1))).astype(int))
