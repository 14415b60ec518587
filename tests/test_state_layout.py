"""Any state size: the layout a model declares drives the altimeter, the Fisher
information, the planner's kernels, the PCRB, the records and the campaign views.

Two models test it. The 7-state ``biased-altimeter`` (position, velocity and an
altimeter bias) is the package's own. A permuted double integrator (the same physics
with the state stored as ``(v1, x1, v2, x2, v3, x3)``) must give exactly the numbers
of the 6-state model, permuted: that checks every index the code takes from the
layout instead of from the position of a component.
"""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError, ShapeError
from sqp_tan.estimation.fisher import fisher_hessian, fisher_information
from sqp_tan.estimation.pcrb import monte_carlo_pcrb
from sqp_tan.planning.problem import Costs, ParticleOCP
from sqp_tan.world.dynamics import (
    BIASED_ALTIMETER_LAYOUT,
    POSITION_VELOCITY_LAYOUT,
    BiasedDoubleIntegrator,
    DoubleIntegrator,
    DragDoubleIntegrator,
    StateLayout,
    acceleration_noise_cov,
    dynamics_names,
    state_layout,
)
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain

#: the permuted model's storage order: position k of the stored state holds PERM[k]
PERM = np.array([3, 0, 4, 1, 5, 2])
PERMUTED_LAYOUT = StateLayout(tuple(POSITION_VELOCITY_LAYOUT.names[i] for i in PERM),
                              tuple(POSITION_VELOCITY_LAYOUT.units[i] for i in PERM),
                              horizontal=(1, 3), height=5)


class PermutedIntegrator(DoubleIntegrator):
    """The double integrator with its state stored in the order :data:`PERM`."""

    layout = PERMUTED_LAYOUT

    def __init__(self, dt, Q):
        super().__init__(dt, Q)
        P = np.eye(6)[PERM]                          # x_stored = P x
        self.F, self.B, self.Q = P @ self.F @ P.T, P @ self.B, P @ self.Q @ P.T


class PermutedDrag:
    """:class:`DragDoubleIntegrator` (nonlinear) with its state stored in the order
    :data:`PERM`: every derivative tensor permuted on each state axis."""

    layout = PERMUTED_LAYOUT
    n_x, n_u, is_linear = 6, 3, False

    def __init__(self, dt, Q):
        self.base = DragDoubleIntegrator(dt, Q, drag=3e-4)
        self.dt, self.Q = dt, self.base.Q[np.ix_(PERM, PERM)]
        self.inv = np.argsort(PERM)

    def step(self, x, u, noise=None):
        y = self.base.step(np.asarray(x)[..., self.inv], u)[..., PERM]
        return y if noise is None else y + noise

    def jac_x(self, x, u):
        return self.base.jac_x(np.asarray(x)[..., self.inv], u)[..., PERM, :][..., PERM]

    def jac_u(self, x, u):
        return self.base.jac_u(np.asarray(x)[..., self.inv], u)[..., PERM, :]

    def jac_x_dx(self, x, u):
        T = self.base.jac_x_dx(np.asarray(x)[..., self.inv], u)
        return T[..., PERM, :, :][..., :, PERM, :][..., PERM]

    def jac_x_du(self, x, u):
        T = self.base.jac_x_du(np.asarray(x)[..., self.inv], u)
        return T[..., PERM, :, :][..., :, PERM, :]


def _models(dt=10.0, sigma_a=0.05):
    Q = acceleration_noise_cov(dt, sigma_a)
    return DoubleIntegrator(dt, Q), PermutedIntegrator(dt, Q)


def _cloud(rng, ns=12):
    m0 = np.array([0.0, 0.0, 1500.0, 50.0, 0.0, 0.0])
    sd = np.array([300.0, 300.0, 20.0, 2.0, 2.0, 0.5])
    return m0 + rng.standard_normal((ns, 6)) * sd, np.diag(sd ** 2)


