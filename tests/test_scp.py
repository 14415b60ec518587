"""SCP: exact optimum of the convex case, KKT of subproblems, solver agreement, descent."""

import json
import warnings

import cvxpy as cp
import numpy as np
import pytest
from scipy.optimize import lsq_linear, minimize

from sqp_tan.errors import ParameterError, SolverFailure, SolverWarning, UnknownNameError
from sqp_tan.planning.options import SCPOptions
from sqp_tan.planning.scp import solve_scp
from sqp_tan.planning.status import SCPStatus, StopReason
from sqp_tan.planning.subproblem import ConvexSubproblem, get_subproblem
from sqp_tan.planning.trust_region import TrustRegionOptions, stopping_reason, update_radius

SOLVERS = ["osqp", "clarabel"]


#: one start (the closed loop's default also tries two seeded detours, three times the
#: work) for the tests about something else than the starts
ONE_START = dict(seeded_starts=False)
#: the CVXPY path with one start, for the tests that patch CVXPY's solve
CVXPY_PATH = dict(solver="osqp", seeded_starts=False)


def _lq_data(ocp):
    """Least-squares form of the beta = 0 cost: |M u + b|^2 (+ constant)."""
    ev = ocp.evaluate(np.zeros(ocp.shape))
    A = ev.terminal_jac
    r0 = ocp.weights @ ev.terminal_residual
    p = 3 * ocp.n
    M = np.vstack([np.sqrt(ocp.alpha) * np.eye(p), np.sqrt(ocp.gamma) * A])
    b = np.concatenate([np.zeros(p), np.sqrt(ocp.gamma) * r0])
    return M, b


