"""The receding-horizon loop of the paper's Algorithm 1 (Fisher feedback control).

One *run* flies a simulated drone from a true initial state drawn from
``N(m0, P0)`` to the target. The particle filter updates on ``Z_0`` before the
first control (the paper's ``I_0 = Z_0``); then at every step ``l = 0..T-1``:

1. take the planner's ``Ns`` particles from the filter (the scenario's
   ``planning_set`` rule, default ``"auto"``: the estimator's own,
   :func:`~sqp_tan.estimators.planning_set_rule`, the paper's most likely
   particles for the particle filter, with ties broken at random by the
   controller's generator, see :mod:`sqp_tan.planning_set`), draw fresh fixed noise samples
   ``noise (n, Ns, 6) ~ N(0, Q)`` with the controller's own generator, and set
   ``P_l`` to the covariance of the current estimate;
2. solve the deterministic problem ``P_CF^l`` (a *planner*, one per policy),
   warm-started from the previous plan shifted by one step (first step: straight
   guidance); seeded starts (detours to either side) are asked for at ``l = 0``
   and whenever the warm start runs over flat ground, where the Fisher gradient
   vanishes and a straight-line start would stay straight;
3. apply the first control to the true drone (true process noise), propagate
   all ``N`` particles, take the measurement (true measurement noise), update the
   filter and estimate the state by the weighted mean and covariance of the
   updated cloud *before* it is resampled and jittered (the paper's
   ``sum_i w_i x_i``; :attr:`~sqp_tan.filter.UpdateInfo.mean`);
4. advance the filter-conditioned information recursion
   (:class:`~sqp_tan.pcrb.PCRBTracker`) on the filter's particles; the Monte
   Carlo PCRB of a campaign is computed from the true states of its runs
   (:func:`sqp_tan.pcrb.monte_carlo_pcrb`).

Faults never stop a run: a solve that fails (solver failure, an exception, or
``success = False`` other than an iteration cap / collapsed trust region, see
:attr:`ClosedLoopOptions.accept_unconverged`) or returns a non-finite plan falls
back to the previous plan's next control, else to straight guidance, else to
zero acceleration; a non-finite control is never applied; every such event is
counted in :attr:`RunResult.events <sqp_tan.run_record.RunResult.events>`
(:data:`~sqp_tan.loop_parts.EVENT_NAMES`). The planner's subproblem solves are
counted too: solver errors, inaccurate solutions and non-finite solutions.

Filter faults never stop a run either:

- a non-finite measurement (sensor dropout) is skipped: prediction only
  (``measurement_skipped``);
- an **outlier** that no particle explains, ``min_i |z - h(x_i)| > outlier_sigma
  sqrt(R)`` (:attr:`ClosedLoopOptions.outlier_sigma`, default 30), is skipped
  before it reaches the filter (``measurement_outlier``): its likelihood is below
  ``exp(-450)`` for every particle, so weighting by it would collapse the cloud
  onto whichever particle happens to be least wrong;
- a :class:`~sqp_tan.errors.FilterCollapseError` (the likelihood is zero or not
  finite for every particle, e.g. a cloud entirely off a map whose off-map
  policy is ``"nan"``) leaves the filter unchanged and the measurement skipped
  (``filter_collapse_error``);
- **recovery**: after :attr:`ClosedLoopOptions.reinit_after` consecutive
  measurements rejected in these two ways (the filter has lost track, it is not
  a single bad reading), the cloud is re-initialised around the current
  estimate with covariance ``reinit_inflation * P + reinit_prior * P0`` (the
  last particle covariance inflated, plus a share of the prior so that a
  collapsed cloud gets a real search volume) and equal weights
  (``filter_reinitialized``).

Policies are registered by name (:func:`~sqp_tan.policies.register_policy`): ``"fisher"`` (the
scenario's ``beta``) and ``"straight"`` (``beta = 0``: the same SCP machinery,
a convex QP solved in one or two iterations).

>>> from sqp_tan.policies import policy_names
>>> policy_names()
['fisher', 'straight']
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from .._typing import FloatArray
from .._validation import as_generator
from ..errors import ParameterError, SolverWarning
from ..estimation.estimators import estimator_record, planning_set_rule
from ..planning.policies import Plan, PlanRequest, make_planner
from ..world.geo import georef_record
from ..world.measurement import Altimeter
from ..world.state_layout import state_layout
from .options import ClosedLoopOptions
from .parts import MeasurementGate, Recorder, World, choose_control, plan_is_finite
from .provenance import (
    dependency_versions,
    record_dict,
    run_provenance,
    scenario_hash,
    scenario_terrain,
)
from .record import RunResult
from .streams import SeedLike, Truth, draw_truth, run_streams

if TYPE_CHECKING:
    from ..estimation.estimators import Estimator
    from ..planning.policies import Planner
    from ..world.dynamics import Dynamics
    from ..world.terrain import Terrain

    #: ``factory(dynamics, measurement, rng) -> Estimator`` (the filter of a run)
    FilterFactory = Callable[[Dynamics, Altimeter, np.random.Generator], Estimator]

# ClosedLoopOptions, Truth, draw_truth, run_streams, scenario_hash, run_provenance and
# scenario_terrain, which this module used to define, live in .options, .streams and
# .provenance now; they stay importable from here for scripts of the flat layout
__all__ = ["ClosedLoop", "LoopStep", "run_closed_loop"]

def _shift(prev: np.ndarray | None, n: int) -> np.ndarray | None:
    """The previous plan shifted by one step, cut or padded (last control) to ``n`` rows."""
    if prev is None or prev.shape[0] < 2:
        return None
    u = prev[1:]
    if u.shape[0] >= n:
        return u[:n].copy()
    return np.vstack([u, np.repeat(u[-1:], n - u.shape[0], axis=0)])


def _rms_slope(dynamics: Dynamics, terrain: Terrain, particles: FloatArray,
               weights: FloatArray, noise: FloatArray, u: FloatArray) -> float:
    """Weighted RMS terrain slope along the particles' trajectories under ``u``."""
    from ..estimation.fisher import propagate_particles

    X, _ = propagate_particles(dynamics, particles, noise, u, sensitivities=False)
    g = terrain.gradient(X[1:, :, state_layout(dynamics).horizontal_index])   # (n, Ns, 2)
    s2 = np.einsum("kic,kic,i->", g, g, weights) / max(1, u.shape[0])
    return float(np.sqrt(s2))


