"""Fisher information: derivatives against finite differences, PCRB against the Kalman filter."""

import numpy as np
import pytest

from sqp_tan.estimation.fisher import fisher_information
from sqp_tan.estimation.kalman import kalman_filter
from sqp_tan.estimation.pcrb import PCRBTracker
from sqp_tan.world.dynamics import (
    DoubleIntegrator,
    DragDoubleIntegrator,
    acceleration_noise_cov,
)
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain, PlanarTerrain

DT = 10.0
P0 = np.diag(np.square([300.0, 300.0, 20.0, 2.0, 2.0, 0.5]))


def _instance(dyn, ns=15, n=6, seed=0):
    rng = np.random.default_rng(seed)
    # particles near the hills so the terrain Hessian matters
    x0 = np.array([3500.0, 2500.0, 1500.0, 50.0, 20.0, 0.0])
    particles = x0 + rng.normal(size=(ns, 6)) * [200, 200, 10, 2, 2, 0.5]
    w = rng.uniform(0.5, 1.5, ns)
    w /= w.sum()
    noise = dyn.sample_noise(rng, (n, ns))
    u = rng.normal(scale=0.5, size=(n, 3))
    return particles, w, noise, u


@pytest.mark.parametrize("fw", [(1, 1, 0, 0, 0, 0), (1, 1, 1, 1, 1, 1)])
@pytest.mark.parametrize("model", ["linear", "drag"])
def test_trace_jacobian_matches_finite_differences(model, fw):
    Q = acceleration_noise_cov(DT, 0.03, "continuous")
    dyn = DoubleIntegrator(DT, Q) if model == "linear" else DragDoubleIntegrator(DT, Q, 2e-4)
    meas = Altimeter(DefaultTerrain(), R=100.0)
    particles, w, noise, u = _instance(dyn)
    J0 = np.linalg.inv(P0)
    fi = fisher_information(dyn, meas, particles, w, noise, u, J0, fw)
    n = u.shape[0]
    fd = np.zeros((n + 1, n, 3))
    eps = 1e-5
    for k in range(n):
        for c in range(3):
            up, um = u.copy(), u.copy()
            up[k, c] += eps
            um[k, c] -= eps
            tp = fisher_information(dyn, meas, particles, w, noise, up, J0, fw,
                                    derivatives=False).trace
            tm = fisher_information(dyn, meas, particles, w, noise, um, J0, fw,
                                    derivatives=False).trace
            fd[:, k, c] = (tp - tm) / (2 * eps)
    scale = np.abs(fd).max()
    assert scale > 0
    # relative error per entry, measured against the Jacobian's scale
    np.testing.assert_allclose(fi.trace_jac, fd, rtol=0, atol=1e-5 * scale)
    # causality: tr(J_k) does not depend on u_j for j >= k
    for k in range(n + 1):
        np.testing.assert_array_equal(fi.trace_jac[k, k:], 0.0)


def test_full_dJ_matches_finite_differences_nonlinear():
    Q = acceleration_noise_cov(DT, 0.03, "discrete")  # singular Q
    dyn = DragDoubleIntegrator(DT, Q, 3e-4)
    meas = Altimeter(DefaultTerrain(), R=49.0)
    particles, w, noise, u = _instance(dyn, ns=8, n=4, seed=3)
    J0 = np.linalg.inv(P0)
    fi = fisher_information(dyn, meas, particles, w, noise, u, J0)
    eps = 1e-5
    for p in (0, 4, 8):
        du = np.zeros(u.size)
        du[p] = eps
        Jp = fisher_information(dyn, meas, particles, w, noise, u + du.reshape(u.shape), J0,
                                derivatives=False).J
        Jm = fisher_information(dyn, meas, particles, w, noise, u - du.reshape(u.shape), J0,
                                derivatives=False).J
        fd = (Jp - Jm) / (2 * eps)
        np.testing.assert_allclose(fi.dJ[:, p], fd, rtol=0, atol=1e-5 * np.abs(fd).max() + 1e-14)


def test_information_symmetric_positive_definite_with_singular_Q():
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, 0.03, "discrete"))
    assert np.linalg.matrix_rank(dyn.Q) == 3
    meas = Altimeter(DefaultTerrain(), R=100.0)
    particles, w, noise, u = _instance(dyn, n=10)
    fi = fisher_information(dyn, meas, particles, w, noise, u, np.linalg.inv(P0))
    np.testing.assert_allclose(fi.J, np.swapaxes(fi.J, 1, 2), rtol=0, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(fi.J) > 0)


def test_pcrb_equals_kalman_information_on_planar_terrain():
    rng = np.random.default_rng(7)
    Q = acceleration_noise_cov(DT, 0.03, "discrete")
    dyn = DoubleIntegrator(DT, Q)
    slope = (0.12, -0.07)
    ter = PlanarTerrain(slope=slope, h0=50.0)
    meas = Altimeter(ter, R=25.0)
    T = 12
    m0 = np.array([0, 0, 1500.0, 50, 0, 0])
    u = rng.normal(scale=0.3, size=(T, 3))
    # any particle cloud: H is the same at every point of a plane
    tracker = PCRBTracker(dyn, meas, P0)
    pts = m0 + rng.normal(size=(50, 6)) * 100
    wts = np.full(50, 1 / 50)
    Js = [tracker.initialize(pts, wts)]
    for k in range(T):
        new = dyn.step(pts, u[k], dyn.sample_noise(rng, 50))
        Js.append(tracker.step(u[k], pts, wts, new, wts))
        pts = new
    Hrow = np.array([-slope[0], -slope[1], 1.0, 0, 0, 0])
    z = rng.normal(size=T + 1)  # the covariance does not depend on the data
    kf = kalman_filter(dyn.F, dyn.B, Q, Hrow, -50.0, 25.0, m0, P0, u, z)
    info = np.linalg.inv(kf.cov)
    np.testing.assert_allclose(np.array(Js), info, rtol=1e-8, atol=1e-8 * np.abs(info).max())