@pytest.mark.parametrize("solver", SOLVERS)
def test_beta0_matches_closed_form_unconstrained(make_ocp, solver):
    ocp = make_ocp(beta=0.0, seed=1)
    M, b = _lq_data(ocp)
    u_star = np.linalg.solve(M.T @ M, -M.T @ b)          # KKT of the unconstrained QP
    assert np.max(np.abs(u_star)) < ocp.u_max           # bounds inactive
    res = solve_scp(ocp, np.zeros(ocp.shape), solver=solver, **ONE_START)
    assert res.success
    assert res.nit <= 2
    np.testing.assert_allclose(res.u.ravel(), u_star, rtol=1e-6,
                               atol=1e-6 * np.abs(u_star).max())
    np.testing.assert_allclose(res.cost, ocp.cost(u_star.reshape(ocp.shape)), rtol=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_beta0_matches_bounded_least_squares(make_ocp, solver):
    # a far target saturates the bounds; the optimum is a bounded least-squares problem
    ocp = make_ocp(beta=0.0, seed=2, u_max=0.3)
    ocp.target = ocp.target + np.array([4000.0, 3000.0, 0, 0, 0, 0])
    M, b = _lq_data(ocp)
    ref = lsq_linear(M, -b, bounds=(-ocp.u_max, ocp.u_max), method="bvls", tol=1e-14)
    assert np.any(np.isclose(np.abs(ref.x), ocp.u_max))  # some bound active
    res = solve_scp(ocp, np.zeros(ocp.shape), solver=solver, max_iter=50, **ONE_START)
    assert res.success
    np.testing.assert_allclose(res.u.ravel(), ref.x, rtol=1e-6, atol=1e-6 * ocp.u_max)


def _random_subproblem(seed, p=12, m=20):
    rng = np.random.default_rng(seed)
    vals = dict(P=rng.normal(size=(m, p)), q=rng.normal(size=m), c=rng.normal(size=p),
                lo=-rng.uniform(0.05, 0.5, p), hi=rng.uniform(0.05, 0.5, p))
    return vals


@pytest.mark.parametrize("solver", SOLVERS)
def test_subproblem_kkt(solver):
    vals = _random_subproblem(0)
    sub = ConvexSubproblem(12, 20)
    opts = {"osqp": dict(eps_abs=1e-10, eps_rel=1e-10, max_iter=100000),
            "clarabel": {}}[solver]
    d, status, _, _ = sub.solve(vals, solver, opts)
    assert status == "optimal"
    lam_lo = sub.constraints[0].dual_value
    lam_hi = sub.constraints[1].dual_value
    P, q, c, lo, hi = (vals[k] for k in ("P", "q", "c", "lo", "hi"))
    tol = 1e-6
    # primal feasibility
    assert np.all(d >= lo - tol) and np.all(d <= hi + tol)
    # dual feasibility
    assert np.all(lam_lo >= -tol) and np.all(lam_hi >= -tol)
    # stationarity of L = |Pd+q|^2 + c.d - lam_lo.(d - lo) + lam_hi.(d - hi)
    grad = 2 * P.T @ (P @ d + q) + c
    np.testing.assert_allclose(grad - lam_lo + lam_hi, 0.0, atol=1e-5 * np.abs(grad).max())
    # complementarity
    np.testing.assert_allclose(lam_lo * (d - lo), 0.0, atol=tol)
    np.testing.assert_allclose(lam_hi * (hi - d), 0.0, atol=tol)
    assert np.any(lam_lo + lam_hi > 1e-3)  # the instance has active bounds


def test_osqp_and_clarabel_agree_on_subproblems():
    for seed in range(3):
        vals = _random_subproblem(seed + 10)
        sols = []
        for solver in SOLVERS:
            sub = ConvexSubproblem(12, 20)
            d, status, _, _ = sub.solve(vals, solver, {"osqp": dict(eps_abs=1e-10,
                                                                    eps_rel=1e-10,
                                                                    max_iter=100000),
                                                       "clarabel": {}}[solver])
            assert status == "optimal"
            sols.append(d)
        np.testing.assert_allclose(sols[0], sols[1], atol=1e-6)


def test_subproblem_is_dpp_and_compiled_once(make_ocp):
    ocp = make_ocp(beta=1e-3, seed=3)
    res = solve_scp(ocp, None, fisher_model="gauss-newton", max_iter=8, **CVXPY_PATH)
    assert res.nit >= 2
    sub = get_subproblem(3 * ocp.n, 3 * ocp.n + 6 + ocp.n, 0, "osqp")
    assert sub.problem.is_dcp(dpp=True)
    prog = sub.problem._cache.param_prog
    assert prog is not None
    res2 = solve_scp(ocp, res.u * 0.5, fisher_model="gauss-newton", max_iter=5, **CVXPY_PATH)
    assert res2.nit >= 1
    # the parametrised program (the compiled problem) is reused, not rebuilt
    assert sub.problem._cache.param_prog is prog


@pytest.mark.parametrize("solver", SOLVERS)
def test_models_reach_same_cost(make_ocp, solver):
    ocp = make_ocp(beta=1e-3, seed=4)
    costs = {}
    for model in ["linear", "gauss-newton", "hessian", "exact", "exact-abs", "bfgs"] + (["inv-pos"]
                                                          if solver == "clarabel" else []):
        res = solve_scp(ocp, None, solver=solver, fisher_model=model, max_iter=200,
                        **ONE_START)
        assert res.success, (model, res.message)
        costs[model] = res.cost
    ref = min(costs.values())
    for c in costs.values():
        assert (c - ref) / abs(ref) < 1e-3, costs


@pytest.mark.parametrize("model", ["linear", "gauss-newton", "hessian", "exact", "exact-abs",
                                   "bfgs"])
def test_descent_and_stationarity(make_ocp, model):
    ocp = make_ocp(beta=2e-3, seed=5)
    res = solve_scp(ocp, None, fisher_model=model, max_iter=200, **ONE_START)
    assert res.success, res.message
    for h in res.history:
        if h.accepted:
            assert h.trial_cost < h.cost
    costs = [h.cost for h in res.history]
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False))
    # projected finite-difference gradient ~ 0
    u = res.u.ravel()
    g = np.zeros_like(u)
    eps = 1e-6
    for j in range(u.size):
        e = np.zeros_like(u)
        e[j] = eps
        g[j] = (ocp.cost((u + e).reshape(ocp.shape)) - ocp.cost((u - e).reshape(ocp.shape))) \
            / (2 * eps)
    at_hi = u >= ocp.u_max - 1e-7
    at_lo = u <= -ocp.u_max + 1e-7
    pg = g.copy()
    pg[at_hi & (g < 0)] = 0.0
    pg[at_lo & (g > 0)] = 0.0
    g0 = np.linalg.norm(ocp.gradient(ocp.straight_guidance()))
    assert np.linalg.norm(pg) < 1e-3 * g0
    # the analytic gradient agrees with the finite differences
    np.testing.assert_allclose(ocp.gradient(res.u).ravel(), g, atol=1e-4 * g0)


