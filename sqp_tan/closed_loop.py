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

import dataclasses
import functools
import hashlib
import json
import time
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from ._validation import as_generator, positive, positive_int
from .errors import ParameterError, SolverWarning
from .estimators import estimator_record, planning_set_rule
from .geo import georef_record
from .loop_parts import MeasurementGate, Recorder, World, choose_control, plan_is_finite
from .measurement import Altimeter
from .policies import Plan, PlanRequest, make_planner
from .run_record import RunResult

__all__ = [
    "ClosedLoopOptions",
    "Truth",
    "draw_truth",
    "run_streams",
    "run_closed_loop",
    "scenario_hash",
    "run_provenance",
    "terrain_digest",
    "scenario_terrain",
]

# ----------------------------------------------------------------------------- options
@dataclass(frozen=True)
class ClosedLoopOptions:
    """Settings of the closed loop that are not part of the scenario.

    Parameters
    ----------
    seeding : {"auto", "initial", "always", "never"}
        When a policy that supports seeded starts gets them: ``"auto"`` at ``l = 0``
        and when the warm start runs over flat ground (see ``flat_slope``),
        ``"initial"`` at ``l = 0`` only (and whenever there is no warm start),
        ``"always"`` at every step, ``"never"``. The scenario's ``seeded_starts =
        false`` switches them off whatever this says.
    flat_slope : float
        The warm start is "on flat ground" when the weighted RMS terrain slope
        along the ``Ns`` particles' nominal trajectories is below this value
        (dimensionless; the default map's flat land is below 0.01, its hills
        about 0.3).
    n_snapshots : int
        Number of steps at which a particle subsample is kept for figures
        (spread evenly over ``0..T``, always including 0 and T); 0 keeps none.
    snapshot_particles : int
        Particles kept per snapshot (an evenly spaced deterministic subset).
    accept_unconverged : bool
        Apply a finite plan whose SCP stopped at the iteration cap or with a
        collapsed trust region (status ``"iteration_limit"`` or
        ``"radius_collapsed"``): the trust-region SCP only accepts cost
        decreases, so such a plan is feasible and no worse than its start. Such
        solves are still counted as ``scp_not_success``. ``False`` is the strict
        rule: fall back whenever ``success`` is false.
    outlier_sigma : float
        A measurement is an outlier, and is skipped, when even the best particle
        misses it by more than ``outlier_sigma`` noise standard deviations,
        ``min_i |z - h(x_i)| > outlier_sigma * sqrt(R)``; ``inf`` disables the
        gate. > 0.
    reinit_after : int
        Re-initialise the cloud after this many consecutive measurements were
        rejected (outliers or :class:`~sqp_tan.errors.FilterCollapseError`);
        0 never re-initialises.
    reinit_inflation : float
        Factor on the last particle covariance of the re-initialised cloud, >= 1.
    reinit_prior : float
        Share of the prior covariance ``P0`` added to it, >= 0.
    """

    seeding: str = "auto"
    flat_slope: float = 0.05
    n_snapshots: int = 5
    snapshot_particles: int = 300
    accept_unconverged: bool = True
    outlier_sigma: float = 30.0
    reinit_after: int = 2
    reinit_inflation: float = 4.0
    reinit_prior: float = 0.25

    def __post_init__(self) -> None:
        if self.seeding not in ("auto", "initial", "always", "never"):
            raise ParameterError(
                f"seeding must be 'auto', 'initial', 'always' or 'never'; "
                f"got {self.seeding!r}")
        if not isinstance(self.accept_unconverged, (bool, np.bool_)):
            raise ParameterError(
                f"accept_unconverged must be True or False; got {self.accept_unconverged!r}")
        object.__setattr__(self, "flat_slope", positive("flat_slope", self.flat_slope))
        object.__setattr__(self, "n_snapshots",
                           positive_int("n_snapshots", self.n_snapshots, minimum=0))
        object.__setattr__(self, "snapshot_particles",
                           positive_int("snapshot_particles", self.snapshot_particles))
        try:
            sig = float(self.outlier_sigma)
        except (TypeError, ValueError):
            sig = float("nan")
        if not sig > 0:
            raise ParameterError(
                f"outlier_sigma must be > 0 (inf disables the gate); got {self.outlier_sigma!r}")
        object.__setattr__(self, "outlier_sigma", sig)
        object.__setattr__(self, "reinit_after",
                           positive_int("reinit_after", self.reinit_after, minimum=0))
        infl = positive("reinit_inflation", self.reinit_inflation)
        if infl < 1.0:
            raise ParameterError(f"reinit_inflation must be >= 1; got {self.reinit_inflation!r}")
        object.__setattr__(self, "reinit_inflation", infl)
        object.__setattr__(self, "reinit_prior",
                           positive("reinit_prior", self.reinit_prior, allow_zero=True))