def _default_filter_factory(sc: Any) -> FilterFactory:
    """``make(dynamics, measurement, rng)``: the scenario's estimator, from the registry."""
    from ..estimation.estimators import estimator_factory

    return estimator_factory(sc)


# ----------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class LoopStep:
    """What one receding step of a :class:`ClosedLoop` did (yielded by its iterator).

    Attributes
    ----------
    l : int
        The step, ``0 .. T-1``.
    u : ndarray (3,)
        The control applied (after clipping to ``u_max``).
    plan : Plan
        The planner's answer at this step (its ``u`` is the whole plan).
    fallback : Fallback
        Which control sequence was applied (the plan, the shifted warm start, ...).
    x_true : ndarray (6,)
        The true state after the control (``x_{l+1}``).
    mean, cov : ndarray (6,), (6, 6)
        The estimate after the measurement ``z_{l+1}``.
    measured : bool
        Whether ``z_{l+1}`` was assimilated (not a dropout nor gated out).
    """

    l: int
    u: np.ndarray
    plan: Plan
    fallback: Any
    x_true: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    measured: bool

    def __repr__(self) -> str:
        return (f"LoopStep(l={self.l}, u={np.round(self.u, 3).tolist()}, "
                f"fallback={getattr(self.fallback, 'name', self.fallback)}, "
                f"measured={self.measured})")


