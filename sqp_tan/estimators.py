"""State estimators behind one protocol, a registry of them, and :func:`estimate`.

An estimator follows :class:`Estimator`: ``initialize(m0, P0)``, ``predict(u)``,
``update(z) -> UpdateInfo``, ``mean()``, ``cov()``, ``planning_set(ns, rng, rule)``
and the read-only properties ``particles``, ``weights``, ``ess``,
``n_particles``, ``diagnostics``, ``last_info``. Two are registered:

* ``"pf"``: the regularised particle filter
  (:class:`~sqp_tan.filter.ParticleFilter`, the default), planning set
  ``"most_likely"``;
* ``"mpf"``: the marginalised particle filter
  (:class:`~sqp_tan.mpf.MarginalizedParticleFilter`), linear dynamics only,
  planning set ``"systematic"``.

Each declares the planning-set rule it pairs with (the rule of
``Scenario(planning_set="auto")``, :func:`planning_set_rule`).
:func:`estimator_record` is what a run file records about its estimator, and
:func:`converged_errors` re-runs an estimator with many particles on a recorded
flight (the converged-filter yardstick, ``Scenario.converged_n``).

:func:`make_estimator` builds the scenario's estimator (``Scenario.estimator``,
TOML key ``estimator``, CLI ``--estimator``), and :func:`estimate` runs one on
a given flight (controls and altimeter readings), with the measurement gating
and recovery rules of the closed loop.

>>> estimator_names()
['mpf', 'pf']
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
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ._validation import as_array, as_generator, positive_int
from .filter import FilterOptions, ParticleFilter, UpdateInfo
from .loop_parts import MeasurementGate, Recorder
from .measurement import Altimeter
from .registry import Registry

__all__ = [
    "Estimator",
    "ESTIMATORS",
    "register_estimator",
    "get_estimator",
    "estimator_names",
    "make_estimator",
    "estimator_factory",
    "filter_options",
    "planning_set_rule",
    "estimator_record",
    "converged_stream",
    "converged_errors",
    "CONVERGED_STREAM",
    "AUTO_PLANNING_SET",
    "EstimateResult",
    "estimate",
    "ESTIMATE_EVENTS",
]


@runtime_checkable
class Estimator(Protocol):
    """What the closed loop and :func:`estimate` need from a state estimator."""

    n_particles: int
    last_info: UpdateInfo | None

    def initialize(self, m0, P0) -> None:
        """Reset to the prior ``N(m0, P0)``."""

    def predict(self, u) -> None:
        """Time update with the control ``u`` (3,)."""

    def update(self, z) -> UpdateInfo:
        """Measurement update (a non-finite ``z`` is skipped)."""

    def mean(self) -> np.ndarray:
        """State estimate, shape ``(6,)``."""

    def cov(self) -> np.ndarray:
        """Covariance of the estimate, shape ``(6, 6)``."""

    def planning_set(self, ns: int, rng, rule: str = "most_likely"
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The ``(ns, 6)`` particles and ``(ns,)`` weights the planner optimises over,
        chosen by a planning-set ``rule`` (:mod:`sqp_tan.planning_set`)."""

    @property
    def particles(self) -> np.ndarray:
        """Particles ``(N, 6)``."""

    @property
    def weights(self) -> np.ndarray:
        """Normalised weights ``(N,)``."""

    @property
    def ess(self) -> float:
        """Effective sample size of the current weights."""

    @property
    def diagnostics(self) -> dict[str, int]:
        """Counters since construction."""


#: ``factory(dynamics, measurement, n_particles, rng, options) -> Estimator``
EstimatorFactory = Callable[..., Any]

#: registry ``name -> factory`` (see :func:`register_estimator`)
ESTIMATORS = Registry("estimator")


