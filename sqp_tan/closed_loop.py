"""The receding-horizon loop of the paper's Algorithm 1 (Fisher feedback control).

One *run* flies a simulated drone from a true initial state drawn from
``N(m0, P0)`` to the target. The particle filter updates on ``Z_0`` before the
first control (the paper's ``I_0 = Z_0``); then at every step ``l = 0..T-1``:

1. take the filter's ``Ns`` most likely particles (weights renormalised), draw
   fresh fixed noise samples ``noise (n, Ns, 6) ~ N(0, Q)`` with the controller's
   own generator, and set ``P_l = pf.cov()``;
2. solve the deterministic problem ``P_CF^l`` (a *planner*, one per policy),
   warm-started from the previous plan shifted by one step (first step: straight
   guidance); seeded starts (detours to either side) are asked for at ``l = 0``
   and whenever the warm start runs over flat ground, where the Fisher gradient
   vanishes and a straight-line start would stay straight;
3. apply the first control to the true drone (true process noise), propagate
   all ``N`` particles, take the measurement (true measurement noise), update the
   filter and estimate the state by the weighted mean;
4. advance the posterior Cramér-Rao bound (:class:`~sqp_tan.fisher.PCRBTracker`)
   on the filter's particles.

Faults never stop a run: a solve that fails (solver failure, an exception, or
``success = False`` other than an iteration cap / collapsed trust region, see
:attr:`ClosedLoopOptions.accept_unconverged`) or returns a non-finite plan falls
back to the previous plan's next control, else to straight guidance, else to
zero acceleration; a non-finite control is never applied; every such event is
counted in :attr:`RunResult.events`. The planner's subproblem solves are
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

Policies are registered by name (:func:`register_policy`): ``"fisher"`` (the
scenario's ``beta``) and ``"straight"`` (``beta = 0``: the same SCP machinery,
a convex QP solved in one or two iterations).

>>> from sqp_tan.closed_loop import policy_names
>>> policy_names()
['fisher', 'straight']
"""

from __future__ import annotations

import hashlib
import json
import time
import warnings
from dataclasses import dataclass

import numpy as np

from ._validation import as_generator, positive, positive_int
from .errors import (
    FilterCollapseError,
    MeasurementWarning,
    ParameterError,
    SolverWarning,
)
from .measurement import Altimeter
from .policies import (
    Plan,
    Planner,
    PlanRequest,
    SCPPlanner,
    make_planner,
    policy_names,
    register_policy,
)
from .run_record import RunResult

__all__ = [
    "ClosedLoopOptions",
    "PlanRequest",
    "Plan",
    "Planner",
    "SCPPlanner",
    "Truth",
    "RunResult",
    "draw_truth",
    "run_streams",
    "run_closed_loop",
    "register_policy",
    "policy_names",
    "make_planner",
    "scenario_hash",
    "scenario_terrain",
    "EVENT_NAMES",
]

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
_UNCONVERGED_OK = ("iteration_limit", "radius_collapsed")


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
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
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


def scenario_hash(sc) -> str:
    """A short hash of everything that determines a single run's result.

    Everything in ``sc.to_dict()`` except ``runs`` (the number of runs does not
    change run ``r``, so a campaign can be extended and resumed), plus the
    terrain's source description.
    """
    d = sc.to_dict()
    d.pop("runs", None)
    try:
        d["_terrain_source"] = str(getattr(scenario_terrain(sc), "source", sc.terrain))
    except Exception:  # noqa: BLE001 - the hash must not fail where the terrain does
        d["_terrain_source"] = str(sc.terrain)
    text = json.dumps(d, sort_keys=True, default=str)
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


def _nees_horizontal(err: np.ndarray, P: np.ndarray) -> float:
    """``e^T P^{-1} e / 2`` of the horizontal position (1 for a consistent filter)."""
    P2 = P[:2, :2]
    e = err[:2]
    try:
        return float(e @ np.linalg.solve(P2, e)) / 2.0
    except np.linalg.LinAlgError:
        return float("inf")


