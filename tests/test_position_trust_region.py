"""The position trust region: its Jacobian, its constraint, its subproblem and its optimum."""

import numpy as np
import pytest

from sqp_tan.errors import ParameterError
from sqp_tan.planning._qp_osqp import RawOSQPSubproblem
from sqp_tan.planning.scp import solve_scp
from sqp_tan.planning.subproblem import ConvexSubproblem
from sqp_tan.planning.trust_region import TrustRegionOptions

POSITION = dict(seeded_starts=False, trust_region=TrustRegionOptions(metric="position"))


def _mean_positions(ocp, u):
    from sqp_tan.estimation.fisher import propagate_particles

    X, _ = propagate_particles(ocp.dynamics, ocp.particles, ocp.noise, u, sensitivities=False)
    return np.einsum("i,kia->ka", ocp.weights, X[1:, :, :2]).ravel()


@pytest.mark.parametrize("dynamics", ["double-integrator", "drag"])
def test_position_jacobian_matches_finite_differences(make_ocp, dynamics):
    kw = dict(drag=3e-4) if dynamics == "drag" else {}
    ocp = make_ocp(seed=4, dynamics=dynamics, **kw)
    rng = np.random.default_rng(5)
    u = rng.uniform(-0.5, 0.5, ocp.shape)
    G = ocp.position_jacobian(u)
    assert G.shape == (2 * ocp.n, 3 * ocp.n)
    h = 1e-4
    fd = np.empty_like(G)
    for j in range(G.shape[1]):
        e = np.zeros(G.shape[1])
        e[j] = h
        fd[:, j] = (_mean_positions(ocp, u + e.reshape(u.shape))
                    - _mean_positions(ocp, u - e.reshape(u.shape))) / (2 * h)
    np.testing.assert_allclose(G, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())
    # positions at step k do not depend on the controls from step k on
    for k in range(ocp.n):
        np.testing.assert_array_equal(G[2 * k:2 * k + 2, 3 * (k + 1):], 0.0)


def test_unknown_metric_is_refused():
    with pytest.raises(ParameterError, match="'control', 'position'"):
        TrustRegionOptions(metric="state")


def test_initial_radius_defaults():
    assert TrustRegionOptions().initial_radius(3.0, 300.0) == 1.5
    assert TrustRegionOptions(metric="position").initial_radius(3.0, 300.0) == 300.0
    assert TrustRegionOptions(metric="position", radius0=5e3).initial_radius(3.0, 300.0) == 600.0


def test_steps_respect_the_position_radius(make_ocp):
    ocp = make_ocp(beta=2e-3, seed=21)
    u0 = ocp.straight_guidance()
    G = ocp.position_jacobian(u0)
    sigma_h = np.sqrt(0.5 * (ocp.P_l[0, 0] + ocp.P_l[1, 1]))
    # one iteration: the first radius is sigma_h, and the step is on it or inside
    one = solve_scp(ocp, u0, max_iter=1, **POSITION)
    assert one.history[0].accepted
    moved = np.abs(G @ (one.u - u0).ravel()).max()
    assert 0 < moved <= sigma_h * (1 + 1e-6)
    assert one.history[0].hit_boundary == (moved >= sigma_h * (1 - 1e-6))
    # radius capped at 1 m: three iterations move the planned positions by <= 3 m,
    # while the controls' own bounds would allow far more
    tiny = TrustRegionOptions(metric="position", radius0=1.0, radius_max=1.0 / sigma_h)
    small = solve_scp(ocp, u0, max_iter=3, seeded_starts=False, trust_region=tiny)
    assert 0 < np.abs(G @ (small.u - u0).ravel()).max() <= 3.0 * (1 + 1e-6)


def test_beta0_reaches_the_closed_form_optimum(make_ocp):
    ocp = make_ocp(beta=0.0, seed=1)
    ev = ocp.evaluate(np.zeros(ocp.shape))
    A, r0 = ev.terminal_jac, ocp.weights @ ev.terminal_residual
    p = 3 * ocp.n
    H = ocp.alpha * np.eye(p) + ocp.gamma * A.T @ A
    u_star = np.linalg.solve(H, -ocp.gamma * A.T @ r0)
    assert np.max(np.abs(u_star)) < ocp.u_max
    res = solve_scp(ocp, np.zeros(ocp.shape), max_iter=60, **POSITION)
    assert res.success, res.message
    np.testing.assert_allclose(res.u.ravel(), u_star, rtol=1e-6,
                               atol=1e-6 * np.abs(u_star).max())


def test_raw_osqp_and_clarabel_agree_with_position_rows():
    rng = np.random.default_rng(8)
    p, m, k = 9, 14, 6
    vals = dict(P=rng.normal(size=(m, p)), q=rng.normal(size=m), c=rng.normal(size=p),
                lo=-np.full(p, 2.0), hi=np.full(p, 2.0), Gpos=rng.normal(size=(k, p)),
                rpos=np.full(k, 0.3))
    raw = RawOSQPSubproblem(p, k)
    d_raw, status, _, _ = raw.solve(vals, "osqp-raw", {})
    assert status == "optimal"
    ref = ConvexSubproblem(p, m, 0, k)
    d_ref, status, _, _ = ref.solve(vals, "clarabel", {})
    assert status == "optimal"
    np.testing.assert_allclose(d_raw, d_ref, atol=1e-6)
    # KKT: feasibility, and stationarity with the duals of both row blocks
    g = vals["Gpos"] @ d_raw
    assert np.all(np.abs(g) <= vals["rpos"] + 1e-7)
    assert np.any(np.isclose(np.abs(g), vals["rpos"], atol=1e-7))  # the radius binds
    lam_lo, lam_hi = raw.last_duals
    A = np.vstack([np.eye(p), vals["Gpos"]])
    grad = 2 * vals["P"].T @ (vals["P"] @ d_raw + vals["q"]) + vals["c"]
    np.testing.assert_allclose(grad + A.T @ (lam_hi - lam_lo), 0.0,
                               atol=1e-6 * np.abs(grad).max())
    # a new Gpos on the same solver object is taken up
    vals2 = dict(vals, Gpos=rng.normal(size=(k, p)))
    d2, _, _, _ = raw.solve(vals2, "osqp-raw", {})
    d2_ref, _, _, _ = ConvexSubproblem(p, m, 0, k).solve(vals2, "clarabel", {})
    np.testing.assert_allclose(d2, d2_ref, atol=1e-6)


def test_position_metric_iterates_agree_across_solvers(make_ocp):
    ocp = make_ocp(beta=2e-3, seed=21)
    a = solve_scp(ocp, None, solver="osqp-raw", max_iter=10, **POSITION)
    b = solve_scp(ocp, None, solver="clarabel", max_iter=10, **POSITION)
    assert a.nit == b.nit
    np.testing.assert_array_equal([h.accepted for h in a.history],
                                  [h.accepted for h in b.history])
    np.testing.assert_allclose(a.cost, b.cost, rtol=1e-7)


def test_control_metric_is_unchanged_by_the_option(make_ocp):
    ocp = make_ocp(beta=2e-3, seed=3)
    a = solve_scp(ocp, None, max_iter=10, seeded_starts=False)
    b = solve_scp(ocp, None, max_iter=10, seeded_starts=False,
                  trust_region=TrustRegionOptions(metric="control"))
    np.testing.assert_array_equal(a.u, b.u)
    assert a.nit == b.nit
