"""An estimator on a fixed flight: :func:`estimate`, and the converged-filter yardstick.

:func:`estimate` runs a registered estimator (:mod:`sqp_tan.estimators`) on a
given flight, its controls and altimeter readings, with the measurement gating
and recovery rules of the closed loop (the same
:class:`~sqp_tan.loop_parts.MeasurementGate` and
:class:`~sqp_tan.loop_parts.Recorder`), so a researcher can test an estimator on
recorded data; ``filter_options`` overrides the scenario's filter options for
that run. :func:`reference_estimate` is the exact reference: the unregularised
marginalised particle filter at ``N = 10^5`` (:meth:`FilterOptions.reference
<sqp_tan.estimation.options.FilterOptions.reference>`), the yardstick the
estimators are measured against (docs/results.md). :func:`converged_errors`
re-runs an estimator with many particles on a recorded run (the converged-filter
yardstick of a campaign, ``Scenario.converged_n``).

This module sits above both :mod:`sqp_tan.closed_loop` and
:mod:`sqp_tan.estimators` (it uses the loop's options and seed streams), so
neither of those needs to import the other's caller.

>>> import numpy as np
>>> from sqp_tan import Scenario
>>> sc = Scenario.default(T=3, N=500)
>>> res = estimate(sc, np.zeros((3, 3)), [1400.0, 1400.0, np.nan], estimator="mpf", rng=0)
>>> res.mean.shape, res.cov.shape, res.ess.shape, res.events["measurement_skipped"]
((4, 6), (4, 6, 6), (4,), 1)
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._validation import as_array, as_generator, check_memory, compact_repr
from ..errors import ParameterError, ShapeError
from ..estimation.estimators import estimator_name, make_estimator
from ..estimation.options import FilterOptions
from ..world.measurement import Altimeter
from ..world.state_layout import state_layout
from .closed_loop import ClosedLoopOptions, run_streams
from .parts import MeasurementGate, Recorder

if TYPE_CHECKING:
    from .record import RunResult

__all__ = ["EstimateResult", "estimate", "reference_estimate", "resolve_filter_options",
           "ESTIMATE_EVENTS", "converged_stream", "converged_errors", "CONVERGED_STREAM",
           "REFERENCE_N"]


# ----------------------------------------------------------------------------- gating
#: the estimator events of :func:`estimate` (a subset of the closed loop's
#: :data:`~sqp_tan.loop_parts.EVENT_NAMES`, counted by the same code)
ESTIMATE_EVENTS = (
    "filter_resampled", "filter_tempered", "filter_collapse_detected",
    "filter_collapse_error", "measurement_skipped", "measurement_outlier",
    "filter_reinitialized",
)


# ----------------------------------------------------------------------------- estimate
@dataclass(frozen=True)
class EstimateResult:
    """The estimates of :func:`estimate` at k = 0..T (k = 0: before the first control).

    Attributes
    ----------
    mean : numpy.ndarray (T+1, n_x)
        State estimate at step k: the update's weighted mean before any
        resampling (:attr:`UpdateInfo.mean <sqp_tan.filter.UpdateInfo.mean>`),
        ``estimator.mean()`` when there was no update.
    cov : numpy.ndarray (T+1, n_x, n_x)
        Its covariance.
    ess : numpy.ndarray (T+1,)
        ESS after the update at step k, before any resampling (the ESS of the
        current weights when the reading was skipped or rejected).
    step_time : numpy.ndarray (T+1,)
        Wall time (s) of step k: the update at k = 0, predict + update after.
    events : dict
        Counts of :data:`ESTIMATE_EVENTS`.
    estimator : str
        Registry name of the estimator.
    n_particles : int
    diagnostics : dict
        The estimator's own counters at the end.
    filter_options : dict
        The :class:`~sqp_tan.estimation.options.FilterOptions` it ran with.
    """

    mean: np.ndarray
    cov: np.ndarray
    ess: np.ndarray
    step_time: np.ndarray
    events: dict
    estimator: str
    n_particles: int
    diagnostics: dict
    filter_options: dict = dataclasses.field(default_factory=dict)

    def __repr__(self) -> str:
        return compact_repr(self)


#: largest plausible control (m/s^2, about 1000 g): beyond it a flight is not a flight
MAX_ACCELERATION = 1e4
#: the memory one particle takes in an estimator, with its working copies (bytes)
PARTICLE_BYTES = 1000.0


def estimate(scenario: Any, controls: ArrayLike, measurements: ArrayLike, *,
             estimator: str | None = None, n_particles: int | None = None,
             rng: np.random.Generator | np.random.SeedSequence | int, z0: float | None = None,
             options: ClosedLoopOptions | None = None,
             filter_options: FilterOptions | Mapping[str, Any] | None = None
             ) -> EstimateResult:
    """Run an estimator on a fixed flight: given controls and altimeter readings.

    The same per-step code as the closed loop: the estimator from the registry
    (:func:`make_estimator`) initialised at ``N(m0, P0)``, then for k = 1..T
    ``predict(controls[k-1])`` and the reading ``measurements[k-1]`` through
    the closed loop's gate and recorder (:class:`~sqp_tan.loop_parts.MeasurementGate`:
    dropouts, outliers, collapse errors, re-initialisation;
    :class:`~sqp_tan.loop_parts.Recorder`: the estimate is the update's mean and
    covariance before resampling, as in the closed loop).

    Parameters
    ----------
    scenario : Scenario
        Dynamics, terrain, ``R``, prior and filter settings.
    controls : array_like (T, 3)
        The applied accelerations, finite.
    measurements : array_like (T,)
        ``measurements[k]`` is the altimeter reading after control ``k``; NaN is
        a dropout.
    estimator : str, optional
        Registry name (:func:`estimator_names`); default the scenario's
        (:func:`~sqp_tan.estimators.estimator_name`: ``"auto"`` is ``"mpf"`` for
        linear dynamics, ``"pf"`` otherwise).
    n_particles : int, optional
        Default ``scenario.N``.
    rng : numpy.random.Generator, int or numpy.random.SeedSequence
        A generator is used as the estimator's stream. A seed (int or
        SeedSequence) is the seed of a closed-loop run: the estimator gets that
        run's filter stream (:func:`~sqp_tan.closed_loop.run_streams`), so a
        recorded closed-loop run is reproduced.
    z0 : float, optional
        A reading before the first control (the closed loop's ``Z_0``).
    options : ClosedLoopOptions, optional
        The gate's settings (outlier threshold, re-initialisation).
    filter_options : FilterOptions or mapping, optional
        The estimator's options for this run instead of ``scenario.filter``: a
        :class:`~sqp_tan.estimation.options.FilterOptions`, or a mapping of some of
        its fields that replace the scenario's (e.g. ``{"regularize": False}``),
        validated by :class:`~sqp_tan.estimation.options.FilterOptions`
        (:func:`resolve_filter_options`). A scenario itself only records
        ``resampling``, ``ess_threshold`` and ``regularize``; this reaches every
        field.

    Returns
    -------
    EstimateResult

    Raises
    ------
    ShapeError
        ``controls`` not ``(T, 3)`` with ``T >= 1`` or not finite, ``measurements``
        not ``(T,)``, a non-scalar ``z0``.
    UnknownNameError
        Unknown estimator name.
    ParameterError
        An estimator that refuses the scenario's model (e.g. ``"mpf"`` with drag);
        an unknown field or a bad value in ``filter_options``.
    """
    if not callable(getattr(scenario, "dynamics_model", None)) or \
            not callable(getattr(scenario, "terrain_model", None)):
        raise ParameterError(f"scenario must be a Scenario; got {type(scenario).__name__}")
    fopts = resolve_filter_options(scenario, filter_options)
    u = as_array("controls", controls, (None, 3))
    T = u.shape[0]
    if T < 1:
        raise ShapeError("controls must hold at least one control (shape (T, 3), T >= 1)")
    if np.max(np.abs(u)) > MAX_ACCELERATION:
        raise ParameterError(
            f"controls must be accelerations of at most {MAX_ACCELERATION:g} m/s^2 in "
            f"magnitude; the largest is {np.max(np.abs(u)):.3g}")
    n = int(n_particles) if isinstance(n_particles, (int, np.integer)) and \
        not isinstance(n_particles, bool) else int(getattr(scenario, "N", 0))
    check_memory(PARTICLE_BYTES * float(n) + 2000.0 * (T + 1),
                 f"estimate with {n} particles", "lower n_particles")
    zs = as_array("measurements", measurements, None, finite=False)
    if zs.shape != (T,):
        raise ShapeError(
            f"measurements must have shape (T,) = ({T},), one reading after each of the "
            f"{T} controls (NaN for a dropout; a reading before the first control goes in "
            f"z0); got shape {zs.shape}")
    if z0 is not None:
        z0 = float(as_array("z0", z0, (), finite=False))
    if isinstance(rng, (int, np.integer, np.random.SeedSequence)) and not isinstance(rng, bool):
        rng = run_streams(rng)[1]
    rng = as_generator(rng)
    name = estimator_name(scenario) if estimator is None else estimator
    options = options or ClosedLoopOptions()
    dyn = scenario.dynamics_model()
    lay = state_layout(dyn)
    meas = Altimeter(scenario.terrain_model(), scenario.R, lay)
    est = make_estimator(scenario, dyn, meas, rng, name=name, n_particles=n_particles,
                         options=fopts)
    rec = Recorder(T, est.n_particles, options, lay)
    gate = MeasurementGate(est, meas, options, scenario.P0, rec.events)
    times = np.empty(T + 1)

    def step(k: int, z: float | None) -> None:
        info = gate.assimilate(z) if z is not None else None
        rec.measurement(k, np.nan if z is None else z, info, est)

    t0 = time.perf_counter()
    est.initialize(np.asarray(scenario.m0), np.asarray(scenario.P0))
    step(0, z0)
    times[0] = time.perf_counter() - t0
    for k in range(1, T + 1):
        t0 = time.perf_counter()
        est.predict(u[k - 1])
        step(k, float(zs[k - 1]))
        times[k] = time.perf_counter() - t0
    events = {k: rec.events[k] for k in ESTIMATE_EVENTS}
    return EstimateResult(mean=rec.x_est, cov=rec.P, ess=rec.ess, step_time=times,
                          events=events,
                          estimator=name, n_particles=int(est.n_particles),
                          diagnostics=dict(est.diagnostics),
                          filter_options=fopts.to_dict())


def resolve_filter_options(scenario: Any, filter_options: FilterOptions | Mapping[str, Any]
                           | None = None) -> FilterOptions:
    """The filter options of :func:`estimate`: ``scenario.filter``, replaced by
    ``filter_options`` (a :class:`~sqp_tan.estimation.options.FilterOptions`, or a
    mapping of some of its fields).

    Parameters
    ----------
    scenario : Scenario
    filter_options : FilterOptions or mapping, optional

    Returns
    -------
    FilterOptions

    Raises
    ------
    ParameterError
        A field that ``FilterOptions`` does not have (the valid ones are listed),
        a value it refuses, or neither a ``FilterOptions`` nor a mapping.

    Examples
    --------
    >>> from sqp_tan import Scenario
    >>> resolve_filter_options(Scenario.default(), {"regularize": False}).regularize
    False
    >>> resolve_filter_options(Scenario.default(), {"bandwith_scale": 0.2})
    Traceback (most recent call last):
    ...
    sqp_tan.errors.ParameterError: filter_options: unknown field(s) bandwith_scale; valid: ...
    """
    base = getattr(scenario, "filter", None) or FilterOptions()
    if filter_options is None:
        return base
    if isinstance(filter_options, FilterOptions):
        return filter_options
    if not isinstance(filter_options, Mapping):
        raise ParameterError(
            f"filter_options must be a FilterOptions or a mapping of its fields; got "
            f"{type(filter_options).__name__}")
    valid = [f.name for f in dataclasses.fields(FilterOptions)]
    unknown = [str(k) for k in filter_options if k not in valid]
    if unknown:
        raise ParameterError(f"filter_options: unknown field(s) {', '.join(unknown)}; "
                             f"valid: {', '.join(valid)}")
    return dataclasses.replace(base, **dict(filter_options))


#: particles of the exact reference (:func:`reference_estimate`)
REFERENCE_N = 100_000


def reference_estimate(scenario: Any, controls: ArrayLike, measurements: ArrayLike, *,
                       rng: np.random.Generator | np.random.SeedSequence | int,
                       n_particles: int = REFERENCE_N, z0: float | None = None,
                       options: ClosedLoopOptions | None = None) -> EstimateResult:
    """The exact reference on a fixed flight: the unregularised marginalised filter.

    ``estimate(scenario, controls, measurements, estimator="mpf",
    n_particles=10**5, filter_options=FilterOptions.reference(), ...)``: no
    jitter, shrinkage or tempering, so no smoothing of a multimodal posterior,
    only Monte Carlo error (:meth:`FilterOptions.reference
    <sqp_tan.estimation.options.FilterOptions.reference>`). It is the yardstick
    of docs/results.md ("Against the exact reference"). Needs linear dynamics
    (the marginalised filter's model).

    Parameters
    ----------
    scenario : Scenario
    controls : array_like (T, 3)
    measurements : array_like (T,)
    rng : numpy.random.Generator, int or numpy.random.SeedSequence
        As for :func:`estimate`.
    n_particles : int
        Default :data:`REFERENCE_N` (10^5).
    z0 : float, optional
    options : ClosedLoopOptions, optional

    Returns
    -------
    EstimateResult
    """
    return estimate(scenario, controls, measurements, estimator="mpf",
                    n_particles=n_particles, rng=rng, z0=z0, options=options,
                    filter_options=FilterOptions.reference(scenario.filter.resampling))


# ----------------------------------------------------------------------------- yardstick
#: the child of a run's seed (:func:`~sqp_tan.experiments.run_seed`) that drives the
#: converged-filter re-run of that run: after its truth, filter and controller
#: streams, children 0, 1 and 2 (:func:`~sqp_tan.closed_loop.run_streams`)
CONVERGED_STREAM = 3


def converged_stream(seed: int, run_index: int) -> np.random.Generator:
    """The generator of the converged-filter re-run of run ``run_index``.

    ``SeedSequence(seed, spawn_key=(run_index, CONVERGED_STREAM))``: a child of the
    run's seed of its own, independent of the run's three streams, the same for
    every policy of that run index (common random numbers).

    Parameters
    ----------
    seed : int
        The campaign's root seed (``Scenario.seed``).
    run_index : int

    Returns
    -------
    numpy.random.Generator

    Examples
    --------
    >>> a = converged_stream(0, 3).standard_normal(2)
    >>> b = converged_stream(0, 3).standard_normal(2)
    >>> bool((a == b).all())
    True
    """
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(run_index), CONVERGED_STREAM))
    return np.random.default_rng(ss)


def converged_errors(scenario: Any, run: RunResult, n_particles: int, *,
                     options: ClosedLoopOptions | None = None) -> np.ndarray:
    """Error of the converged filter re-run on one closed-loop run's flight.

    :func:`estimate` with ``n_particles`` particles of the scenario's estimator on
    the run's recorded controls ``run.u`` and readings ``run.z`` (``z[0]`` as
    ``z0``), with its own stream (:func:`converged_stream`).

    Parameters
    ----------
    scenario : Scenario
        The scenario that flew the run.
    run : RunResult
    n_particles : int
    options : ClosedLoopOptions, optional
        The gate's settings (default the closed loop's defaults).

    Returns
    -------
    numpy.ndarray (T+1, n_x)
        The re-run's estimate minus the true state, ``k = 0..T``.
    """
    res = estimate(scenario, run.u, run.z[1:], z0=float(run.z[0]), n_particles=n_particles,
                   rng=converged_stream(scenario.seed, run.run_index), options=options)
    return res.mean - np.asarray(run.x_true, dtype=np.float64)