class ClosedLoop:
    """One closed-loop run (the paper's Algorithm 1), driven one receding step at a time.

    Iterating over it flies the run and yields a :class:`LoopStep` per step;
    :meth:`result` then gives the :class:`~sqp_tan.loop.record.RunResult`.
    :func:`run_closed_loop` is exactly ``for _ in loop: pass; loop.result()``.

    >>> import sqp_tan
    >>> sc = sqp_tan.Scenario.default(T=2, N=200, Ns=8)
    >>> loop = sqp_tan.ClosedLoop(sc, "straight", rng=0)
    >>> [step.l for step in loop], loop.result().u.shape
    ([0, 1], (2, 3))

    Parameters
    ----------
    sc, policy, rng, truth, filter_rng, controller_rng, run_index, options, filter_factory
        As :func:`run_closed_loop`.
    """

    def __init__(self, sc: Any, policy: str | Planner = "fisher", rng: SeedLike = None, *,
                 truth: Truth | None = None, filter_rng: np.random.Generator | int | None = None,
                 controller_rng: np.random.Generator | int | None = None, run_index: int = 0,
                 options: ClosedLoopOptions | None = None,
                 filter_factory: FilterFactory | None = None) -> None:
        from ..estimation.pcrb import PCRBTracker

        self._t_run = time.perf_counter()
        self.sc, self.run_index = sc, int(run_index)
        self.options = options = options or ClosedLoopOptions()
        self.truth, filter_rng, self._rng = _streams(sc, rng, truth, filter_rng,
                                                     controller_rng)
        self.planner = make_planner(policy, sc) if isinstance(policy, str) else policy
        self.name = getattr(self.planner, "name", str(policy))
        self._seeding_ok = (bool(getattr(self.planner, "supports_seeding", False))
                            and sc.seeded_starts and options.seeding != "never")
        self._dyn, self._ter = sc.dynamics_model(), scenario_terrain(sc)
        lay = state_layout(self._dyn)
        meas = Altimeter(self._ter, sc.R, lay)
        self.estimator = (filter_factory or _default_filter_factory(sc))(
            self._dyn, meas, filter_rng)
        self._world = World(self.truth, self._dyn, meas, sc.T)
        self._rec = Recorder(sc.T, sc.N, options, lay)
        self._gate = MeasurementGate(self.estimator, meas, options, sc.P0, self._rec.events)
        self._tracker = PCRBTracker(self._dyn, meas, sc.P0)
        self._rule = planning_set_rule(sc)
        self._prev_plan: np.ndarray | None = None
        self._started = False
        self.steps_done = 0

    def __repr__(self) -> str:
        return (f"ClosedLoop(policy={self.name!r}, run_index={self.run_index}, "
                f"step {self.steps_done} of {self.sc.T})")

    def _observe(self, k: int) -> None:
        z = self._world.measure(k)
        self._rec.measurement(k, z, self._gate.assimilate(z), self.estimator)
        self._rec.consistency(k, self._world.x[k])

    def _start(self) -> None:
        """``k = 0``: the prior, the reading ``Z_0`` and ``J_0``."""
        sc, est, rec = self.sc, self.estimator, self._rec
        est.initialize(np.asarray(sc.m0), np.asarray(sc.P0))
        self._observe(0)
        rec.J[0] = self._tracker.initialize(est.particles, est.weights,
                                            measured=bool(rec.measured[0]))
        self._started = True

    def step(self) -> LoopStep:
        """Fly receding step ``l = steps_done``: plan, apply, measure, update."""
        if not self._started:
            self._start()
        l, sc, rec, est = self.steps_done, self.sc, self._rec, self.estimator
        if l >= sc.T:
            raise StopIteration
        t_step = time.perf_counter()
        n = sc.horizon_length(l)
        ps, ws = _planning_particles(est, sc.Ns, self._rng, self._rule)
        noise = self._dyn.sample_noise(self._rng, (n, sc.Ns))
        warm = _shift(self._prev_plan, n)
        seeded = self._seeding_ok and _want_seed(self.options, l, warm, self._dyn,
                                                 self._ter, ps, ws, noise)
        plan = _ask(self.planner, PlanRequest(step=l, particles=ps, weights=ws, noise=noise,
                                              P=rec.P[l], warm_start=warm, seeded=seeded),
                    n, self.name, rec.events)
        used, how = choose_control(plan, warm, n,
                                   accept_unconverged=self.options.accept_unconverged)
        rec.plan(l, plan, how, seeded, plan_is_finite(plan, n))
        u = np.clip(used[0], -float(sc.u_max), float(sc.u_max))
        rec.events["control_clipped"] += int(np.any(u != used[0]))
        rec.u[l] = u
        self._prev_plan = np.vstack([u[None], used[1:]])
        # the world moves, the estimator follows
        self._world.move(l, u)
        prev_p, prev_w = np.array(est.particles, copy=True), np.array(est.weights, copy=True)
        est.predict(u)
        self._observe(l + 1)
        tracker = self._tracker
        rec.J[l + 1] = (tracker.step(u, prev_p, prev_w, est.particles, est.weights)
                        if rec.measured[l + 1] else
                        tracker.skip_measurement_step(u, prev_p, prev_w))
        rec.step_time[l] = time.perf_counter() - t_step
        self.steps_done = l + 1
        return LoopStep(l=l, u=u.copy(), plan=plan, fallback=how,
                        x_true=self._world.x[l + 1].copy(), mean=rec.x_est[l + 1].copy(),
                        cov=rec.P[l + 1].copy(), measured=bool(rec.measured[l + 1]))

    def __iter__(self) -> ClosedLoop:
        return self

    def __next__(self) -> LoopStep:
        return self.step()

    def result(self) -> RunResult:
        """The run's record; every step must have been flown."""
        if self.steps_done < self.sc.T:
            raise ParameterError(f"the run has flown {self.steps_done} of {self.sc.T} steps; "
                                 "iterate the ClosedLoop to the end before result()")
        sc, ter, options = self.sc, self._ter, self.options
        return self._rec.result(
            policy=self.name, run_index=self.run_index,
            scenario_hash=scenario_hash(sc, options), provenance=run_provenance(sc, options),
            versions=dependency_versions(),
            wall_time=time.perf_counter() - self._t_run, x_true=self._world.x,
            truth=self.truth, target=np.asarray(sc.target, float).copy(),
            scenario={**record_dict(sc),
                      "terrain_source": str(getattr(ter, "source", sc.terrain)),
                      **georef_record(ter)},
            estimator=estimator_record(self.estimator, sc))