def register_estimator(name: str, *, planning_set: str = "most_likely"):
    """Decorator registering ``factory(dynamics, measurement, n_particles, rng, options)``.

    ``options`` is a :class:`~sqp_tan.filter.FilterOptions`. The name can then be
    given as ``Scenario(estimator=name)``, the TOML key ``estimator`` or
    ``--estimator``. A factory should refuse, with a
    :class:`~sqp_tan.errors.ParameterError`, models it cannot estimate.

    Parameters
    ----------
    name : str
        Registry key.
    planning_set : str
        The estimator's own planning-set rule (:mod:`sqp_tan.planning_set`),
        stored as the factory's ``planning_set_rule`` attribute: the rule of
        ``Scenario(planning_set="auto")`` (see :func:`planning_set_rule`).

    Returns
    -------
    callable
        The decorator; it returns the factory unchanged.

    Examples
    --------
    >>> @register_estimator("pf-every-step")
    ... def _pf_every_step(dynamics, measurement, n, rng, options):
    ...     return ParticleFilter(dynamics, measurement, n, rng, FilterOptions(ess_threshold=1.0))
    >>> "pf-every-step" in estimator_names()
    True
    >>> del ESTIMATORS["pf-every-step"]
    """
    from .planning_set import get_planning_set

    get_planning_set(planning_set)  # UnknownNameError listing the valid rules

    def deco(factory):
        factory.planning_set_rule = planning_set
        return ESTIMATORS.register(name, factory)

    return deco


def get_estimator(name: str) -> EstimatorFactory:
    """The factory registered under ``name``.

    Parameters
    ----------
    name : str

    Returns
    -------
    callable

    Raises
    ------
    UnknownNameError
        Listing the registered names.
    """
    return ESTIMATORS.get(name)


def estimator_names() -> list[str]:
    """Registered estimator names, sorted.

    Returns
    -------
    list of str
    """
    return ESTIMATORS.names()


# the pf keeps the paper's most likely particles; the mpf's weights stay uneven
# between its rare resamplings, so its heaviest particles are a biased sample of
# the posterior and it plans with a systematic draw (docs/theory.md)
@register_estimator("pf", planning_set="most_likely")
def _make_pf(dynamics, measurement, n_particles, rng, options):
    return ParticleFilter(dynamics, measurement, n_particles, rng, options)


@register_estimator("mpf", planning_set="systematic")
def _make_mpf(dynamics, measurement, n_particles, rng, options):
    from .mpf import MarginalizedParticleFilter

    return MarginalizedParticleFilter(dynamics, measurement, n_particles, rng, options)


#: the ``Scenario.planning_set`` value that means "the estimator's own rule"
AUTO_PLANNING_SET = "auto"


def planning_set_rule(sc) -> str:
    """The planning-set rule a scenario plans with: ``sc.planning_set``, or for
    ``"auto"`` the rule its estimator declares (``planning_set_rule`` of the
    registered factory: ``"most_likely"`` for ``"pf"``, ``"systematic"`` for
    ``"mpf"``).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    str
        A registered rule of :mod:`sqp_tan.planning_set`.

    Examples
    --------
    >>> from sqp_tan import Scenario
    >>> planning_set_rule(Scenario.default()), planning_set_rule(Scenario.default(estimator="mpf"))
    ('most_likely', 'systematic')
    >>> planning_set_rule(Scenario.default(estimator="mpf", planning_set="most_likely"))
    'most_likely'
    """
    rule = getattr(sc, "planning_set", AUTO_PLANNING_SET)
    if rule != AUTO_PLANNING_SET:
        return rule
    factory = get_estimator(getattr(sc, "estimator", "pf"))
    return getattr(factory, "planning_set_rule", "most_likely")


def estimator_record(est, sc) -> dict:
    """What a run file records about its estimator (``RunResult.estimator``).

    Parameters
    ----------
    est : Estimator
        The run's estimator, after the run.
    sc : Scenario
        The scenario it ran in.

    Returns
    -------
    dict
        ``name`` (``sc.estimator``), ``class`` (the estimator's type),
        ``n_particles``, ``planning_set`` (the rule planned with,
        :func:`planning_set_rule`), ``options`` (its
        :class:`~sqp_tan.filter.FilterOptions` as a dict, when it has one),
        ``diagnostics`` (its counters at the end of the run) and, when the
        estimator has them, ``extra`` (:meth:`extra_diagnostics`, e.g. the
        marginalised filter's Riccati recursion).
    """
    opts = getattr(est, "options", None)
    out = {
        "name": str(getattr(sc, "estimator", "pf")),
        "class": type(est).__name__,
        "n_particles": int(est.n_particles),
        "planning_set": planning_set_rule(sc),
        "options": dataclasses.asdict(opts) if dataclasses.is_dataclass(opts) else {},
        "diagnostics": {k: int(v) for k, v in dict(getattr(est, "diagnostics", {})).items()},
    }
    extra = getattr(est, "extra_diagnostics", None)
    if callable(extra):
        out["extra"] = extra()
    return out