def test_cost_matches_scipy_multistart(make_ocp):
    ocp = make_ocp(beta=2e-3, seed=6, T=5, ns=8)
    res = solve_scp(ocp, None, fisher_model="hessian", seeded_starts=True, max_iter=200)
    assert res.success
    rng = np.random.default_rng(0)
    bounds = [(-ocp.u_max, ocp.u_max)] * (3 * ocp.n)
    best = np.inf
    starts = [ocp.straight_guidance().ravel(), np.zeros(3 * ocp.n)]
    starts += [rng.uniform(-0.3, 0.3, 3 * ocp.n) for _ in range(3)]
    for x0 in starts:
        sol = minimize(lambda x: ocp.cost(x.reshape(ocp.shape)), x0,
                       jac=lambda x: ocp.gradient(x.reshape(ocp.shape)).ravel(),
                       method="SLSQP", bounds=bounds, options=dict(ftol=1e-12, maxiter=500))
        best = min(best, sol.fun)
    assert res.cost <= best * (1 + 1e-3)


def test_nonlinear_dynamics_converges_and_model_error_shrinks(make_ocp):
    ocp = make_ocp(beta=1e-3, seed=7, dynamics="drag", drag=3e-4)
    assert not ocp.linear
    res = solve_scp(ocp, None, fisher_model="gauss-newton", max_iter=200, **ONE_START)
    assert res.success, res.message
    # first-order model of the terminal + control cost about u_bar (beta = 0 part)
    ubar = ocp.straight_guidance()
    ev = ocp.evaluate(ubar)
    rng = np.random.default_rng(0)
    direction = rng.normal(size=ubar.shape)
    direction /= np.abs(direction).max()
    errs = []
    for r in [0.2, 0.1, 0.05, 0.025]:
        du = r * direction
        pred = ev.cost + ev.grad @ du.ravel()
        errs.append(abs(ocp.cost(ubar + du) - pred))
    ratios = np.array(errs[1:]) / np.array(errs[:-1])
    assert np.all(ratios < 0.35)  # O(r^2): halving r quarters the error


# ---------------------------------------------------------------- pure logic, every branch
TR = TrustRegionOptions()


@pytest.mark.parametrize("rho, hit, step, expected", [
    (-1.0, False, 0.5, 0.25),        # rejected: shrink below the failed step
    (0.1, True, 1.0, 0.5),           # poor: shrink the radius
    (np.nan, False, None, 0.5),      # non-finite ratio: shrink
    (0.5, True, 1.0, 1.0),           # fair: keep
    (0.9, False, 0.3, 1.0),          # good but interior: keep
    (0.9, True, 1.0, 2.0),           # good on the boundary: grow
])
def test_update_radius_branches(rho, hit, step, expected):
    assert update_radius(rho, 1.0, hit, TR, radius_max=10.0, step=step) == pytest.approx(
        expected)


def test_update_radius_caps_at_max():
    assert update_radius(0.95, 8.0, True, TR, radius_max=10.0) == 10.0


@pytest.mark.parametrize("kw, expected", [
    (dict(predicted=1e-12), StopReason.PREDICTED_DECREASE),
    (dict(step=1e-12), StopReason.STEP),
    (dict(it=30), StopReason.ITERATION_LIMIT),
    (dict(radius=1e-9), StopReason.RADIUS_COLLAPSED),
    (dict(), None),
])
def test_stopping_reason_branches(kw, expected):
    args = dict(predicted=1.0, cost=10.0, step=0.1, it=3, radius=0.5)
    args.update(kw)
    got = stopping_reason(**args, tol_pred=1e-9, tol_step=1e-7, max_iter=30, radius_min=1e-7)
    assert got is expected


def test_statuses_are_constants_whose_text_is_the_message():
    assert {r.status for r in StopReason} == set(SCPStatus)
    for reason in StopReason:
        assert isinstance(reason, str) and str(reason) == reason.value == f"{reason}"
        assert {reason.value: 1}[reason] == 1            # hashes as its text
    assert StopReason.STEP.status is SCPStatus.CONVERGED
    assert StopReason.NON_FINITE.status is SCPStatus.SOLVER_FAILED
    assert json.dumps([SCPStatus.CONVERGED]) == '["converged"]'