# ----------------------------------------------------------------------------- the layout
def test_layout_validation_and_defaults():
    lay = StateLayout(("a", "b", "c"), ("m", "m", "m"))
    assert lay.n_x == 3 and lay.measured == (0, 1, 2) and lay.labels == ("a", "b", "c")
    assert StateLayout.from_dict(BIASED_ALTIMETER_LAYOUT.to_dict()) == BIASED_ALTIMETER_LAYOUT
    for bad in (dict(names=("a", "a", "c"), units=("m",) * 3),
                dict(names=("a", "b"), units=("m",) * 3),
                dict(names=("a", "b", "c"), units=("m",) * 3, height=3),
                dict(names=("a", "b", "c"), units=("m",) * 3, horizontal=(0, 2)),
                dict(names=("a", "b", "c"), units=("m",) * 3, bias=1),
                dict(names="abc", units=("m",) * 3)):
        with pytest.raises(ParameterError):
            StateLayout(**bad)


def test_a_model_without_a_layout_is_the_six_state_one():
    class OldUserModel:          # written before layouts existed: nx, nu and the methods
        nx, nu, dt, is_linear = 6, 3, 1.0, True

    assert state_layout(OldUserModel()) is POSITION_VELOCITY_LAYOUT
    assert state_layout(DoubleIntegrator(1.0, np.eye(6))) is POSITION_VELOCITY_LAYOUT

    class Inconsistent(OldUserModel):
        layout = BIASED_ALTIMETER_LAYOUT

    with pytest.raises(ParameterError, match="layout has 7 components"):
        state_layout(Inconsistent())


def test_the_biased_model_is_registered_and_reads_its_bias():
    assert "biased-altimeter" in dynamics_names()
    dyn = BiasedDoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.03), bias_walk=0.2)
    assert (dyn.n_x, dyn.n_u) == (7, 3) and dyn.Q.shape == (7, 7)
    assert dyn.Q[6, 6] == pytest.approx(0.04) and np.all(dyn.Q[6, :6] == 0)
    x = np.array([100.0, -50.0, 900.0, 40.0, 1.0, 0.0, 3.5])
    meas = Altimeter(DefaultTerrain(), 100.0, dyn.layout)
    plain = Altimeter(DefaultTerrain(), 100.0)
    assert float(meas.predict(x)) == float(plain.predict(x[:6])) + 3.5
    H = meas.jacobian(x)
    np.testing.assert_array_equal(H[:6], plain.jacobian(x[:6]))
    assert H[6] == 1.0
    rng = np.random.default_rng(4)
    xi = dyn.sample_noise(rng, 20000)
    assert xi[:, 6].std() == pytest.approx(0.2, rel=0.03)
    assert dyn.step(x, np.zeros(3))[6] == 3.5           # the bias does not move
    from sqp_tan.world.derivative_check import check_dynamics

    assert check_dynamics(dyn, seed=0).ok


def test_scenario_sizes_name_the_layout():
    with pytest.raises(ShapeError, match=r"m0 must have shape \(7\); got shape \(6,\) "
                                         r"\(dynamics 'biased-altimeter': state x1, .*, b\)"):
        Scenario(dynamics="biased-altimeter")
    m0 = (0.0, 0.0, 1500.0, 50.0, 0.0, 0.0, 2.0)
    P0 = np.diag([300.0, 300, 20, 2, 2, 0.5, 10]) ** 2
    with pytest.raises(ShapeError, match=r"target must have shape \(7\)"):
        Scenario(dynamics="biased-altimeter", m0=m0, P0=P0)
    with pytest.raises(ShapeError, match=r"P0 must have shape \(7, 7\); got shape \(6, 6\)"):
        Scenario(dynamics="biased-altimeter", m0=m0)
    sc = _biased_scenario()
    assert sc.layout is BIASED_ALTIMETER_LAYOUT and sc.dynamics_model().Q.shape == (7, 7)
    with pytest.raises(ParameterError, match="estimator 'mpf' needs the 6-state"):
        sc.replace(estimator="mpf")


def _biased_scenario(**kw):
    return Scenario(dynamics="biased-altimeter", m0=(0.0, 0.0, 1500.0, 50.0, 0.0, 0.0, 2.0),
                    P0=np.diag([300.0, 300, 20, 2, 2, 0.5, 10]) ** 2,
                    target=(10000.0, 0.0, 1500.0, 50.0, 0.0, 0.0, 0.0),
                    fisher_weights=(1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0), **kw)