def run_closed_loop(sc: Any, policy: str | Planner = "fisher", *, rng: SeedLike = None,
                    truth: Truth | None = None,
                    filter_rng: np.random.Generator | int | None = None,
                    controller_rng: np.random.Generator | int | None = None,
                    run_index: int = 0, options: ClosedLoopOptions | None = None,
                    filter_factory: FilterFactory | None = None) -> RunResult:
    """Fly one closed-loop run (the paper's Algorithm 1).

    Parameters
    ----------
    sc : Scenario
        Model, costs and algorithm settings.
    policy : str or Planner
        A registered policy name (:func:`~sqp_tan.planning.policies.policy_names`) or a
        planner object.
    rng : int, numpy.random.SeedSequence, numpy.random.Generator or None, optional
        Root of the run's three streams (:func:`~sqp_tan.loop.streams.run_streams`):
        truth, filter, controller. ``None`` (the default) draws fresh entropy: the
        run is not reproducible unless ``truth``, ``filter_rng`` and
        ``controller_rng`` are all given.
    truth : Truth, optional
        Pre-drawn true initial state and noise (:func:`~sqp_tan.loop.streams.draw_truth`).
    filter_rng, controller_rng : numpy.random.Generator, optional
        The filter's and the controller's generators.
    run_index : int
        Recorded in the result.
    options : ClosedLoopOptions, optional
    filter_factory : callable, optional
        ``factory(dynamics, measurement, rng) -> filter`` with the
        :class:`~sqp_tan.estimation.filter.ParticleFilter` interface; default the
        scenario's estimator.

    Returns
    -------
    RunResult
    """
    loop = ClosedLoop(sc, policy, rng, truth=truth, filter_rng=filter_rng,
                      controller_rng=controller_rng, run_index=run_index, options=options,
                      filter_factory=filter_factory)
    for _ in loop:
        pass
    return loop.result()


def _streams(sc: Any, rng: SeedLike, truth: Truth | None,
             filter_rng: np.random.Generator | int | None,
             controller_rng: np.random.Generator | int | None
             ) -> tuple[Truth, np.random.Generator, np.random.Generator]:
    """The run's truth and its filter and controller generators."""
    if rng is not None or truth is None or filter_rng is None or controller_rng is None:
        t_rng, f_rng, c_rng = run_streams(rng)  # None: fresh entropy
        truth = truth if truth is not None else draw_truth(sc, t_rng)
        filter_rng = filter_rng if filter_rng is not None else f_rng
        controller_rng = controller_rng if controller_rng is not None else c_rng
    return truth, as_generator(filter_rng), as_generator(controller_rng)


def _planning_particles(est: Estimator, ns: int, rng: np.random.Generator,
                        rule: str) -> tuple[np.ndarray, np.ndarray]:
    """The planner's particles and renormalised weights (:mod:`sqp_tan.planning_set`)."""
    if hasattr(est, "planning_set"):
        ps, ws = est.planning_set(ns, rng, rule)
    else:                                   # a minimal estimator: its own most likely
        ps, ws = est.most_likely(ns)  # type: ignore[attr-defined]
    ws = np.asarray(ws, dtype=float)
    return np.asarray(ps, dtype=float), ws / ws.sum()


def _want_seed(options: ClosedLoopOptions, l: int, warm: FloatArray | None, dyn: Dynamics,
               ter: Terrain, ps: FloatArray, ws: FloatArray, noise: FloatArray) -> bool:
    """Whether this step's solve gets seeded starts (:attr:`ClosedLoopOptions.seeding`)."""
    if options.seeding == "always" or l == 0 or warm is None:
        return True
    if options.seeding == "initial":
        return False
    return _rms_slope(dyn, ter, ps, ws, noise, warm) < options.flat_slope


def _ask(planner: Planner, request: PlanRequest, n: int, name: str,
         events: dict[str, int]) -> Plan:
    """The planner's answer; an exception becomes a failed, non-finite plan."""
    try:
        return planner(request)
    except Exception as exc:  # noqa: BLE001 - a failed solve must not end the run
        events["scp_exception"] += 1
        warnings.warn(f"planner {name!r} raised at step {request.step} "
                      f"({type(exc).__name__}: {exc}); falling back", SolverWarning,
                      stacklevel=3)
        return Plan(u=np.full((n, 3), np.nan), success=False, status="exception",
                    message=f"{type(exc).__name__}: {exc}")
