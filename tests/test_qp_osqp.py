"""The raw-OSQP fast path solves the same QPs as the CVXPY path."""

import numpy as np
import pytest

from sqp_tan.planning._qp_osqp import RawOSQPSubproblem
from sqp_tan.planning.scp import solve_scp
from sqp_tan.planning.subproblem import ConvexSubproblem


@pytest.mark.parametrize("model", ["linear", "gauss-newton", "hessian"])
def test_raw_osqp_iterates_match_cvxpy(make_ocp, model):
    ocp = make_ocp(beta=2e-3, seed=21)
    ref = solve_scp(ocp, None, solver="osqp", fisher_model=model, max_iter=12)
    raw = solve_scp(ocp, None, solver="osqp-raw", fisher_model=model, max_iter=12)
    assert raw.nit == ref.nit
    np.testing.assert_allclose([h.cost for h in raw.history], [h.cost for h in ref.history],
                               rtol=1e-8)
    np.testing.assert_array_equal([h.accepted for h in raw.history],
                                  [h.accepted for h in ref.history])
    np.testing.assert_allclose(raw.u, ref.u, atol=1e-6 * ocp.u_max)


def test_raw_subproblem_matches_cvxpy_and_kkt():
    rng = np.random.default_rng(3)
    p, m = 10, 16
    vals = dict(P=rng.normal(size=(m, p)), q=rng.normal(size=m), c=rng.normal(size=p),
                lo=-rng.uniform(0.05, 0.3, p), hi=rng.uniform(0.05, 0.3, p))
    raw = RawOSQPSubproblem(p)
    d_raw, status, _, _ = raw.solve(vals, "osqp-raw", {})
    assert status == "optimal"
    d_ref, _, _, _ = ConvexSubproblem(p, m).solve(vals, "clarabel", {})
    np.testing.assert_allclose(d_raw, d_ref, atol=1e-6)
    lam_lo, lam_hi = raw.last_duals
    grad = 2 * vals["P"].T @ (vals["P"] @ d_raw + vals["q"]) + vals["c"]
    np.testing.assert_allclose(grad - lam_lo + lam_hi, 0.0, atol=1e-6 * np.abs(grad).max())
    # a second solve with new data reuses the solver object and stays correct
    vals2 = dict(vals, q=rng.normal(size=m), hi=vals["hi"] * 0.5, lo=vals["lo"] * 0.5)
    d2, status, _, _ = raw.solve(vals2, "osqp-raw", {})
    d2_ref, _, _, _ = ConvexSubproblem(p, m).solve(vals2, "clarabel", {})
    np.testing.assert_allclose(d2, d2_ref, atol=1e-6)
    vals3 = dict(vals2, P=rng.normal(size=(m, p)))
    d3, _, _, _ = raw.solve(vals3, "osqp-raw", {})
    d3_ref, _, _, _ = ConvexSubproblem(p, m).solve(vals3, "clarabel", {})
    np.testing.assert_allclose(d3, d3_ref, atol=1e-6)