def test_scp_result_fields_are_constants(make_ocp):
    res = solve_scp(make_ocp(beta=1e-3, seed=4))
    assert isinstance(res.status, SCPStatus) and isinstance(res.message, StopReason)
    assert res.message.status is res.status and res.fun == res.cost


# ---------------------------------------------------------------- options and failures
@pytest.mark.parametrize("kw, exc, match", [
    (dict(bogus=1), TypeError, "bogus"),
    (dict(solver="nosuch"), UnknownNameError, "installed"),
    (dict(fisher_model="newton"), UnknownNameError, "gauss-newton"),
    (dict(fisher_model="inv-pos", solver="osqp"), ParameterError, "clarabel"),
    (dict(max_iter=0), ParameterError, "max_iter"),
    (dict(trust_region=dict(rho1=0.9, rho2=0.5)), ParameterError, "rho0"),
    (dict(trust_region=dict(shrink=1.5)), ParameterError, "shrink"),
])
def test_bad_options(kw, exc, match):
    with pytest.raises(exc, match=match):
        SCPOptions(**kw)


def test_solve_scp_options_or_keywords_not_both(make_ocp):
    from sqp_tan.planning.options import SCPOptions

    ocp = make_ocp()
    with pytest.raises(TypeError, match="not both; got options= and max_iter"):
        solve_scp(ocp, options=SCPOptions(), max_iter=3)
    with pytest.raises(TypeError, match="options must be an SCPOptions; got dict"):
        solve_scp(ocp, options={"max_iter": 3})
    res = solve_scp(ocp, options=SCPOptions(max_iter=1))
    assert res.nit <= 1


def test_solve_scp_rejects_unknown_keyword(make_ocp):
    with pytest.raises(TypeError):
        solve_scp(make_ocp(), None, max_iters=3)


def test_solver_failure_gives_failed_status_and_finite_controls(make_ocp, monkeypatch):
    ocp = make_ocp(beta=1e-3, seed=8)
    monkeypatch.setattr(ConvexSubproblem, "solve",
                        lambda self, v, s, o: (None, "solver_error", 0.0, 0.0))
    u0 = ocp.straight_guidance()
    res = solve_scp(ocp, u0, **CVXPY_PATH)
    assert res.status is SCPStatus.SOLVER_FAILED and not res.success
    np.testing.assert_array_equal(res.u, u0)
    with pytest.raises(SolverFailure):
        solve_scp(ocp, u0, raise_on_failure=True, **CVXPY_PATH)


def test_inaccurate_solution_warns(make_ocp, monkeypatch):
    ocp = make_ocp(beta=1e-3, seed=9)
    orig = ConvexSubproblem.solve

    def inaccurate(self, v, s, o):
        d, _, a, b = orig(self, v, s, o)
        return d, "optimal_inaccurate", a, b

    monkeypatch.setattr(ConvexSubproblem, "solve", inaccurate)
    with pytest.warns(SolverWarning, match="inaccurate"):
        res = solve_scp(ocp, None, max_iter=3, **CVXPY_PATH)
    assert np.all(np.isfinite(res.u))


