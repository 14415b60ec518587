"""Trust-region sequential convex programming (SCP) for ``P_CF^l``.

Around a nominal control sequence ``u_bar`` the true cost
(:class:`~sqp_tan.planning.problem.ParticleOCP`) is replaced by a convex model:

* the control cost ``alpha |u|^2`` exactly;
* the particle-weighted terminal cost as a sum of squares of the linearised
  terminal states (exact for linear dynamics);
* the Fisher term ``beta sum_k psi(s_k)`` with ``s_k ~ s_bar_k + g_k^T du``
  (``s = tr(diag(w) J)`` for the paper's cost), modelled by name
  (:data:`~sqp_tan.planning.fisher_models.FISHER_MODELS`, :mod:`sqp_tan.planning.fisher_models`):

  - ``linear``: ``psi + psi' g^T du`` (a QP);
  - ``gauss-newton``: ``+ psi''/2 (g^T du)^2``, a convex rank-one term per step
    (the exact second-order expansion of ``psi`` composed with the linearised
    ``s``; still a QP);
  - ``hessian``: a second-order model of the whole cost with the true gradient
    and the Hessian ``H_exact + B`` projected onto the PSD cone, where ``H_exact``
    is the exact curvature of the control and terminal terms and ``B`` a
    symmetric-rank-one (SR1) estimate of the Hessian of the Fisher term,
    initialised with the Gauss-Newton matrix, updated at every trial point and
    carried across iterations. ``B`` may be indefinite: the negative curvature the
    Fisher term has on the way towards rough terrain is kept wherever the control
    and terminal costs leave room for it, which is what stops the trust region
    from crawling with ratios ``rho > 1``;
  - ``exact``: the same with ``B`` the exact Hessian of the Fisher term
    (:func:`~sqp_tan.estimation.fisher.fisher_hessian`, forward-over-reverse; linear dynamics,
    the ``trace`` cost and a terrain with third derivatives: the built-in maps and
    :class:`~sqp_tan.world.dem.GridTerrain`), recomputed at every
    accepted point;
  - ``auto``: ``exact`` where the problem has the exact Fisher Hessian, else
    ``hessian`` (:attr:`SCPResult.fisher_model` says which ran);
  - ``bfgs``: ``+ du^T B du / 2`` with ``B`` a damped-BFGS estimate of the Fisher
    Hessian (Powell damping keeps it positive definite, so it cannot represent
    negative curvature);
  - ``inv-pos``: ``beta * inv_pos(s_bar + g^T du)`` for ``psi = 1/s`` (an SOCP).

The subproblem is built **once** per shape with ``cvxpy.Parameter`` s (DPP) and
re-solved with new values; it adds the control bounds and the trust region
``|du|_inf <= Delta``. Variables are scaled by ``u_max`` and costs by the current
true cost so the solver sees numbers near one. Steps are accepted by the ratio
test ``rho = actual / predicted decrease`` and the radius is updated by
:func:`~sqp_tan.planning.trust_region.update_radius` (SCvx-style thresholds
``rho0 < rho1 < rho2``; Mao, Szmuk &
Açıkmeşe 2016, Algorithm 1).

>>> import numpy as np
>>> from sqp_tan import Scenario, ParticleOCP
>>> sc = Scenario.default(Ns=10, T=6, beta=0.0)
>>> rng = np.random.default_rng(1)
>>> parts = sc.m0 + rng.normal(size=(10, 6)) * np.sqrt(np.diag(sc.P0))
>>> ocp = ParticleOCP(sc, parts, np.full(10, 0.1), np.zeros((6, 10, 6)), sc.P0)
>>> res = solve_scp(ocp, np.zeros((6, 3)))
>>> res.success, res.nit <= 3
(True, True)
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .._typing import FloatArray
from .._validation import as_array, compact_repr
from ..errors import ParameterError, SolverFailure, SolverWarning
from .fisher_models import resolve_fisher_model
from .options import SCPOptions
from .polish import polish_answer
from .solvers import solver_defaults
from .status import SOLVER_INACCURATE, SCPStatus, StopReason, solution_usable
from .subproblem import get_subproblem, reset_solver_state
from .trust_region import (
    TrustRegionOptions,
    projected_gradient,
    stopping_reason,
    update_radius,
)

if TYPE_CHECKING:
    from .fisher_models import ConvexModel, FisherModel
    from .problem import OCPEvaluation, ParticleOCP

__all__ = [
    "IterationRecord",
    "SCPIntermediate",
    "SCPResult",
    "solve_scp",
]



@dataclass(frozen=True)
class IterationRecord:
    """One SCP iteration: the model step and the ratio test.

    ``radius`` is the radius after the step, in the units of the trust region's
    metric (m/s^2 for ``"control"``, m for ``"position"``); ``step`` is the inf-norm
    of the control step (m/s^2) and ``hit_boundary`` says whether the step reached
    the radius. Times in seconds: ``linearize_s`` (true cost, Fisher information
    and its Jacobian), ``cvxpy_s`` (CVXPY's own work around the solver), ``solver_s``
    (the solver as reported by it).
    """

    it: int
    cost: float
    trial_cost: float
    predicted: float
    actual: float
    rho: float
    radius: float
    step: float
    accepted: bool
    hit_boundary: bool
    solver_status: str
    linearize_s: float
    cvxpy_s: float
    solver_s: float


@dataclass(frozen=True)
class SCPResult:
    """Result of :func:`solve_scp`.

    Attributes
    ----------
    u : array (n, 3)
        Best control sequence found (always finite and within the bounds).
    cost : float
        Its true cost.
    success : bool
        True when a convergence test was met.
    status : SCPStatus
        ``"converged"``, ``"iteration_limit"``, ``"radius_collapsed"``,
        ``"solver_failed"`` or ``"stopped"`` (by the ``callback``); a ``str`` enum that
        compares equal to these strings.
    message : StopReason
        The stopping reason; its text is the message (``"converged: step"``, ...).
    nit : int
        Iterations (subproblem solves) of the winning start.
    history : tuple of IterationRecord
        Iterations of the winning start.
    start : str
        Which start won (``"given"``, ``"detour+"``, ``"detour-"``, ``"extra<i>"``).
    start_costs : dict
        Final cost reached from each start.
    timings : dict
        ``total_s``, ``linearize_s``, ``cvxpy_s``, ``solver_s`` over all starts.
    initial_cost : float
        True cost of the given start.
    solver_statuses : dict
        Count of every subproblem status over all starts (``"optimal"``,
        ``"optimal_inaccurate"``, ``"solver_error"``, ...).
    fisher_model : str
        The Fisher model that ran (``"auto"`` resolved to ``"exact-abs"`` or
        ``"hessian"``; ``"linear"`` when ``beta = 0``).
    polish : dict or None
        With ``polish="ipopt"``: ``kept`` (``"ipopt"`` or ``"scp"``, the answer with
        the lower true cost, which is ``u``), ``scp_cost``, ``ipopt_cost``,
        ``ipopt_success``, ``ipopt_status``, ``ipopt_nit`` and ``time_s`` (the IPOPT
        build and solve, also in ``timings["polish_s"]``). ``status``, ``success``,
        ``nit`` and ``history`` describe the SCP. ``None`` without a polish.
    """

    u: np.ndarray
    cost: float
    success: bool
    status: str
    message: str
    nit: int
    history: tuple
    start: str
    start_costs: dict
    timings: dict
    initial_cost: float
    solver_statuses: dict = field(default_factory=dict)
    fisher_model: str = ""
    polish: dict | None = None

    @property
    def x(self) -> np.ndarray:
        """Alias of ``u`` (scipy's ``OptimizeResult.x``)."""
        return self.u

    @property
    def fun(self) -> float:
        """Alias of ``cost`` (scipy's ``OptimizeResult.fun``)."""
        return self.cost

    def __repr__(self) -> str:
        return compact_repr(
            self, ["status", "message", "cost", "nit", "start", "fisher_model", "u"])


def _failed_step(history: list[IterationRecord], failures: int, radius: float, it: int,
                 cost: float, status: str, step: float, hit: bool, cvxpy_s: float,
                 solver_s: float, tr: TrustRegionOptions,
                 opts: SCPOptions) -> tuple[int, float, StopReason | None]:
    """Record a step that produced no usable model solution: shrink the radius, count
    the consecutive failure, and say whether to stop. Returns (failures, radius, reason)."""
    failures += 1
    radius *= tr.shrink
    history.append(IterationRecord(it, cost, np.nan, np.nan, np.nan, np.nan, radius, step,
                                   False, hit, status, 0.0, cvxpy_s, solver_s))
    reason = None
    if failures >= opts.max_solver_retries:
        reason = StopReason.SOLVER_FAILURE
    elif it >= opts.max_iter:
        reason = StopReason.ITERATION_LIMIT
    return failures, radius, reason


def _solve_model(m: ConvexModel, u: FloatArray, radius: float, Gpos: FloatArray | None,
                 sig: float, p: int, opts: SCPOptions, solver_opts: dict[str, Any]
                 ) -> tuple[Any, str, float, float, FloatArray, FloatArray]:
    """The convex subproblem of model ``m`` at the nominal ``u`` within ``radius``;
    returns ``(d, status, cvxpy_s, solver_s, lo, hi)`` (``d`` in scaled units)."""
    position = Gpos is not None
    sub = get_subproblem(p, m.P.shape[0], 0 if m.a is None else m.a.size, opts.solver,
                         Gpos.shape[0] if position else 0)  # type: ignore[union-attr]
    ubar = u.ravel()
    box = np.inf if position else radius
    lo = np.minimum(np.maximum(-sig - ubar, -box) / sig, 0.0)
    hi = np.maximum(np.minimum(sig - ubar, box) / sig, 0.0)
    vals = dict(P=m.P, q=m.q, c=m.c, lo=lo, hi=hi)
    if m.a is not None:
        vals.update(a=m.a, G=m.G)
    if position:
        vals.update(Gpos=Gpos, rpos=np.full(Gpos.shape[0], radius))  # type: ignore[union-attr,arg-type]
    d, status, cv_s, so_s = sub.solve(vals, opts.solver, solver_opts)
    return d, status, cv_s, so_s, lo, hi


@dataclass(frozen=True)
class SCPIntermediate:
    """What :func:`solve_scp` hands its ``callback`` after every iteration.

    Attributes
    ----------
    start : str
        The start being iterated (``"given"``, ``"detour+"``, ...).
    nit : int
        Iterations of this start so far.
    u : ndarray (n, 3)
        The current nominal (a copy).
    fun : float
        Its true cost.
    radius : float
        The trust-region radius after the iteration.
    record : IterationRecord
        The iteration's record.
    """

    start: str
    nit: int
    u: np.ndarray
    fun: float
    radius: float
    record: IterationRecord

    def __repr__(self) -> str:
        return (f"SCPIntermediate(start={self.start!r}, nit={self.nit}, fun={self.fun:.6g}, "
                f"radius={self.radius:.3g})")


class _Notifier:
    """Hands each new iteration record of one start to the user's ``callback``."""

    def __init__(self, callback: Callable[[SCPIntermediate], None] | None, start: str,
                 history: list[IterationRecord]) -> None:
        self.callback, self.start, self.history, self.seen = callback, start, history, 0

    def __call__(self, it: int, u: FloatArray, ev: OCPEvaluation, radius: float) -> bool:
        """Report the last iteration, if new; True when the callback asks to stop."""
        if self.callback is None or len(self.history) == self.seen:
            return False
        self.seen = len(self.history)
        try:
            self.callback(SCPIntermediate(self.start, it, u.copy(), float(ev.cost),
                                          float(radius), self.history[-1]))
        except StopIteration:
            return True
        return False


def _setup(ocp: ParticleOCP, opts: SCPOptions) -> tuple[Any, ...]:
    """The trust region, its units and radii, the solver's options and the Fisher model."""
    tr = opts.trust_region
    sig = ocp.u_max
    sigma_h = float(np.sqrt(0.5 * (ocp.P_l[0, 0] + ocp.P_l[1, 1])))
    unit = tr.unit(sig, sigma_h)
    solver_opts = solver_defaults(opts.solver)
    solver_opts.update(opts.solver_options)
    model = resolve_fisher_model(opts.fisher_model if ocp.beta > 0 else "linear", ocp)
    return (tr, sig, tr.metric == "position", unit, tr.radius_max * unit,
            tr.initial_radius(sig, sigma_h), solver_opts, model)


def _trial(ocp: ParticleOCP, model: FisherModel, state: Any, u: FloatArray,
           ev: OCPEvaluation, du: FloatArray, pred: float, rho0: float
           ) -> tuple[FloatArray, OCPEvaluation, float, bool, Any, float]:
    """Evaluate the trial point ``u + du`` and its ratio test; returns
    ``(u_new, ev_new, rho, accepted, state, linearize_s)``."""
    u_new = ocp.clip(u + du.reshape(u.shape))
    t1 = time.perf_counter()
    # most trial steps are accepted: evaluate the derivatives with the cost at once
    ev_new = ocp.evaluate(u_new, derivatives=True)
    f_new = ev_new.cost
    rho = (ev.cost - f_new) / pred if np.isfinite(f_new) else -np.inf
    accepted = bool(np.isfinite(f_new) and rho > rho0)
    if np.isfinite(f_new):
        state = model.after_trial(state, ocp, (u, ev), (u_new, ev_new), accepted)
    return u_new, ev_new, rho, accepted, state, time.perf_counter() - t1


#: a callback of :func:`solve_scp`, and what one start's SCP returns (:func:`_run`)
_CB = Callable[[SCPIntermediate], None] | None
_RunOut = tuple[FloatArray, float, StopReason, tuple[IterationRecord, ...], dict[str, float]]


def _run(ocp: ParticleOCP, u0: FloatArray, opts: SCPOptions, callback: _CB, start: str) -> _RunOut:
    """One SCP from one start. Returns (u, cost, reason, history, times)."""
    tr, sig, position, unit, radius_max, radius, solver_opts, model = _setup(ocp, opts)
    u = ocp.clip(u0)
    t0 = time.perf_counter()
    ev = ocp.evaluate(u, derivatives=True)
    state = model.start(ocp, u, ev)
    times = dict(linearize_s=time.perf_counter() - t0, cvxpy_s=0.0, solver_s=0.0)
    history: list[IterationRecord] = []
    failures = 0
    p = 3 * ocp.n
    it = 0

    def gtol(ev: OCPEvaluation) -> float:
        return opts.tol_grad * max(1.0, abs(ev.cost)) / sig

    def pgrad(u: FloatArray, ev: OCPEvaluation) -> float:
        return float(np.max(np.abs(projected_gradient(u, ev.grad, sig))))  # type: ignore[arg-type]

    def position_rows(u: FloatArray) -> FloatArray | None:
        # metres of planned position per unit of the scaled step d (at the nominal u)
        return ocp.position_jacobian(u) * sig if position else None

    Gpos = position_rows(u)
    reason = StopReason.STATIONARY if pgrad(u, ev) <= gtol(ev) else None
    built = None   # (ev, state, model): kept while neither changes (a rejected step)
    notify = _Notifier(callback, start, history)
    while reason is None:
        if notify(it, u, ev, radius):
            reason = StopReason.CALLBACK
            break
        it += 1
        if built is None or built[0] is not ev or built[1] is not state:
            built = (ev, state, model.build(ocp, ev, state))
        m = built[2]
        d, status, cv_s, so_s, lo, hi = _solve_model(m, u, radius, Gpos, sig, p, opts,
                                                     solver_opts)
        times["cvxpy_s"] += cv_s
        times["solver_s"] += so_s
        ok = (d is not None and bool(np.all(np.isfinite(d)))
              and solution_usable(status))
        if ok and status in SOLVER_INACCURATE:
            warnings.warn(f"{opts.solver} returned {status} at SCP iteration {it}; "
                          "step accepted only if the ratio test passes", SolverWarning,
                          stacklevel=3)
        if not ok:
            failures, radius, reason = _failed_step(history, failures, radius, it, ev.cost,
                                                    status, 0.0, False, cv_s, so_s, tr, opts)
            continue
        d = np.clip(d, lo, hi)
        pred = m.c0 * (m.value(np.zeros(p)) - m.value(d))
        du = sig * d
        step = float(np.max(np.abs(du))) if du.size else 0.0
        # the step in the trust region's metric: controls (m/s^2) or positions (m)
        tr_step = float(np.max(np.abs(Gpos @ d))) if position else step
        hit = tr_step >= radius * (1 - 1e-6)
        if not np.isfinite(pred):
            # a model value that is not finite (e.g. inv_pos outside its domain): a
            # failed step, not convergence
            failures, radius, reason = _failed_step(history, failures, radius, it, ev.cost,
                                                    "nonfinite_model", step, hit, cv_s, so_s,
                                                    tr, opts)
            continue
        failures = 0
        if pred <= opts.tol_pred * max(1.0, abs(ev.cost)):
            history.append(IterationRecord(it, ev.cost, ev.cost, max(pred, 0.0), 0.0, np.nan,
                                           radius, step, False, hit, status, 0.0, cv_s, so_s))
            reason = StopReason.PREDICTED_DECREASE
            break
        u_new, ev_new, rho, accepted, state, lin_s = _trial(ocp, model, state, u, ev, du, pred,
                                                            tr.rho0)
        f_new, actual = ev_new.cost, ev.cost - ev_new.cost
        new_radius = update_radius(rho, radius, hit, tr, radius_max, tr_step)
        cost_before = ev.cost
        if accepted:
            u, ev = u_new, ev_new
            Gpos = position_rows(u)
        times["linearize_s"] += lin_s
        history.append(IterationRecord(it, cost_before, float(f_new), float(pred),
                                       float(actual), float(rho), new_radius, step, accepted,
                                       hit, status, lin_s, cv_s, so_s))
        radius = new_radius
        reason = stopping_reason(
            pred if accepted else np.inf, ev.cost, step if accepted else np.inf, it, radius,
            tol_pred=opts.tol_pred, tol_step=opts.tol_step * sig, max_iter=opts.max_iter,
            radius_min=tr.radius_min * unit, pgrad=pgrad(u, ev) if accepted else np.inf,
            tol_grad=gtol(ev))
    notify(it, u, ev, radius)  # the last iteration (a finished start cannot be stopped)
    return u, ev.cost, reason, tuple(history), times




#: the defaults the keyword options of :func:`solve_scp` show (those of SCPOptions)
_D = SCPOptions()


def _options(options: SCPOptions | None, fields: dict) -> SCPOptions:
    """``options=SCPOptions(...)`` or the keyword fields, never both.

    A keyword left at its default (the very default object) counts as not given."""
    given = {k: v for k, v in fields.items() if v is not getattr(_D, k)}
    if given.get("solver_options", 0) is None:
        del given["solver_options"]             # None: the solver's own defaults
    if options is None:
        return SCPOptions(**given)
    if given:
        raise TypeError("pass either options= or keyword options, not both; got options= "
                        f"and {', '.join(sorted(given))}")
    if not isinstance(options, SCPOptions):
        raise TypeError(f"options must be an SCPOptions; got {type(options).__name__}")
    return options


def solve_scp(ocp: ParticleOCP, u0: ArrayLike | None = None, *,
              options: SCPOptions | None = None,
              callback: Callable[[SCPIntermediate], None] | None = None,
              solver: str = _D.solver, fisher_model: str = _D.fisher_model,
              max_iter: int = _D.max_iter, tol_grad: float = _D.tol_grad,
              tol_pred: float = _D.tol_pred, tol_step: float = _D.tol_step,
              seeded_starts: bool = _D.seeded_starts,
              starts: Sequence[ArrayLike] = _D.starts,
              trust_region: TrustRegionOptions = _D.trust_region,
              solver_options: dict[str, Any] | None = None,
              max_solver_retries: int = _D.max_solver_retries,
              raise_on_failure: bool = _D.raise_on_failure,
              polish: str | None = _D.polish) -> SCPResult:
    """Solve ``P_CF^l`` by trust-region SCP.

    Parameters
    ----------
    ocp : ParticleOCP
        The problem at one receding step.
    u0 : array (n, 3), optional
        Nominal start; default :meth:`ParticleOCP.straight_guidance`.
    options : SCPOptions, optional
        All options at once (then give none of the keywords below).
    callback : callable, optional
        ``callback(intermediate)`` after every iteration of every start, with an
        :class:`SCPIntermediate` (as :func:`scipy.optimize.minimize`'s callback);
        raising ``StopIteration`` stops that start (status ``"stopped"``).
    solver, fisher_model, max_iter, tol_grad, tol_pred, tol_step, seeded_starts, starts, \
trust_region, solver_options, max_solver_retries, raise_on_failure, polish
        Fields of :class:`SCPOptions`, with its defaults (``solver_options`` None: the
        solver's own); keywords left at their defaults are ignored with ``options=``.

    Returns
    -------
    SCPResult
        The best result over the starts: the lowest true cost among the starts whose
        solver did not fail (a start that hit the iteration cap but reached a lower
        cost beats a converged one; every accepted step lowered the true cost).
    """
    if not callable(getattr(ocp, "evaluate", None)) or \
            not callable(getattr(ocp, "straight_guidance", None)):
        raise ParameterError(f"ocp must be a ParticleOCP; got {type(ocp).__name__}")
    opts = _options(options, dict(
        solver=solver, fisher_model=fisher_model, max_iter=max_iter, tol_grad=tol_grad,
        tol_pred=tol_pred, tol_step=tol_step, seeded_starts=seeded_starts, starts=starts,
        trust_region=trust_region, solver_options=solver_options,
        max_solver_retries=max_solver_retries, raise_on_failure=raise_on_failure,
        polish=polish))
    t0 = time.perf_counter()
    reset_solver_state()
    if u0 is None:
        u0 = ocp.straight_guidance()
    u0 = ocp.check_u(u0)
    points = {"given": u0}
    if opts.seeded_starts and ocp.beta > 0:
        points["detour+"] = ocp.lateral_detour(+1)
        points["detour-"] = ocp.lateral_detour(-1)
    for i, s in enumerate(opts.starts):
        points[f"extra{i}"] = as_array(f"starts[{i}]", s, ocp.shape)
    initial_cost = ocp.cost(ocp.clip(u0))
    results = {}
    tot = dict(linearize_s=0.0, cvxpy_s=0.0, solver_s=0.0)
    for name, s in points.items():
        u, f, reason, hist, times = _run(ocp, s, opts, callback, name)
        for k in tot:
            tot[k] += times[k]
        results[name] = (u, f, reason, hist)

    def rank(item: tuple[str, tuple[Any, ...]]) -> tuple[bool, float]:
        _, (u, f, reason, _) = item
        return (reason.status is SCPStatus.SOLVER_FAILED, f)

    statuses: dict[str, int] = {}
    for _, _, _, h in results.values():
        for rec in h:
            statuses[rec.solver_status] = statuses.get(rec.solver_status, 0) + 1
    best_name, (u, f, reason, hist) = min(results.items(), key=rank)
    status = reason.status
    tot["total_s"] = time.perf_counter() - t0
    if status is SCPStatus.SOLVER_FAILED and opts.raise_on_failure:
        raise SolverFailure(f"SCP: solver {opts.solver!r} failed repeatedly (subproblem "
                            f"statuses: {statuses}); try solver='clarabel' or a smaller "
                            "trust_region radius0")
    if not np.all(np.isfinite(u)):  # pragma: no cover - defensive, never expected
        reason = StopReason.NON_FINITE
        u, f, status = ocp.clip(u0), initial_cost, reason.status
    record = None
    if opts.polish is not None:
        u, f, record = polish_answer(ocp, u, f, opts.polish)
        tot["polish_s"] = record["time_s"]
        tot["total_s"] = time.perf_counter() - t0
    return SCPResult(u=u, cost=float(f), success=status is SCPStatus.CONVERGED, status=status,
                     message=reason, nit=len(hist), history=hist, start=best_name,
                     start_costs={k: float(v[1]) for k, v in results.items()}, timings=tot,
                     initial_cost=float(initial_cost), solver_statuses=statuses,
                     fisher_model=resolve_fisher_model(
                         opts.fisher_model if ocp.beta > 0 else "linear", ocp).name,
                     polish=record)
