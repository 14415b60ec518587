"""What the planner sees and what the figures claim: the planning set, the estimate's
timing, the Monte Carlo PCRB, J_0 without Z_0, and the paper's m-MF class."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan import ParticleOCP, Scenario
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.estimation.filter import FilterOptions, ParticleFilter
from sqp_tan.estimation.kalman import kalman_filter
from sqp_tan.estimation.pcrb import PCRBTracker, monte_carlo_pcrb, predict_information
from sqp_tan.estimation.planning_set import get_planning_set, most_likely_indices, planning_set
from sqp_tan.estimation.resampling import systematic
from sqp_tan.loop.closed_loop import run_closed_loop
from sqp_tan.loop.streams import Truth, draw_truth, run_streams
from sqp_tan.world.dynamics import DragDoubleIntegrator, double_integrator_matrices
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain, PlanarTerrain, register_terrain

SLOPE = (0.05, -0.02)
H0 = 60.0
register_terrain("test-plane-pcrb")(lambda: PlanarTerrain(slope=SLOPE, h0=H0))


# ----------------------------------------------------------------- the planning set
def _resampled_cloud(seed, n=10_000, shape=0.05):
    """Parent indices as systematic resampling leaves them: groups of copies side by side."""
    rng = np.random.default_rng(seed)
    w = rng.gamma(shape, size=n)
    w /= w.sum()
    return systematic(w, rng), rng


def _expected_distinct_random(parents, ns):
    """Expected number of distinct parents in a uniform draw of ns of the N slots
    without replacement: sum over groups of 1 - C(N - c, ns) / C(N, ns)."""
    n = parents.size
    counts = np.bincount(parents)
    counts = counts[counts > 0]
    j = np.arange(ns)
    # P(no slot of a group of size c drawn) = prod_j (n - c - j) / (n - j)
    miss = np.array([np.prod(np.clip((n - c - j) / (n - j), 0, None)) for c in counts])
    return float(np.sum(1 - miss))


@pytest.mark.parametrize("rule", ["most_likely", "systematic"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_planning_set_after_resampling_is_not_made_of_neighbours(rule, seed):
    parents, rng = _resampled_cloud(seed)
    n, ns = parents.size, 100
    lw = np.full(n, -np.log(n))
    expect = _expected_distinct_random(parents, ns)
    idx, w = get_planning_set(rule)(lw, ns, rng)
    distinct = np.unique(parents[idx]).size
    # at least as many distinct parents as a random draw, up to its spread (~ sqrt)
    assert distinct >= expect - 3 * np.sqrt(expect), (distinct, expect)
    np.testing.assert_allclose(w, 1.0 / ns)
    # position order (the old tie-breaking) would give a small fraction of that
    old = np.unique(parents[np.argsort(-lw, kind="stable")[:ns]]).size
    assert old < 0.5 * expect


def test_most_likely_keeps_the_largest_weights_and_breaks_ties_at_random():
    rng = np.random.default_rng(5)
    lw = np.log(rng.dirichlet(np.ones(500)))
    idx = most_likely_indices(lw, 40, rng)
    np.testing.assert_array_equal(np.sort(idx), np.sort(np.argsort(-lw)[:40]))
    assert np.all(np.diff(lw[idx]) <= 0)                  # by decreasing weight
    # ties: different generators choose different, equally spread subsets
    flat = np.zeros(1000)
    a = most_likely_indices(flat, 50, np.random.default_rng(1))
    b = most_likely_indices(flat, 50, np.random.default_rng(2))
    assert set(a) != set(b)
    for s in (a, b, most_likely_indices(flat, 50)):
        gaps = np.diff(np.sort(s))
        assert gaps.max() < 5 * 1000 / 50                  # no long run left out
    # partial ties at the threshold: the strictly larger ones are always in
    lw = np.r_[np.zeros(10), np.full(90, -1.0)]
    idx = most_likely_indices(lw, 30, rng)
    assert set(range(10)) <= set(idx)


def test_filter_planning_set_on_a_real_resampling_update():
    sc = Scenario.default(N=10_000)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), 25.0)
    pf = ParticleFilter(dyn, meas, 10_000, np.random.default_rng(0),
                        FilterOptions(regularize=False, tempering=False))
    m0 = np.array([4500.0, 2000.0, 1500.0, 50.0, 0.0, 0.0])   # over the hills
    pf.initialize(m0, sc.P0)
    z = float(meas.predict(m0)) + 3.0
    info = pf.update(z)
    assert info.resampled and not np.any(np.diff(pf.log_weights))
    # (no jitter: copies are exact, so parents are identified by their state)
    _, parent = np.unique(pf.particles, axis=0, return_inverse=True)
    parent = parent.ravel()
    for rule in ("most_likely", "systematic"):
        ps, ws = pf.planning_set(100, np.random.default_rng(1), rule)
        _, sel = np.unique(ps, axis=0, return_inverse=True)
        n_distinct = np.unique(sel).size
        assert n_distinct >= 0.8 * min(100, np.unique(parent).size), (rule, n_distinct)
        np.testing.assert_allclose(ws.sum(), 1.0)
    x1_sd = np.sqrt(pf.cov()[0, 0])
    ps, _ = pf.most_likely(100, np.random.default_rng(1))
    assert ps[:, 0].std() > 0.8 * x1_sd


def test_planning_set_rejects_bad_input():
    from sqp_tan.errors import ParameterError, UnknownNameError

    with pytest.raises(UnknownNameError,
                       match="valid: most_likely, most_likely_resampled, systematic"):
        planning_set(np.zeros((3, 6)), np.zeros(3), 2, rule="best")
    with pytest.raises(ParameterError, match="ns must be <= the number of particles 3"):
        planning_set(np.zeros((3, 6)), np.zeros(3), 4)
    with pytest.raises(ParameterError, match="needs a random generator"):
        planning_set(np.zeros((3, 6)), np.zeros(3), 2, rule="systematic")


# --------------------------------------------------------------- the estimate's timing
def test_update_reports_the_estimate_before_resampling():
    sc = Scenario.default()
    dyn = sc.dynamics_model()
    meas = Altimeter(DefaultTerrain(), 100.0)
    rng = np.random.default_rng(3)
    pf = ParticleFilter(dyn, meas, 2000, rng, FilterOptions(ess_threshold=1.0, tempering=False))
    pf.initialize(sc.m0 + np.r_[4000.0, 1500, 0, 0, 0, 0], sc.P0)
    x = np.array(pf.particles)
    lw = pf.log_weights + meas.loglik(1400.0 - 0.0, x)
    w = np.exp(lw - lw.max())
    w /= w.sum()
    mean = w @ x
    cov = ((x - mean).T * w) @ (x - mean)
    info = pf.update(1400.0)
    assert info.resampled
    np.testing.assert_allclose(info.mean, mean, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(info.cov, cov, rtol=1e-10, atol=1e-9)
    # the resampled, jittered cloud has another mean: that is the noise we avoid
    assert not np.allclose(pf.mean(), mean, rtol=0, atol=1e-6)


class _Recording(ParticleFilter):
    infos: list

    def update(self, z):
        info = super().update(z)
        self.infos.append(info)
        return info


def test_closed_loop_records_the_pre_resampling_estimate():
    sc = Scenario.default(T=4, N=400, Ns=10, estimator="pf")
    from sqp_tan.loop.closed_loop import _default_filter_factory

    base = _default_filter_factory(sc)
    made = []

    def factory(dyn, meas, rng):
        pf = base(dyn, meas, rng)
        pf.__class__ = _Recording
        pf.infos = []
        made.append(pf)
        return pf

    r = run_closed_loop(sc, "straight", rng=2, filter_factory=factory)
    infos = made[0].infos
    assert len(infos) == sc.T + 1 and any(i.resampled for i in infos)
    for k, info in enumerate(infos):
        np.testing.assert_array_equal(r.x_est[k], info.mean)
        np.testing.assert_array_equal(r.P[k], info.cov)
    assert r.measured.all()


# ------------------------------------------------------------------------ the PCRB
def _kf_info(sc, u, z):
    F, B = double_integrator_matrices(sc.dt)
    H = np.array([-SLOPE[0], -SLOPE[1], 1.0, 0, 0, 0])
    return kalman_filter(F, B, sc.Q, H, -H0, sc.R, sc.m0, sc.P0, u, z).info


def test_monte_carlo_pcrb_is_the_kalman_information_on_a_plane():
    sc = Scenario.default(T=6, terrain="test-plane-pcrb", R=25.0)
    dyn = sc.dynamics_model()
    meas = Altimeter(sc.terrain_model(), sc.R)
    rng = np.random.default_rng(0)
    X = rng.normal(scale=500.0, size=(7, sc.T + 1, 6))      # any states: H is constant
    U = rng.normal(size=(7, sc.T, 3))
    J = monte_carlo_pcrb(dyn, meas, sc.P0, X, U)
    np.testing.assert_allclose(J, _kf_info(sc, U[0], np.zeros(sc.T + 1)), rtol=1e-9)
    # a measurement missing in every run adds no information at that step
    M = np.ones((7, sc.T + 1), bool)
    M[:, 3] = False
    J2 = monte_carlo_pcrb(dyn, meas, sc.P0, X, U, M)
    np.testing.assert_allclose(J2[:3], J[:3], rtol=1e-12)
    Phi = predict_information(J2[2], sc.Q, dyn.F)
    np.testing.assert_allclose(J2[3], Phi, rtol=1e-12)
    # ... and in half of the runs, half of it (the expectation over runs)
    M[:4, 3] = True
    M[4:, 3] = False
    J3 = monte_carlo_pcrb(dyn, meas, sc.P0, X, U, M)
    np.testing.assert_allclose(J3[3] - Phi, (4 / 7) * (J[3] - predict_information(
        J[2], sc.Q, dyn.F)), rtol=1e-9, atol=1e-15)


def test_general_recursion_agrees_with_the_information_form_and_jensen():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(6, 6))
    Q = A @ A.T + 0.5 * np.eye(6)                        # invertible
    J = np.linalg.inv(np.diag(rng.uniform(1, 10, 6)))
    F = np.eye(6) + 0.1 * rng.normal(size=(6, 6))
    info_form = np.linalg.inv(Q + F @ np.linalg.solve(J, F.T))
    same = predict_information(J, Q, np.repeat(F[None], 5, axis=0))
    np.testing.assert_allclose(same, info_form, rtol=1e-10)
    Fs = F + 0.2 * rng.normal(size=(40, 6, 6))           # a Jacobian that varies
    general = predict_information(J, Q, Fs)
    at_mean = predict_information(J, Q, Fs.mean(axis=0))
    # E[F^T Q^-1 F] >= E[F]^T Q^-1 E[F]: the general recursion carries more information
    assert np.linalg.eigvalsh(general - at_mean).min() > -1e-12
    assert np.linalg.eigvalsh(general - at_mean).max() > 1e-6


def test_drag_dynamics_pcrb_runs_both_branches():
    sc = Scenario.default(T=3)
    dyn = DragDoubleIntegrator(sc.dt, sc.Q, 2e-3)
    meas = Altimeter(DefaultTerrain(), 100.0)
    X = np.tile(sc.m0, (4, 4, 1)) + np.random.default_rng(0).normal(size=(4, 4, 6))
    U = np.zeros((4, 3, 3))
    J = monte_carlo_pcrb(dyn, meas, sc.P0, X, U)              # singular Q: F-bar form
    assert np.all(np.linalg.eigvalsh(J) > 0)
    dyn2 = DragDoubleIntegrator(sc.dt, sc.Q + 1e-2 * np.eye(6), 2e-3)
    J2 = monte_carlo_pcrb(dyn2, meas, sc.P0, X, U)            # invertible: general
    assert np.all(np.linalg.eigvalsh(J2) > 0)


def test_J0_has_no_information_of_a_rejected_first_measurement():
    sc = Scenario.default(T=3, N=300, Ns=10)
    t_rng, f_rng, c_rng = run_streams(7)
    t = draw_truth(sc, t_rng)
    eta = np.array(t.measurement_noise)
    eta[0] = np.nan                                        # Z_0 is a dropout
    truth = Truth(x0=t.x0, process_noise=t.process_noise, measurement_noise=eta)
    r = run_closed_loop(sc, "straight", truth=truth, filter_rng=f_rng, controller_rng=c_rng)
    assert not r.measured[0] and r.measured[1:].all()
    np.testing.assert_allclose(r.J[0], np.linalg.inv(sc.P0), rtol=1e-12)
    tr = PCRBTracker(sc.dynamics_model(), Altimeter(DefaultTerrain(), sc.R), sc.P0)
    assert tr.initialize(np.zeros((2, 6)), np.full(2, 0.5), measured=False)[0, 0] \
        == pytest.approx(1 / sc.P0[0, 0])


def test_summary_reports_the_monte_carlo_pcrb(tmp_path):
    sc = Scenario.default(T=4, N=400, Ns=10, runs=3, terrain="test-plane-pcrb", R=25.0)
    res = run_campaign(sc, ("straight",), tmp_path, jobs=1, progress=False)
    p = res.summary["policies"]["straight"]
    runs = [np.load(f) for f in res.run_files["straight"]]
    kf = _kf_info(sc, runs[0]["u"], runs[0]["z"])            # the same for every run
    sd = np.sqrt(np.diagonal(np.linalg.inv(kf), axis1=1, axis2=2))
    np.testing.assert_allclose(p["pcrb_mc_std"]["x1"], sd[:, 0], rtol=1e-8)
    np.testing.assert_allclose(p["pcrb_mc_std"]["x2"], sd[:, 1], rtol=1e-8)
    # on a plane the filter-conditioned recursion agrees too
    np.testing.assert_allclose(p["pcrb_std"]["x1"], sd[:, 0], rtol=1e-8)
    assert "filter-conditioned" in p["pcrb_definitions"]["pcrb_std"]
    assert p["nees"]["consistent_values"]["median"] == pytest.approx(np.log(2))


def test_monte_carlo_pcrb_of_one_run_is_the_tracker_on_the_true_states(tmp_path):
    sc = Scenario.default(T=4, N=400, Ns=10, runs=3)
    res = run_campaign(sc, ("straight",), tmp_path, jobs=1, progress=False)
    p = res.summary["policies"]["straight"]
    mc = np.asarray(p["pcrb_mc_std"]["horizontal"])
    assert mc.shape == (sc.T + 1,) and np.all(np.isfinite(mc)) and np.all(mc > 0)
    # one run: the expectation is the value at its true states, which the tracker
    # computes when its "cloud" is that single state
    r = np.load(res.run_files["straight"][0])
    dyn, meas = sc.dynamics_model(), Altimeter(sc.terrain_model(), sc.R)
    J = monte_carlo_pcrb(dyn, meas, sc.P0, r["x_true"][None], r["u"][None])
    tr = PCRBTracker(dyn, meas, sc.P0)
    one = np.ones(1)
    ref = [tr.initialize(r["x_true"][:1], one)]
    for k in range(sc.T):
        ref.append(tr.step(r["u"][k], r["x_true"][k:k + 1], one, r["x_true"][k + 1:k + 2], one))
    np.testing.assert_allclose(J, np.array(ref), rtol=1e-10)


# ------------------------------------------------------------------------ m-MF
def _ocp_pair(make_ocp, m):
    full = make_ocp(beta=2e-3, T=6, ns=8)
    part = ParticleOCP(full.scenario, full.particles, full.weights, full.noise, full.P_l,
                       beta=full.beta, fisher_steps=m)
    return full, part


def test_mmf_counts_the_fisher_terms_of_the_first_m_steps(make_ocp):
    full, part = _ocp_pair(make_ocp, 3)
    u = full.straight_guidance() + np.random.default_rng(0).normal(scale=0.3, size=(6, 3))
    ef, ep = full.evaluate(u), part.evaluate(u)
    np.testing.assert_allclose(ep.s, ef.s[:3], rtol=1e-12)
    np.testing.assert_allclose(ep.fisher, full.beta * np.sum(1 / ef.s[:3]), rtol=1e-12)
    assert ep.terminal == pytest.approx(ef.terminal, rel=1e-12)   # terminal cost at T
    assert ep.control == pytest.approx(ef.control, rel=1e-12)
    # gradient against central differences
    g = part.gradient(u).ravel()
    eps = 1e-5
    fd = np.array([(part.cost((u.ravel() + eps * e).reshape(u.shape))
                    - part.cost((u.ravel() - eps * e).reshape(u.shape))) / (2 * eps)
                   for e in np.eye(u.size)])
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(fd).max())
    # the Fisher term does not depend on the controls after step m - 1
    assert np.all(ep.ds[:, 9:] == 0)
    # the exact Hessian, padded, against differences of the Fisher gradient
    H = part.fisher_hessian(u)
    assert H.shape == (18, 18) and np.all(H[9:] == 0) and np.all(H[:, 9:] == 0)

    def fgrad(v):
        e = part.evaluate(v)
        return part.beta * (part.fisher_cost.dpsi(e.s) @ e.ds)

    fdH = np.array([(fgrad((u.ravel() + eps * e).reshape(u.shape))
                     - fgrad((u.ravel() - eps * e).reshape(u.shape))) / (2 * eps)
                    for e in np.eye(u.size)]).T
    np.testing.assert_allclose(H, fdH, rtol=0, atol=1e-5 * np.abs(fdH).max())


@pytest.mark.parametrize("model", ["hessian", "gauss-newton", "exact"])
def test_mmf_solves(make_ocp, model):
    from sqp_tan.planning.scp import solve_scp

    _, part = _ocp_pair(make_ocp, 2)
    u0 = part.straight_guidance()
    res = solve_scp(part, u0, fisher_model=model, solver="osqp-raw")
    assert res.success and res.cost <= part.cost(u0) + 1e-12


def test_horizon_modes():
    sc = Scenario.default(T=10, horizon=3)
    assert [sc.horizon_length(l) for l in (0, 8)] == [10, 2]
    assert [sc.fisher_steps(l) for l in (0, 8, 9)] == [3, 2, 1]
    w = Scenario.default(T=10, receding_window=4)
    assert [w.horizon_length(l) for l in (0, 7)] == [4, 3] and w.fisher_steps(0) is None
    d = Scenario.default(T=10)
    assert d.horizon_length(3) == 7 and d.fisher_steps(3) is None


def test_mmf_with_m_equal_T_is_the_closed_loop_class():
    sc = Scenario.default(T=4, N=300, Ns=8)
    a = run_closed_loop(sc, "fisher", rng=1)
    b = run_closed_loop(sc.replace(horizon=sc.T), "fisher", rng=1)
    np.testing.assert_array_equal(a.u, b.u)
    c = run_closed_loop(sc.replace(horizon=1), "fisher", rng=1)
    assert c.u.shape == a.u.shape and not np.array_equal(c.u, a.u)