def test_nan_solution_is_never_applied(make_ocp, monkeypatch):
    ocp = make_ocp(beta=1e-3, seed=10)
    monkeypatch.setattr(ConvexSubproblem, "solve",
                        lambda self, v, s, o: (None, "optimal", 0.0, 0.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = solve_scp(ocp, None, **CVXPY_PATH)
    assert np.all(np.isfinite(res.u)) and res.status is SCPStatus.SOLVER_FAILED


def test_cvxpy_solver_error_is_caught(make_ocp, monkeypatch):
    ocp = make_ocp(beta=1e-3, seed=11)

    def boom(self, *a, **k):
        raise cp.error.SolverError("injected")

    monkeypatch.setattr(cp.Problem, "solve", boom)
    res = solve_scp(ocp, None, **CVXPY_PATH)
    assert res.status is SCPStatus.SOLVER_FAILED


def test_nonfinite_model_values_count_as_consecutive_failures(make_ocp, monkeypatch):
    from sqp_tan.planning.fisher_models import ConvexModel

    ocp = make_ocp(beta=1e-3, seed=12)
    monkeypatch.setattr(ConvexModel, "value",
                        lambda self, d: 0.0 if not np.any(d) else np.nan)
    res = solve_scp(ocp, None, max_iter=30, max_solver_retries=3, **CVXPY_PATH)
    assert res.status is SCPStatus.SOLVER_FAILED
    assert res.nit == 3
    assert all(h.solver_status == "nonfinite_model" for h in res.history)
    np.testing.assert_array_equal(res.u, ocp.clip(ocp.straight_guidance()))


def _paper_first_step(beta, seed, N=2000):
    """P_CF^0 at paper size (Ns = 100, T = 20): prior particles weighted by Z_0."""
    from sqp_tan import Altimeter, ParticleOCP, Scenario

    sc = Scenario.paper().replace(beta=beta, N=N)
    rng = np.random.default_rng(seed)
    L = np.linalg.cholesky(sc.P0)
    parts = sc.m0 + rng.standard_normal((N, 6)) @ L.T
    meas = Altimeter(sc.terrain_model(), sc.R)
    logw = meas.loglik(meas.sample(sc.m0 + L @ rng.standard_normal(6), rng), parts)
    w = np.exp(logw - logw.max())
    idx = np.argsort(w)[::-1][: sc.Ns]
    noise = sc.dynamics_model().sample_noise(rng, (sc.T, sc.Ns))
    return ParticleOCP(sc, parts[idx], w[idx] / w[idx].sum(), noise, sc.P0)


# measured: exact (auto before issue 23) 11 and 14 iterations, hessian 17 and 29, the
# same cost (to 1e-12)
@pytest.mark.parametrize("beta, seed, max_nit", [(1e-3, 0, 14), (1e-2, 2, 18)])
def test_auto_model_first_solve_iterations_cost_and_stationarity(beta, seed, max_nit):
    """``auto`` (exact-abs here) on a paper-size first solve: no more iterations than the
    bound, the cost of hessian run to convergence, and a stationary answer."""
    from sqp_tan.planning.trust_region import projected_gradient

    ocp = _paper_first_step(beta, seed)
    res = solve_scp(ocp, solver="osqp-raw", fisher_model="auto")
    ref = solve_scp(ocp, solver="osqp-raw", fisher_model="hessian", max_iter=80)
    assert res.fisher_model == "exact-abs" and res.success
    assert res.nit <= max_nit
    assert res.cost <= ref.cost * (1 + 1e-6)
    ev = ocp.evaluate(res.u)
    pg = np.abs(projected_gradient(res.u, ev.grad, ocp.u_max)).max()
    assert pg <= 1e-6 * ev.cost / ocp.u_max               # first-order stationary


def test_callback_sees_every_iteration_and_can_stop(make_ocp):
    from sqp_tan.planning.scp import SCPIntermediate

    ocp = make_ocp(beta=1e-3, seed=4)
    seen = []
    res = solve_scp(ocp, None, seeded_starts=False, callback=seen.append)
    assert len(seen) == res.nit and all(isinstance(s, SCPIntermediate) for s in seen)
    assert [s.nit for s in seen] == list(range(1, res.nit + 1))
    assert all(s.start == "given" for s in seen)
    assert seen[-1].fun == pytest.approx(res.cost)
    costs = [s.fun for s in seen]
    assert all(b <= a for a, b in zip(costs, costs[1:], strict=False))   # monotone
    again = solve_scp(ocp, None, seeded_starts=False)
    np.testing.assert_array_equal(again.u, res.u)            # a callback changes nothing

    def stop_after_one(inter):
        if inter.nit == 1:
            raise StopIteration

    assert res.nit > 1
    stopped = solve_scp(ocp, None, seeded_starts=False, callback=stop_after_one)
    assert stopped.status is SCPStatus.STOPPED and stopped.message is StopReason.CALLBACK
    assert stopped.nit == 1 and not stopped.success


def test_options_are_typed_keywords():
    import inspect

    params = inspect.signature(solve_scp).parameters
    import dataclasses

    for f in dataclasses.fields(SCPOptions):
        assert params[f.name].kind is inspect.Parameter.KEYWORD_ONLY, f.name
    assert "options" in params and "callback" in params
