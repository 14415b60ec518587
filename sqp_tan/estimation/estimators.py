"""State estimators behind one protocol, and a registry of them.

An estimator follows :class:`Estimator`: ``initialize(m0, P0)``, ``predict(u)``,
``update(z) -> UpdateInfo``, ``mean()``, ``cov()``, ``planning_set(ns, rng, rule)``
and the read-only properties ``particles``, ``weights``, ``ess``,
``n_particles``, ``diagnostics``, ``last_info``. Two are registered:

* ``"pf"``: the regularised particle filter
  (:class:`~sqp_tan.filter.ParticleFilter`), planning set ``"most_likely"``;
* ``"mpf"``: the marginalised particle filter
  (:class:`~sqp_tan.mpf.MarginalizedParticleFilter`), linear dynamics only,
  planning set ``"systematic"``.

A scenario's default, ``estimator = "auto"``, is the mpf for linear dynamics and the
pf otherwise (:func:`estimator_name`).

Each declares the planning-set rule it pairs with (the rule of
``Scenario(planning_set="auto")``, :func:`planning_set_rule`).
:func:`estimator_record` is what a run file records about its estimator, and
:func:`make_estimator` builds the scenario's estimator (``Scenario.estimator``,
TOML key ``estimator``, CLI ``--estimator``). Running one on a given flight
(:func:`~sqp_tan.fixed_flight.estimate`) and the converged-filter yardstick
are in :mod:`sqp_tan.fixed_flight`.

>>> estimator_names()
['mpf', 'pf']
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from .._validation import positive_int
from ..registry import Registry
from ..world.state_layout import state_layout
from .filter import FilterOptions, ParticleFilter, UpdateInfo

if TYPE_CHECKING:
    from ..world.dynamics import Dynamics
    from ..world.measurement import Altimeter
    from .mpf import MarginalizedParticleFilter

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
    "estimator_name",
    "estimator_record",
    "AUTO_PLANNING_SET",
    "AUTO_ESTIMATOR",
]


@runtime_checkable
class Estimator(Protocol):
    """What the closed loop and :func:`estimate` need from a state estimator."""

    n_particles: int
    last_info: UpdateInfo | None

    def initialize(self, m0: ArrayLike, P0: ArrayLike) -> None:
        """Reset to the prior ``N(m0, P0)``."""

    def predict(self, u: ArrayLike) -> None:
        """Time update with the control ``u`` (3,)."""

    def update(self, z: float) -> UpdateInfo:
        """Measurement update (a non-finite ``z`` is skipped)."""

    def mean(self) -> np.ndarray:
        """State estimate, shape ``(n_x,)``."""

    def cov(self) -> np.ndarray:
        """Covariance of the estimate, shape ``(n_x, n_x)``."""

    def planning_set(self, ns: int, rng: np.random.Generator | None, rule: str = "most_likely"
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The ``(ns, n_x)`` particles and ``(ns,)`` weights the planner optimises over,
        chosen by a planning-set ``rule`` (:mod:`sqp_tan.planning_set`)."""

    @property
    def particles(self) -> np.ndarray:
        """Particles ``(N, n_x)``."""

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


def register_estimator(name: str, *, planning_set: str = "most_likely"
                       ) -> Callable[[EstimatorFactory], EstimatorFactory]:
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

    def deco(factory: EstimatorFactory) -> EstimatorFactory:
        factory.planning_set_rule = planning_set  # type: ignore[attr-defined]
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
def _make_pf(dynamics: Dynamics, measurement: Altimeter, n_particles: int,
             rng: np.random.Generator, options: FilterOptions | None) -> ParticleFilter:
    return ParticleFilter(dynamics, measurement, n_particles, rng, options)


@register_estimator("mpf", planning_set="systematic")
def _make_mpf(dynamics: Dynamics, measurement: Altimeter, n_particles: int,
              rng: np.random.Generator, options: FilterOptions | None
              ) -> MarginalizedParticleFilter:
    from .mpf import MarginalizedParticleFilter

    return MarginalizedParticleFilter(dynamics, measurement, n_particles, rng, options)