def test_horizon_fisher_matches_tracker_on_planar_terrain():
    """Inside the controller the recursion is the same as the PCRB along a flight."""
    rng = np.random.default_rng(1)
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, 0.03, "continuous"))
    meas = Altimeter(PlanarTerrain((0.2, 0.1)), R=16.0)
    particles = rng.normal(size=(5, 6))
    w = np.full(5, 0.2)
    noise = dyn.sample_noise(rng, (4, 5))
    u = np.zeros((4, 3))
    J0 = np.linalg.inv(P0)
    fi = fisher_information(dyn, meas, particles, w, noise, u, J0)
    tr = PCRBTracker(dyn, meas, P0)
    tr.J = J0.copy()
    for k in range(4):
        np.testing.assert_allclose(tr.step(u[k], fi.X[k], w, fi.X[k + 1], w), fi.J[k + 1],
                                   rtol=1e-12)
    # on a plane the information does not depend on the controls
    np.testing.assert_allclose(fi.trace_jac, 0.0, atol=1e-14)


@pytest.mark.parametrize("kwargs, match", [
    (dict(particles=np.zeros((3, 5))), "particles"),
    (dict(weights=np.array([0.5, 0.6, -0.1])), "weights"),
    (dict(weights=np.array([0.2, 0.2, 0.2])), "weights"),
    (dict(noise=np.zeros((2, 4, 6))), "noise"),
    (dict(u=np.zeros((3, 3))), "u"),
    (dict(J0=-np.eye(6)), "J0"),
])
def test_bad_input(kwargs, match):
    dyn = DoubleIntegrator(DT, acceleration_noise_cov(DT, 0.03))
    meas = Altimeter(DefaultTerrain(), R=100.0)
    args = dict(particles=np.zeros((3, 6)), weights=np.full(3, 1 / 3),
                noise=np.zeros((2, 3, 6)), u=np.zeros((2, 3)), J0=np.eye(6))
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        fisher_information(dyn, meas, args["particles"], args["weights"], args["noise"],
                           args["u"], args["J0"])


def _fisher_grad(ocp, u):
    info = fisher_information(ocp.dynamics, ocp.measurement, ocp.particles, ocp.weights,
                              ocp.noise, u, ocp.J0, ocp.fisher_weights, check=False)
    fc = ocp.fisher_cost
    return info, ocp.beta * (fc.dpsi(info.trace[1:]) @ info.trace_jac[1:].reshape(ocp.n, -1))


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_fisher_hessian_matches_finite_differences(make_ocp, seed):
    from sqp_tan.estimation.fisher import fisher_hessian

    ocp = make_ocp(beta=2e-3, seed=seed, T=5, ns=8)
    u = ocp.straight_guidance() + np.random.default_rng(seed).normal(scale=0.2, size=(5, 3))
    info, g = _fisher_grad(ocp, u)
    fc = ocp.fisher_cost
    H, g2 = fisher_hessian(ocp.dynamics, ocp.measurement, ocp.weights, info,
                           ocp.fisher_weights, ocp.beta, fc.dpsi, fc.d2psi)
    np.testing.assert_allclose(g2, g, rtol=0, atol=1e-10 * np.abs(g).max())
    eps = 1e-5
    p = u.size
    fd = np.zeros((p, p))
    for j in range(p):
        e = np.zeros(p)
        e[j] = eps
        fd[:, j] = (_fisher_grad(ocp, (u.ravel() + e).reshape(u.shape))[1]
                    - _fisher_grad(ocp, (u.ravel() - e).reshape(u.shape))[1]) / (2 * eps)
    np.testing.assert_allclose(H, fd, rtol=0, atol=1e-6 * np.abs(fd).max())
    np.testing.assert_allclose(ocp.fisher_hessian(u), H, rtol=1e-12, atol=0)


def test_exact_hessian_refuses_what_it_cannot_do(make_ocp):
    from sqp_tan.errors import ParameterError

    ocp = make_ocp(dynamics="drag", drag=2e-4)
    assert not ocp.supports_exact_hessian
    with pytest.raises(ParameterError, match="linear dynamics"):
        ocp.fisher_hessian(ocp.straight_guidance())


def test_terrain_third_derivatives_match_finite_differences():
    ter = DefaultTerrain()
    rng = np.random.default_rng(3)
    p = rng.uniform([2000, 1000], [8000, 6000], (50, 2))
    e = 1e-3
    fd = np.stack([(ter.hessian(p + [e, 0]) - ter.hessian(p - [e, 0])) / (2 * e),
                   (ter.hessian(p + [0, e]) - ter.hessian(p - [0, e])) / (2 * e)], axis=-1)
    T = ter.third_derivatives(p)
    np.testing.assert_allclose(T, fd, rtol=0, atol=1e-7 * np.abs(fd).max())
    np.testing.assert_allclose(T, np.swapaxes(T, 1, 3), rtol=0, atol=1e-18)  # symmetric
    assert PlanarTerrain().has_third_derivatives
    np.testing.assert_array_equal(PlanarTerrain().third_derivatives(p), 0.0)