def filter_options(sc) -> FilterOptions:
    """The :class:`~sqp_tan.filter.FilterOptions` of a scenario: its ``filter`` part.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    FilterOptions
    """
    return sc.filter


def make_estimator(sc, dynamics, measurement, rng, *, name: str | None = None,
                   n_particles: int | None = None):
    """The scenario's estimator (``sc.estimator``, ``sc.N`` particles, its filter options).

    Parameters
    ----------
    sc : Scenario
    dynamics : Dynamics
    measurement : Altimeter
    rng : numpy.random.Generator
        The estimator's generator.
    name : str, optional
        Overrides ``sc.estimator``.
    n_particles : int, optional
        Overrides ``sc.N``.

    Returns
    -------
    Estimator
    """
    name = getattr(sc, "estimator", "pf") if name is None else name
    n = sc.N if n_particles is None else positive_int("n_particles", n_particles)
    return get_estimator(name)(dynamics, measurement, n, rng, filter_options(sc))


def estimator_factory(sc) -> Callable[..., Any]:
    """``make(dynamics, measurement, rng) -> Estimator`` for the closed loop.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    callable
    """
    get_estimator(getattr(sc, "estimator", "pf"))  # fail early on an unknown name

    def make(dynamics, measurement, rng):
        return make_estimator(sc, dynamics, measurement, rng)

    return make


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
    mean : numpy.ndarray (T+1, 6)
        State estimate at step k: the update's weighted mean before any
        resampling (:attr:`UpdateInfo.mean <sqp_tan.filter.UpdateInfo.mean>`),
        ``estimator.mean()`` when there was no update.
    cov : numpy.ndarray (T+1, 6, 6)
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
    """

    mean: np.ndarray
    cov: np.ndarray
    ess: np.ndarray
    step_time: np.ndarray
    events: dict
    estimator: str
    n_particles: int
    diagnostics: dict


def estimate(scenario, controls, measurements, *, estimator: str | None = None,
             n_particles: int | None = None, rng, z0: float | None = None,
             options=None) -> EstimateResult:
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
        Registry name (:func:`estimator_names`); default ``scenario.estimator``.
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
        An estimator that refuses the scenario's model (e.g. ``"mpf"`` with drag).
    """
    from .closed_loop import ClosedLoopOptions, run_streams
    from .errors import ShapeError

    u = as_array("controls", controls, (None, 3))
    T = u.shape[0]
    if T < 1:
        raise ShapeError("controls must hold at least one control (shape (T, 3), T >= 1)")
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
    name = getattr(scenario, "estimator", "pf") if estimator is None else estimator
    options = options or ClosedLoopOptions()
    dyn = scenario.dynamics_model()
    meas = Altimeter(scenario.terrain_model(), scenario.R)
    est = make_estimator(scenario, dyn, meas, rng, name=name, n_particles=n_particles)
    rec = Recorder(T, est.n_particles, options)
    gate = MeasurementGate(est, meas, options, scenario.P0, rec.events)
    times = np.empty(T + 1)

    def step(k, z):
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
                          diagnostics=dict(est.diagnostics))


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


def converged_errors(scenario, run, n_particles: int, *, options=None) -> np.ndarray:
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
    numpy.ndarray (T+1, 6)
        The re-run's estimate minus the true state, ``k = 0..T``.
    """
    res = estimate(scenario, run.u, run.z[1:], z0=float(run.z[0]), n_particles=n_particles,
                   rng=converged_stream(scenario.seed, run.run_index), options=options)
    return res.mean - np.asarray(run.x_true, dtype=np.float64)