# ----------------------------------------------------------------------------- randomness
@dataclass(frozen=True)
class Truth:
    """The pre-drawn randomness of the simulated world for one run.

    Shared by every policy of the same run index (paired comparison).

    Attributes
    ----------
    x0 : array (6,)
        True initial state, drawn from ``N(m0, P0)``.
    process_noise : array (T, 6)
        True process noise ``xi_k ~ N(0, Q)``, k = 0..T-1.
    measurement_noise : array (T+1,)
        True altimeter noise ``eta_k ~ N(0, R)``, k = 0..T.
    """

    x0: np.ndarray
    process_noise: np.ndarray
    measurement_noise: np.ndarray


def draw_truth(sc, rng) -> Truth:
    """Draw a run's true initial state and noise sequences (in a fixed order).

    Parameters
    ----------
    sc : Scenario
    rng : numpy.random.Generator or int

    Returns
    -------
    Truth
    """
    rng = as_generator(rng)
    L = np.linalg.cholesky(np.asarray(sc.P0))
    x0 = np.asarray(sc.m0) + L @ rng.standard_normal(6)
    xi = sc.dynamics_model().sample_noise(rng, sc.T)
    eta = np.sqrt(sc.R) * rng.standard_normal(sc.T + 1)
    return Truth(x0=x0, process_noise=xi, measurement_noise=eta)


def run_streams(seed) -> tuple[np.random.Generator, np.random.Generator, np.random.Generator]:
    """The three independent generators of a run: truth, filter, controller.

    ``seed`` is an int or a :class:`numpy.random.SeedSequence`; the campaign passes
    ``SeedSequence(sc.seed, spawn_key=(r,))`` (equal to
    ``SeedSequence(sc.seed).spawn(K)[r]`` for any ``K > r``), so run ``r`` sees the
    same streams whatever the number of runs, jobs or execution order.
    """
    if isinstance(seed, np.random.SeedSequence):
        ss = seed
    elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0:
        ss = np.random.SeedSequence(int(seed))
    else:
        hint = (" (a Generator cannot be split into the run's three reproducible streams; "
                "pass a seed, or truth, filter_rng and controller_rng)"
                if isinstance(seed, np.random.Generator) else "")
        raise ParameterError(f"rng must be a seed: an int >= 0 or a numpy.random.SeedSequence; "
                             f"got {seed!r}{hint}")
    truth, filt, ctrl = ss.spawn(3)
    return (np.random.default_rng(truth), np.random.default_rng(filt),
            np.random.default_rng(ctrl))


# ----------------------------------------------------------------------------- helpers
def scenario_terrain(sc):
    """The scenario's terrain model, ``sc.terrain_model()`` (loaded once, cached).

    Parameters
    ----------
    sc : Scenario

    Returns
    -------
    Terrain
    """
    return sc.terrain_model()


def terrain_digest(terrain) -> str:
    """A hash of what a terrain model computes from: its class and its public data.

    Grid maps are hashed by their arrays (``x``, ``y``, ``z``: the heights read
    from the file, not the file's name), analytic maps by their parameters.

    Parameters
    ----------
    terrain : Terrain

    Returns
    -------
    str
        16 hex digits.
    """
    key = id(terrain)
    hit = _DIGESTS.get(key)
    if hit is not None and hit[0] is terrain:
        return hit[1]
    h = hashlib.sha256(f"{type(terrain).__module__}.{type(terrain).__qualname__}".encode())
    _feed(h, {k: v for k, v in vars(terrain).items()
              if not k.startswith("_") and k != "source"}, depth=0)
    digest = h.hexdigest()[:16]
    if len(_DIGESTS) > 32:
        _DIGESTS.clear()
    _DIGESTS[key] = (terrain, digest)
    return digest