# ----------------------------------------------------------------------------- the numbers
@pytest.mark.parametrize("nonlinear", [False, True])
def test_a_permuted_state_gives_the_permuted_fisher_information(nonlinear):
    rng = np.random.default_rng(11)
    d6, dp = _models()
    if nonlinear:
        dp = PermutedDrag(10.0, d6.Q)
        d6 = dp.base
    parts, P0 = _cloud(rng)
    w = rng.dirichlet(np.ones(parts.shape[0]))
    noise = d6.sample_noise(rng, (4, parts.shape[0]))
    u = rng.normal(size=(4, 3))
    ter = DefaultTerrain()
    m6, mp = Altimeter(ter, 100.0), Altimeter(ter, 100.0, PERMUTED_LAYOUT)
    J0 = np.linalg.inv(P0)
    a = fisher_information(d6, m6, parts, w, noise, u, J0)
    b = fisher_information(dp, mp, parts[:, PERM], w, noise[..., PERM], u,
                           J0[np.ix_(PERM, PERM)], a_perm(np.array([1.0, 1, 0, 0, 0, 0])))
    # the same numbers up to the rounding of inverses taken in another order
    np.testing.assert_allclose(b.J, a.J[:, PERM][:, :, PERM], rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(b.trace_jac, a.trace_jac, rtol=1e-9,
                               atol=1e-12 * np.abs(a.trace_jac).max())
    if nonlinear:
        return                                   # fisher_hessian is for linear dynamics
    dpsi, d2psi = (lambda s: -1 / s ** 2), (lambda s: 2 / s ** 3)
    Ha, ga = fisher_hessian(d6, m6, w, a, (1.0, 1, 0, 0, 0, 0), 0.5, dpsi, d2psi)
    Hb, gb = fisher_hessian(dp, mp, w, b, a_perm(np.array([1.0, 1, 0, 0, 0, 0])), 0.5, dpsi,
                            d2psi)
    np.testing.assert_allclose(Hb, Ha, rtol=1e-9, atol=1e-12 * np.abs(Ha).max())
    np.testing.assert_allclose(gb, ga, rtol=1e-9, atol=1e-12 * np.abs(ga).max())


def a_perm(v):
    """A 6-vector in the permuted storage order."""
    return np.asarray(v, dtype=float)[PERM]


@pytest.mark.parametrize("backend", ["numba", "numpy", "reference"])
def test_a_permuted_state_gives_the_same_particle_ocp(backend):
    rng = np.random.default_rng(5)
    d6, dp = _models()
    parts, P0 = _cloud(rng, ns=10)
    w = rng.dirichlet(np.ones(10))
    noise = d6.sample_noise(rng, (5, 10))
    u = rng.normal(size=(5, 3))
    ter = DefaultTerrain()
    target = np.array([10000.0, 0.0, 1500.0, 50.0, 0.0, 0.0])
    c6 = Costs(target=target, beta=0.3)
    cp = Costs(target=a_perm(target), fisher_weights=a_perm((1.0, 1, 0, 0, 0, 0)), beta=0.3)
    a = ParticleOCP(c6, parts, w, noise, P0, dynamics=d6, measurement=Altimeter(ter, 100.0),
                    backend=backend)
    b = ParticleOCP(cp, parts[:, PERM], w, noise[..., PERM], P0[np.ix_(PERM, PERM)],
                    dynamics=dp, measurement=Altimeter(ter, 100.0, PERMUTED_LAYOUT),
                    backend=backend)
    ea, eb = a.evaluate(u), b.evaluate(u)
    assert eb.cost == pytest.approx(ea.cost, rel=1e-12)
    np.testing.assert_allclose(eb.grad, ea.grad, rtol=1e-9, atol=1e-12 * np.abs(ea.grad).max())
    np.testing.assert_allclose(b.position_jacobian(u), a.position_jacobian(u), rtol=1e-12)
    if backend != "reference":
        Ha, Hb = a.fisher_hessian(u), b.fisher_hessian(u)
        np.testing.assert_allclose(Hb, Ha, rtol=1e-9, atol=1e-12 * np.abs(Ha).max())


def test_the_bias_enters_the_fisher_information_as_a_second_height():
    """With the bias, ``H = (-g, 1, 0, 0, 0, 1)``: its information block equals the
    height's, and every backend of the OCP agrees (cost, gradient, Hessian)."""
    rng = np.random.default_rng(8)
    sc = _biased_scenario(beta=0.5)
    dyn = sc.dynamics_model()
    meas = Altimeter(DefaultTerrain(), sc.R, dyn.layout)
    parts = sc.m0 + rng.standard_normal((10, 7)) * np.sqrt(np.diag(sc.P0))
    w = rng.dirichlet(np.ones(10))
    noise = dyn.sample_noise(rng, (4, 10))
    u = rng.normal(size=(4, 3))
    fi = fisher_information(dyn, meas, parts, w, noise, u, np.linalg.inv(sc.P0))
    M = fi.J[1] - np.linalg.inv(dyn.Q + dyn.F @ np.linalg.inv(fi.J[0]) @ dyn.F.T)
    np.testing.assert_allclose(M[6], M[2], rtol=1e-9, atol=1e-15)
    evals, hess = {}, {}
    for backend in ("numba", "numpy", "reference"):
        ocp = ParticleOCP(sc, parts, w, noise, sc.P0, dynamics=dyn, measurement=meas,
                          backend=backend)
        evals[backend] = ocp.evaluate(u)
        if backend != "reference":
            hess[backend] = ocp.fisher_hessian(u)
    ref = evals["reference"]
    for e in evals.values():
        assert e.cost == pytest.approx(ref.cost, rel=1e-12)
        np.testing.assert_allclose(e.grad, ref.grad, rtol=1e-8, atol=1e-12)
    np.testing.assert_allclose(hess["numba"], hess["numpy"], rtol=1e-8,
                               atol=1e-12 * np.abs(hess["numpy"]).max())
    # the Hessian against central differences of the gradient
    ocp = ParticleOCP(sc, parts, w, noise, sc.P0, dynamics=dyn, measurement=meas,
                      backend="numpy", beta=0.5)
    h = 1e-5
    Hfd = np.empty((12, 12))
    for q in range(12):
        du = np.zeros(12)
        du[q] = h
        up, dn = (u.ravel() + du).reshape(4, 3), (u.ravel() - du).reshape(4, 3)
        Hfd[:, q] = (ocp.gradient(up).ravel() - ocp.gradient(dn).ravel()) / (2 * h)
    quad = 2 * ocp.alpha * np.eye(12)
    Sn = ocp.evaluate(u).terminal_jac
    quad += 2 * ocp.gamma * Sn.T @ Sn
    np.testing.assert_allclose(hess["numpy"] + quad, Hfd, rtol=1e-4,
                               atol=1e-6 * np.abs(Hfd).max())


def test_the_pcrb_of_the_biased_model_on_a_plane_is_the_kalman_information():
    """On a plane the altimeter is linear, ``H = (-s1, -s2, 1, 0, 0, 0, 1)``, and the
    Monte Carlo PCRB is the Kalman filter's inverse covariance exactly."""
    from sqp_tan.world.terrain import PlanarTerrain

    dyn = BiasedDoubleIntegrator(10.0, acceleration_noise_cov(10.0, 0.05), bias_walk=0.1)
    ter = PlanarTerrain(slope=(0.02, -0.01))
    meas = Altimeter(ter, 25.0, dyn.layout)
    rng = np.random.default_rng(2)
    T = 5
    P0 = np.diag([300.0, 300, 20, 2, 2, 0.5, 10]) ** 2
    X = np.empty((3, T + 1, 7))
    X[:, 0] = rng.standard_normal((3, 7)) * 100
    U = rng.normal(size=(3, T, 3))
    for k in range(T):
        X[:, k + 1] = dyn.step(X[:, k], U[:, k])
    J = monte_carlo_pcrb(dyn, meas, P0, X, U)
    H = meas.jacobian(X[0, 0])
    P = P0.copy()
    for k in range(T + 1):
        if k:
            P = dyn.F @ P @ dyn.F.T + dyn.Q
        S = H @ P @ H + meas.R
        K = P @ H / S
        P = P - np.outer(K, H @ P)
        np.testing.assert_allclose(np.linalg.inv(J[k]), P, rtol=1e-7, atol=1e-9)


# ----------------------------------------------------------------------------- the records
def test_a_seven_state_campaign_records_seven_named_components(tmp_path):
    pytest.importorskip("xarray")
    import json

    from sqp_tan.campaign.analysis import open_campaign
    from sqp_tan.campaign.runner import run_campaign
    from sqp_tan.loop.record import RunResult

    sc = _biased_scenario(T=3, N=200, Ns=8, runs=1, seed=3)
    run_campaign(sc, ("fisher", "straight"), tmp_path / "camp")
    r = RunResult.load(tmp_path / "camp" / "runs" / "fisher_0000.npz")
    assert r.layout == BIASED_ALTIMETER_LAYOUT
    for name in ("x_true", "x_est", "process_noise", "snapshot_particles"):
        assert getattr(r, name).shape[-1] == 7
    assert r.P.shape == (4, 7, 7) and r.J.shape == (4, 7, 7) and r.target.shape == (7,)
    assert np.all(np.isfinite(r.x_est)) and np.all(np.isfinite(r.u))
    with np.load(tmp_path / "camp" / "runs" / "fisher_0000.npz") as f:
        state = json.loads(str(f["state_json"]))
    assert state["names"] == ["x1", "x2", "x3", "v1", "v2", "v3", "b"]
    assert state["units"][6] == "m" and state["bias"] == 6
    ds = open_campaign(tmp_path / "camp")
    assert list(ds.state.values) == list(state["names"])
    assert list(ds.state_units.values) == ["m", "m", "m", "m s-1", "m s-1", "m s-1", "m"]
    assert ds.error.sel(state="b").shape == (2, 1, 4)
    summary = json.loads((tmp_path / "camp" / "summary.json").read_text())
    assert summary["state"]["names"] == state["names"]
    by = summary["policies"]["straight"]["rmse_by_component"]
    assert list(by) == state["names"] and len(by["b"]) == 4


def test_a_six_state_run_file_records_no_state_and_reads_as_before(tmp_path):
    """The 6-state default is implicit: a run file of the built-in models has the arrays
    it always had (no ``state_json``), and it reads with the default layout."""
    from sqp_tan.loop.closed_loop import run_closed_loop
    from sqp_tan.loop.record import RunResult

    sc = Scenario(T=2, N=100, Ns=5)
    r = run_closed_loop(sc, "straight", rng=1)
    assert r.state == {} and r.layout is POSITION_VELOCITY_LAYOUT
    path = r.save(tmp_path / "run.npz")
    with np.load(path) as f:
        assert "state_json" not in f.files
    back = RunResult.load(path)
    assert back.layout is POSITION_VELOCITY_LAYOUT
    np.testing.assert_array_equal(back.x_est, r.x_est)


def test_the_trajectory_figure_draws_the_horizontal_components():
    """Every mark of the trajectory panel sits at the run's horizontal position (x1, x2):
    the true path, the estimate, the start, the target and the step labels."""
    pytest.importorskip("matplotlib")
    from sqp_tan.campaign.plots import plot_trajectories
    from sqp_tan.loop.closed_loop import run_closed_loop

    sc = Scenario(T=3, N=100, Ns=5)
    r = run_closed_loop(sc, "straight", rng=2)
    fig = plot_trajectories({"straight": r}, sc.terrain_model(), resolution=20)
    a = fig.axes[0]
    lines = {ln.get_label(): np.column_stack(ln.get_data()) for ln in a.get_lines()}
    np.testing.assert_allclose(lines["true path"], r.x_true[:, :2] * 1e-3)
    np.testing.assert_allclose(lines["estimate"], r.x_est[:, :2] * 1e-3)
    np.testing.assert_allclose(lines["start"][0], r.x_true[0, :2] * 1e-3)
    np.testing.assert_allclose(lines["target"][0], r.target[:2] * 1e-3)
    for text in a.texts:
        k = int(text.get_text().split("=")[1])
        np.testing.assert_allclose(text.xy, r.x_true[k, :2] * 1e-3)