#: the ``Scenario.planning_set`` value that means "the estimator's own rule"
AUTO_PLANNING_SET = "auto"
#: the ``Scenario.estimator`` value that means "the better filter the dynamics allow":
#: ``"mpf"`` for linear 6-state dynamics, ``"pf"`` otherwise (:func:`estimator_name`)
AUTO_ESTIMATOR = "auto"


def estimator_name(sc: Any) -> str:
    """The registered estimator a scenario flies: ``sc.estimator``, or for ``"auto"``
    (the default) ``"mpf"`` when its dynamics are linear with the 6-state
    position-velocity layout (the one the marginalised filter splits) and ``"pf"``
    otherwise (e.g. the 7-state ``"biased-altimeter"``).

    The marginalised filter is the better estimator wherever it applies: closer to
    the exact posterior at the same ``N`` and a lower fisher/straight ratio in the
    closed loop (``docs/results.md``, "Estimator defaults").

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    str
        A name of :func:`estimator_names`.

    Examples
    --------
    >>> from sqp_tan import Scenario
    >>> estimator_name(Scenario.default()), estimator_name(Scenario.default(dynamics="drag"))
    ('mpf', 'pf')
    >>> estimator_name(Scenario.default(estimator="pf"))
    'pf'
    """
    name = getattr(sc, "estimator", "pf")
    if name != AUTO_ESTIMATOR:
        return name
    model = sc.dynamics_model()
    mpf_applies = (bool(getattr(model, "is_linear", False))
                   and state_layout(model).is_default())
    return "mpf" if mpf_applies else "pf"


def planning_set_rule(sc: Any) -> str:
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
    >>> planning_set_rule(Scenario.default(estimator="pf")), planning_set_rule(Scenario.default())
    ('most_likely', 'systematic')
    >>> planning_set_rule(Scenario.default(estimator="mpf", planning_set="most_likely"))
    'most_likely'
    """
    rule = getattr(sc, "planning_set", AUTO_PLANNING_SET)
    if rule != AUTO_PLANNING_SET:
        return rule
    factory = get_estimator(estimator_name(sc))
    return getattr(factory, "planning_set_rule", "most_likely")


def estimator_record(est: Estimator, sc: Any) -> dict[str, Any]:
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
        "name": estimator_name(sc),
        "class": type(est).__name__,
        "n_particles": int(est.n_particles),
        "planning_set": planning_set_rule(sc),
        "options": (dataclasses.asdict(opts)
                    if dataclasses.is_dataclass(opts) and not isinstance(opts, type) else {}),
        "diagnostics": {k: int(v) for k, v in dict(getattr(est, "diagnostics", {})).items()},
    }
    extra = getattr(est, "extra_diagnostics", None)
    if callable(extra):
        out["extra"] = extra()
    return out


def filter_options(sc: Any) -> FilterOptions:
    """The :class:`~sqp_tan.filter.FilterOptions` of a scenario: its ``filter`` part.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    FilterOptions
    """
    return sc.filter


def make_estimator(sc: Any, dynamics: Dynamics, measurement: Altimeter,
                   rng: np.random.Generator | int, *, name: str | None = None,
                   n_particles: int | None = None,
                   options: FilterOptions | None = None) -> Estimator:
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
    options : FilterOptions, optional
        Overrides the scenario's filter options (:func:`filter_options`).

    Returns
    -------
    Estimator
    """
    name = estimator_name(sc) if name is None else name
    n = sc.N if n_particles is None else positive_int("n_particles", n_particles)
    opts = filter_options(sc) if options is None else options
    return get_estimator(name)(dynamics, measurement, n, rng, opts)


def estimator_factory(sc: Any) -> Callable[[Dynamics, Altimeter, np.random.Generator], Estimator]:
    """``make(dynamics, measurement, rng) -> Estimator`` for the closed loop.

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    callable
    """
    get_estimator(estimator_name(sc))  # fail early on an unknown name

    def make(dynamics: Dynamics, measurement: Altimeter, rng: np.random.Generator) -> Estimator:
        return make_estimator(sc, dynamics, measurement, rng)

    return make