def _snapshot_steps(T: int, n: int) -> np.ndarray:
    if n <= 0:
        return np.zeros(0, dtype=int)
    return np.unique(np.round(np.linspace(0, T, min(n, T + 1))).astype(int))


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
        A registered policy name (:func:`policy_names`) or a planner object.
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
    from .fisher import PCRBTracker

    t_run = time.perf_counter()
    options = options or ClosedLoopOptions()
    if rng is None and (truth is None or filter_rng is None or controller_rng is None):
        raise ParameterError("give rng (a seed), or truth, filter_rng and controller_rng")
    if rng is not None:
        t_rng, f_rng, c_rng = run_streams(rng)
        truth = truth if truth is not None else draw_truth(sc, t_rng)
        filter_rng = filter_rng if filter_rng is not None else f_rng
        controller_rng = controller_rng if controller_rng is not None else c_rng
    filter_rng = as_generator(filter_rng)
    controller_rng = as_generator(controller_rng)
    planner = make_planner(policy, sc) if isinstance(policy, str) else policy
    name = getattr(planner, "name", str(policy))
    seeding_ok = (bool(getattr(planner, "supports_seeding", False)) and sc.seeded_starts
                  and options.seeding != "never")

    T, Ns = sc.T, sc.Ns
    dyn = sc.dynamics_model()
    ter = scenario_terrain(sc)
    meas = Altimeter(ter, sc.R)
    pf = (filter_factory or _default_filter_factory(sc))(dyn, meas, filter_rng)
    tracker = PCRBTracker(dyn, meas, sc.P0)
    u_max = float(sc.u_max)

    x_true = np.empty((T + 1, 6))
    x_est = np.empty((T + 1, 6))
    Ps = np.empty((T + 1, 6, 6))
    Js = np.empty((T + 1, 6, 6))
    z = np.empty(T + 1)
    ess = np.empty(T + 1)
    ess_after = np.empty(T + 1)
    resampled = np.zeros(T + 1, dtype=bool)
    tempering = np.zeros(T + 1, dtype=np.int64)
    collapse = np.zeros(T + 1, dtype=bool)
    nees = np.empty(T + 1)
    u_app = np.empty((T, 3))
    nit = np.zeros(T, dtype=np.int64)
    success = np.zeros(T, dtype=bool)
    status = np.empty(T, dtype="<U32")
    message = np.empty(T, dtype="<U200")
    cost = np.full(T, np.nan)
    seeded = np.zeros(T, dtype=bool)
    fallback = np.zeros(T, dtype=np.int64)
    times = {k: np.full(T, np.nan) for k in
             ("step", "total_s", "solver_s", "cvxpy_s", "linearize_s")}
    events = dict.fromkeys(EVENT_NAMES, 0)
    snap_steps = _snapshot_steps(T, options.n_snapshots)
    m = min(options.snapshot_particles, sc.N)
    snap_idx = np.unique(np.linspace(0, sc.N - 1, m).round().astype(int))
    snap_p = np.empty((snap_steps.size, snap_idx.size, 6))
    snap_w = np.empty((snap_steps.size, snap_idx.size))

    rejected = [0]                      # consecutive rejected measurements
    sd_meas = float(np.sqrt(sc.R))

    def reject(k):
        """A measurement the filter cannot use: skip it, re-initialise if it repeats."""
        rejected[0] += 1
        if options.reinit_after and rejected[0] >= options.reinit_after:
            m = pf.mean()
            P = options.reinit_inflation * pf.cov() + options.reinit_prior * np.asarray(sc.P0)
            pf.initialize(m, 0.5 * (P + P.T))
            events["filter_reinitialized"] += 1
            rejected[0] = 0
        return False

    def measure(k):
        z[k] = float(meas.predict(x_true[k])) + float(truth.measurement_noise[k])
        if np.isfinite(z[k]) and np.isfinite(options.outlier_sigma):
            with np.errstate(invalid="ignore", over="ignore"):
                miss = np.abs(z[k] - meas.predict(pf.particles))
            miss = miss[np.isfinite(miss)]
            if miss.size and float(miss.min()) > options.outlier_sigma * sd_meas:
                events["measurement_outlier"] += 1
                return reject(k)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", MeasurementWarning)
                info = pf.update(z[k])
        except FilterCollapseError:
            events["filter_collapse_error"] += 1
            return reject(k)
        ess[k] = float(getattr(info, "ess_after", pf.ess))
        ess_after[k] = float(pf.ess)
        resampled[k] = bool(getattr(info, "resampled", False))
        tempering[k] = int(getattr(info, "tempering_stages", 0) or 0)
        collapse[k] = bool(getattr(info, "collapse_detected", False))
        events["filter_resampled"] += int(resampled[k])
        events["filter_tempered"] += int(tempering[k] > 0)
        events["filter_collapse_detected"] += int(collapse[k])
        skipped = bool(getattr(info, "skipped", False))
        events["measurement_skipped"] += int(skipped)
        if not skipped:
            rejected[0] = 0
        return not skipped

    def record(k):
        if not np.isfinite(ess[k]):
            ess[k] = ess_after[k] = float(pf.ess)
        x_est[k] = pf.mean()
        Ps[k] = pf.cov()
        nees[k] = _nees_horizontal(x_est[k] - x_true[k], Ps[k])
        hit = np.flatnonzero(snap_steps == k)
        if hit.size:
            snap_p[hit[0]] = pf.particles[snap_idx]
            snap_w[hit[0]] = pf.weights[snap_idx]

    # k = 0: prior cloud, first measurement, J_0
    ess[:] = np.nan
    x_true[0] = truth.x0
    pf.initialize(np.asarray(sc.m0), np.asarray(sc.P0))
    measure(0)
    Js[0] = tracker.initialize(pf.particles, pf.weights)
    record(0)

    prev_plan: np.ndarray | None = None
    for l in range(T):
        t_step = time.perf_counter()
        n = sc.horizon_length(l)
        ps, ws = pf.most_likely(Ns)
        ws = np.asarray(ws, dtype=float)
        ws = ws / ws.sum()
        noise = dyn.sample_noise(controller_rng, (n, Ns))
        P_l = pf.cov()
        warm = _shift(prev_plan, n)
        want_seed = False
        if seeding_ok:
            if options.seeding == "always" or l == 0 or warm is None:
                want_seed = True
            elif options.seeding == "initial":
                want_seed = False
            else:
                want_seed = _rms_slope(dyn, ter, ps, ws, noise, warm) < options.flat_slope
        seeded[l] = want_seed
        events["seeded_solves"] += int(want_seed)
        req = PlanRequest(step=l, particles=np.asarray(ps, float), weights=ws, noise=noise,
                          P=P_l, warm_start=warm, seeded=want_seed)
        try:
            plan = planner(req)
        except Exception as exc:  # noqa: BLE001 - a failed solve must not end the run
            events["scp_exception"] += 1
            warnings.warn(f"planner {name!r} raised at step {l} ({type(exc).__name__}: {exc}); "
                          "falling back", SolverWarning, stacklevel=2)
            plan = Plan(u=np.full((n, 3), np.nan), success=False,
                        status="exception", message=f"{type(exc).__name__}: {exc}")
        u_plan = np.asarray(plan.u, dtype=float)
        finite = u_plan.shape == (n, 3) and bool(np.all(np.isfinite(u_plan)))
        nit[l] = int(plan.nit)
        success[l] = bool(plan.success)
        status[l] = str(plan.status)[:32]
        message[l] = str(plan.message)[:200]
        cost[l] = float(plan.cost)
        for key in ("total_s", "solver_s", "cvxpy_s", "linearize_s"):
            if key in plan.timings:
                times[key][l] = float(plan.timings[key])
        events["scp_not_success"] += int(not plan.success)
        for key, v in (getattr(plan, "solver_events", None) or {}).items():
            if key in events:
                events[key] += int(v)
        events["scp_nonfinite"] += int(not finite)
        usable = plan.success or (options.accept_unconverged
                                  and plan.status in _UNCONVERGED_OK)
        if usable and finite:
            used = u_plan
        else:
            nominal = None if plan.nominal is None else np.asarray(plan.nominal, float)
            if warm is not None and np.all(np.isfinite(warm)):
                used, fallback[l] = warm, 1
                events["fallback_previous"] += 1
            elif nominal is not None and nominal.shape == (n, 3) \
                    and np.all(np.isfinite(nominal)):
                used, fallback[l] = nominal, 2
                events["fallback_straight"] += 1
            else:
                used, fallback[l] = np.zeros((n, 3)), 3
                events["fallback_zero"] += 1
        u = used[0]
        u_clip = np.clip(u, -u_max, u_max)
        if np.any(u_clip != u):
            events["control_clipped"] += 1
        u_app[l] = u_clip
        prev_plan = np.vstack([u_clip[None], used[1:]])

        # the world moves, the filter follows
        x_true[l + 1] = dyn.step(x_true[l], u_clip, noise=truth.process_noise[l])
        prev_p = np.array(pf.particles, copy=True)
        prev_w = np.array(pf.weights, copy=True)
        pf.predict(u_clip)
        if measure(l + 1):
            Js[l + 1] = tracker.step(u_clip, prev_p, prev_w, pf.particles, pf.weights)
        else:
            Js[l + 1] = tracker.skip_measurement_step(u_clip, prev_p, prev_w)
        record(l + 1)
        times["step"][l] = time.perf_counter() - t_step

    return RunResult(
        policy=name, run_index=int(run_index), scenario_hash=scenario_hash(sc),
        wall_time=time.perf_counter() - t_run,
        x_true=x_true, x_est=x_est, P=Ps, J=Js, u=u_app, z=z, ess=ess, ess_after=ess_after,
        resampled=resampled, tempering_stages=tempering, collapse_detected=collapse,
        nees=nees, scp_nit=nit, scp_success=success, scp_status=status,
        scp_message=message, scp_cost=cost,
        seeded=seeded, fallback=fallback, step_time=times["step"],
        scp_time=times["total_s"], solver_time=times["solver_s"],
        cvxpy_time=times["cvxpy_s"], linearize_time=times["linearize_s"],
        process_noise=np.asarray(truth.process_noise, float),
        measurement_noise=np.asarray(truth.measurement_noise, float),
        target=np.asarray(sc.target, float).copy(), snapshot_steps=snap_steps,
        snapshot_particles=snap_p, snapshot_weights=snap_w, events=events,
        scenario={**sc.to_dict(), "terrain_source": str(getattr(ter, "source", sc.terrain))},
    )