_DIGESTS: dict[int, tuple[Any, str]] = {}


def _feed(h, v, depth: int) -> None:
    """Feed a plain value, array or container into hash ``h`` (type-tagged)."""
    if isinstance(v, np.ndarray):
        h.update(f"<a {v.dtype.str} {v.shape}>".encode())
        h.update(np.ascontiguousarray(v).tobytes())
    elif isinstance(v, dict):
        h.update(b"<d>")
        for k in sorted(v, key=str):
            h.update(str(k).encode())
            _feed(h, v[k], depth + 1)
    elif isinstance(v, (list, tuple)):
        h.update(f"<l {len(v)}>".encode())
        for x in v:
            _feed(h, x, depth + 1)
    elif v is None or isinstance(v, (bool, int, float, str, np.generic)):
        h.update(f"<{type(v).__name__} {v!r}>".encode())
    elif hasattr(v, "__dict__") and depth < 3:
        h.update(f"<o {type(v).__qualname__}>".encode())
        _feed(h, {k: x for k, x in vars(v).items() if not k.startswith("_")}, depth + 1)
    else:
        h.update(f"<{type(v).__qualname__}>".encode())


def run_provenance(sc, options: ClosedLoopOptions | None = None) -> dict[str, str]:
    """Digests of everything that determines run ``r`` of a scenario.

    Parameters
    ----------
    sc : Scenario
    options : ClosedLoopOptions, optional
        Default ``ClosedLoopOptions()``.

    Returns
    -------
    dict
        ``scenario`` (every field but ``runs`` and ``converged_n``: neither changes
        run ``r``, so a campaign can be extended and resumed), ``terrain``
        (:func:`terrain_digest` of the loaded map), ``options`` (the closed-loop
        options and the defaults of the SCP, trust-region and filter options) and
        ``version`` (the package version).
    """
    from . import __version__

    d = _record_dict(sc)
    d.pop("runs", None)
    d.pop("converged_n", None)  # a campaign option: the runs do not depend on it
    try:
        digest = terrain_digest(scenario_terrain(sc))
    except Exception:  # noqa: BLE001 - the hash must not fail where the terrain does
        digest = "unloadable:" + str(sc.terrain)
    opts = {"closed_loop": dataclasses.asdict(options or ClosedLoopOptions()),
            **_option_defaults()}

    def sha(obj) -> str:
        text = json.dumps(obj, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    return {"scenario": sha(d), "terrain": digest, "options": sha(opts),
            "version": str(__version__)}


#: the fixed values the SCP fields a scenario sets take in the hash of the SCP
#: defaults (they are hashed with the scenario itself): the defaults the hash was
#: defined with, so the hash of a run does not change with the defaults of those
#: fields and finished runs resume
_SCENARIO_SET_SCP = dict(solver="osqp", fisher_model="hessian", max_iter=30,
                         seeded_starts=False)


@functools.cache
def _option_defaults() -> dict[str, str]:
    """The defaults of the option classes a run uses but the scenario does not set."""
    from .filter import FilterOptions
    from .scp_options import SCPOptions

    return {"scp_defaults": _repr_without(SCPOptions(**_SCENARIO_SET_SCP), _ADDED_NOOP),
            "filter_defaults": repr(FilterOptions())}


#: option fields added after the hash was defined, with the value at which they change
#: nothing: left out of the hashed text at that value, so that old runs still resume
#: (``metric`` is a field of the nested ``TrustRegionOptions``)
_ADDED_NOOP = {"polish": None, "metric": "control"}


def _repr_without(options, noop: dict) -> str:
    """The dataclass ``repr`` of ``options`` without the fields at their no-op value
    (nested option dataclasses likewise)."""
    def text(v):
        return _repr_without(v, noop) if dataclasses.is_dataclass(v) else repr(v)

    parts = [f"{f.name}={text(getattr(options, f.name))}" for f in dataclasses.fields(options)
             if f.repr and not (f.name in noop and getattr(options, f.name) == noop[f.name])]
    return f"{type(options).__name__}({', '.join(parts)})"


def scenario_hash(sc, options: ClosedLoopOptions | None = None) -> str:
    """A short hash of everything that determines a single run's result.

    The hash of :func:`run_provenance`: the scenario (except ``runs``), the
    terrain's data, the options and the package version. A campaign reuses a run
    file only when this hash is unchanged.

    Parameters
    ----------
    sc : Scenario
    options : ClosedLoopOptions, optional

    Returns
    -------
    str
        16 hex digits.
    """
    text = json.dumps(run_provenance(sc, options), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _shift(prev: np.ndarray | None, n: int) -> np.ndarray | None:
    """The previous plan shifted by one step, cut or padded (last control) to ``n`` rows."""
    if prev is None or prev.shape[0] < 2:
        return None
    u = prev[1:]
    if u.shape[0] >= n:
        return u[:n].copy()
    return np.vstack([u, np.repeat(u[-1:], n - u.shape[0], axis=0)])


def _rms_slope(dynamics, terrain, particles, weights, noise, u) -> float:
    """Weighted RMS terrain slope along the particles' trajectories under ``u``."""
    from .fisher import propagate_particles

    X, _ = propagate_particles(dynamics, particles, noise, u, sensitivities=False)
    g = terrain.gradient(X[1:, :, :2])                 # (n, Ns, 2)
    s2 = np.einsum("kic,kic,i->", g, g, weights) / max(1, u.shape[0])
    return float(np.sqrt(s2))


def _default_filter_factory(sc):
    """``make(dynamics, measurement, rng)``: the scenario's estimator, from the registry."""
    from .estimators import estimator_factory

    return estimator_factory(sc)


# ----------------------------------------------------------------------------- the loop
def run_closed_loop(sc, policy="fisher", *, rng=None, truth: Truth | None = None,
                    filter_rng=None, controller_rng=None, run_index: int = 0,
                    options: ClosedLoopOptions | None = None,
                    filter_factory=None) -> RunResult:
    """Fly one closed-loop run (the paper's Algorithm 1).

    Parameters
    ----------
    sc : Scenario
        Model, costs and algorithm settings.
    policy : str or Planner
        A registered policy name (:func:`~sqp_tan.policies.policy_names`) or a
        planner object.
    rng : int or numpy.random.SeedSequence, optional
        Root of the run's three streams (:func:`run_streams`): truth, filter,
        controller. Needed unless ``truth``, ``filter_rng`` and ``controller_rng``
        are all given.
    truth : Truth, optional
        Pre-drawn true initial state and noise (:func:`draw_truth`).
    filter_rng, controller_rng : numpy.random.Generator, optional
        The filter's and the controller's generators.
    run_index : int
        Recorded in the result.
    options : ClosedLoopOptions, optional
    filter_factory : callable, optional
        ``factory(dynamics, measurement, rng) -> filter`` with the
        :class:`~sqp_tan.filter.ParticleFilter` interface; default the scenario's
        particle filter.

    Returns
    -------
    RunResult
    """
    from .pcrb import PCRBTracker

    t_run = time.perf_counter()
    options = options or ClosedLoopOptions()
    truth, filter_rng, controller_rng = _streams(sc, rng, truth, filter_rng, controller_rng)
    planner = make_planner(policy, sc) if isinstance(policy, str) else policy
    name = getattr(planner, "name", str(policy))
    seeding_ok = (bool(getattr(planner, "supports_seeding", False)) and sc.seeded_starts
                  and options.seeding != "never")
    T, Ns, u_max = sc.T, sc.Ns, float(sc.u_max)
    dyn, ter = sc.dynamics_model(), scenario_terrain(sc)
    meas = Altimeter(ter, sc.R)
    est = (filter_factory or _default_filter_factory(sc))(dyn, meas, filter_rng)
    world = World(truth, dyn, meas, T)
    rec = Recorder(T, sc.N, options)
    gate = MeasurementGate(est, meas, options, sc.P0, rec.events)
    tracker = PCRBTracker(dyn, meas, sc.P0)

    def observe(k: int) -> None:
        z = world.measure(k)
        rec.measurement(k, z, gate.assimilate(z), est)
        rec.consistency(k, world.x[k])

    est.initialize(np.asarray(sc.m0), np.asarray(sc.P0))     # k = 0: prior, Z_0, J_0
    observe(0)
    rec.J[0] = tracker.initialize(est.particles, est.weights, measured=bool(rec.measured[0]))
    prev_plan: np.ndarray | None = None
    rule = planning_set_rule(sc)
    for l in range(T):
        t_step = time.perf_counter()
        n = sc.horizon_length(l)
        ps, ws = _planning_particles(est, Ns, controller_rng, rule)
        noise = dyn.sample_noise(controller_rng, (n, Ns))
        warm = _shift(prev_plan, n)
        seeded = seeding_ok and _want_seed(options, l, warm, dyn, ter, ps, ws, noise)
        plan = _ask(planner, PlanRequest(step=l, particles=ps, weights=ws, noise=noise,
                                         P=rec.P[l], warm_start=warm, seeded=seeded),
                    n, name, rec.events)
        used, how = choose_control(plan, warm, n,
                                   accept_unconverged=options.accept_unconverged)
        rec.plan(l, plan, how, seeded, plan_is_finite(plan, n))
        u = np.clip(used[0], -u_max, u_max)
        rec.events["control_clipped"] += int(np.any(u != used[0]))
        rec.u[l] = u
        prev_plan = np.vstack([u[None], used[1:]])
        # the world moves, the estimator follows
        world.move(l, u)
        prev_p, prev_w = np.array(est.particles, copy=True), np.array(est.weights, copy=True)
        est.predict(u)
        observe(l + 1)
        rec.J[l + 1] = (tracker.step(u, prev_p, prev_w, est.particles, est.weights)
                        if rec.measured[l + 1] else
                        tracker.skip_measurement_step(u, prev_p, prev_w))
        rec.times["step"][l] = time.perf_counter() - t_step

    return rec.result(
        policy=name, run_index=int(run_index), scenario_hash=scenario_hash(sc, options),
        provenance=run_provenance(sc, options),
        wall_time=time.perf_counter() - t_run, x_true=world.x, truth=truth,
        target=np.asarray(sc.target, float).copy(),
        scenario={**_record_dict(sc),
                  "terrain_source": str(getattr(ter, "source", sc.terrain)),
                  **georef_record(ter)},
        estimator=estimator_record(est, sc))


def _record_dict(sc) -> dict:
    """``sc.to_dict()`` with ``planning_set`` resolved (``"auto"``: the estimator's rule),
    as hashed and recorded: a resolved rule and its ``"auto"`` spelling fly the same run."""
    return {**sc.to_dict(), "planning_set": planning_set_rule(sc)}


def _streams(sc, rng, truth, filter_rng, controller_rng):
    """The run's truth and its filter and controller generators."""
    if rng is None and (truth is None or filter_rng is None or controller_rng is None):
        raise ParameterError("give rng (a seed), or truth, filter_rng and controller_rng")
    if rng is not None:
        t_rng, f_rng, c_rng = run_streams(rng)
        truth = truth if truth is not None else draw_truth(sc, t_rng)
        filter_rng = filter_rng if filter_rng is not None else f_rng
        controller_rng = controller_rng if controller_rng is not None else c_rng
    return truth, as_generator(filter_rng), as_generator(controller_rng)


def _planning_particles(est, ns: int, rng, rule: str) -> tuple[np.ndarray, np.ndarray]:
    """The planner's particles and renormalised weights (:mod:`sqp_tan.planning_set`)."""
    if hasattr(est, "planning_set"):
        ps, ws = est.planning_set(ns, rng, rule)
    else:                                   # a minimal estimator: its own most likely
        ps, ws = est.most_likely(ns)
    ws = np.asarray(ws, dtype=float)
    return np.asarray(ps, dtype=float), ws / ws.sum()


def _want_seed(options, l, warm, dyn, ter, ps, ws, noise) -> bool:
    """Whether this step's solve gets seeded starts (:attr:`ClosedLoopOptions.seeding`)."""
    if options.seeding == "always" or l == 0 or warm is None:
        return True
    if options.seeding == "initial":
        return False
    return _rms_slope(dyn, ter, ps, ws, noise, warm) < options.flat_slope


def _ask(planner, request, n: int, name: str, events: dict) -> Plan:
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
