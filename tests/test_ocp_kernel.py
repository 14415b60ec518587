"""The compiled evaluation (numba) and the NumPy adjoint against the forward-mode reference."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan import ParticleOCP, Scenario
from sqp_tan.errors import ParameterError
from sqp_tan.planning._fisher_costs import _trace, _trace_grad
from sqp_tan.planning.problem import FISHER_COSTS, FisherCost
from sqp_tan.world.dem import GridTerrain
from sqp_tan.world.measurement import Altimeter

BACKENDS = ("reference", "numpy", "numba")


def _instance(seed, cost="trace", ns=9, T=6, beta=2e-3, fisher_steps=None, terrain=None,
              backends=BACKENDS):
    """Random particles, weights, noise, prior and controls near the default map's hills;
    one ParticleOCP per backend on the same data."""
    rng = np.random.default_rng(seed)
    sc = Scenario.default(T=T, Ns=ns, N=100, beta=beta, fisher_cost=cost)
    m0 = np.array([3500.0, 2000.0, 1500.0, 50.0, 15.0, 0.0])
    std = np.array([200.0, 150.0, 10.0, 1.5, 1.0, 0.3]) * rng.uniform(0.5, 2.0, 6)
    parts = m0 + rng.normal(size=(ns, 6)) * std
    w = rng.uniform(0.2, 1.8, ns)
    w /= w.sum()
    noise = sc.dynamics_model().sample_noise(rng, (T, ns))
    A = rng.normal(size=(6, 6))
    P_l = np.diag(std**2) + 0.1 * np.diag(std) @ (A @ A.T / 6) @ np.diag(std)
    kw = dict(fisher_steps=fisher_steps)
    if terrain is not None:
        kw.update(dynamics=sc.dynamics_model(), measurement=Altimeter(terrain, sc.R))
        sc = sc.costs
    ocps = {b: ParticleOCP(sc, parts, w, noise, P_l, backend=b, **kw) for b in backends}
    u = rng.uniform(-1.0, 1.0, (T, 3)) * sc.u_max * 0.8 if terrain is None else \
        rng.uniform(-1.0, 1.0, (T, 3)) * 2.0
    return ocps, u


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-300)


def _agree(ev, ref, tol=1e-12):
    assert abs(ev.cost - ref.cost) <= tol * abs(ref.cost)
    for name in ("control", "terminal", "fisher"):
        assert abs(getattr(ev, name) - getattr(ref, name)) <= tol * max(abs(ref.cost), 1e-300)
    assert ev.s.shape == ref.s.shape and ev.ds.shape == ref.ds.shape
    assert _rel(ev.s, ref.s) <= tol
    assert _rel(ev.grad, ref.grad) <= tol
    assert _rel(ev.ds, ref.ds) <= tol
    np.testing.assert_array_equal(ev.terminal_residual, ref.terminal_residual)
    assert (ev.info is None) == (ref.info is None)
    if ref.info is not None:
        assert _rel(ev.info.J, ref.info.J) <= tol


@pytest.mark.parametrize("cost", sorted(FISHER_COSTS))
@pytest.mark.parametrize("fisher_steps", [None, 4])          # all steps, and m-MF
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kernel_and_adjoint_agree_with_the_reference(cost, fisher_steps, seed):
    ocps, u = _instance(seed, cost, fisher_steps=fisher_steps)
    assert ocps["numba"].backend == "numba" and ocps["numpy"].backend == "numpy"
    ref = ocps["reference"].evaluate(u)
    for b in ("numpy", "numba"):
        _agree(ocps[b].evaluate(u), ref)
        assert ocps[b].cost(u) == ocps[b].evaluate(u).cost
    # derivatives=False on a fresh problem: the same value, no derivatives
    ocps2, _ = _instance(seed, cost, fisher_steps=fisher_steps, backends=("numba",))
    ev = ocps2["numba"].evaluate(u, derivatives=False)
    assert ev.grad is None and ev.ds is None
    assert abs(ev.cost - ref.cost) <= 1e-12 * abs(ref.cost)
    if ocps["reference"].supports_exact_hessian:
        H = ocps["reference"].fisher_hessian(u)
        for b in ("numpy", "numba"):
            assert _rel(ocps[b].fisher_hessian(u), H) <= 1e-12


@pytest.mark.parametrize("seed", [3, 4])
def test_kernel_on_a_grid_terrain_and_beta_zero(seed):
    rng = np.random.default_rng(seed)
    x = np.linspace(-2000.0, 12000.0, 57)
    y = np.linspace(-3000.0, 8000.0, 45)
    ter = GridTerrain(x, y, 100.0 + 30.0 * rng.standard_normal((y.size, x.size)))
    ocps, u = _instance(seed, terrain=ter, fisher_steps=5)
    ref = ocps["reference"].evaluate(u)
    for b in ("numpy", "numba"):
        _agree(ocps[b].evaluate(u), ref)
        assert _rel(ocps[b].fisher_hessian(u), ocps["reference"].fisher_hessian(u)) <= 1e-12
    ocps, u = _instance(seed, beta=0.0)
    ref = ocps["reference"].evaluate(u)
    for b in ("numpy", "numba"):
        ev = ocps[b].evaluate(u)
        assert ev.fisher == 0.0 and ev.info is None
        _agree(ev, ref)
        np.testing.assert_array_equal(ocps[b].fisher_hessian(u), 0.0)


@pytest.mark.parametrize("cost", sorted(FISHER_COSTS))
def test_adjoint_gradient_against_finite_differences(cost):
    ocps, u = _instance(5, cost, fisher_steps=5)
    ocp = ocps["numba"]
    g = ocp.gradient(u).ravel()
    h = 1e-5
    fd = np.empty(u.size)
    for p in range(u.size):
        e = np.zeros(u.size)
        e[p] = h
        fd[p] = (ocp.cost(u + e.reshape(u.shape)) - ocp.cost(u - e.reshape(u.shape))) / (2 * h)
    assert np.abs(g - fd).max() <= 1e-6 * np.abs(g).max()


def test_exact_hessian_against_finite_differences_of_the_gradient():
    ocps, u = _instance(6, "trace", beta=1e-2)
    ocp = ocps["numba"]
    H = ocp.fisher_hessian(u)
    h = 1e-4
    fd = np.empty_like(H)
    for p in range(u.size):
        e = np.zeros(u.size)
        e[p] = h
        gp = ocp.evaluate(u + e.reshape(u.shape)).grad
        gm = ocp.evaluate(u - e.reshape(u.shape)).grad
        fd[:, p] = (gp - gm) / (2 * h) - 2 * ocp.alpha * e / h \
            - 2 * ocp.gamma * (ocp._fast.Sn.T @ ocp._fast.Sn) @ e / h
    fd = 0.5 * (fd + fd.T)
    assert np.abs(H - fd).max() <= 1e-5 * np.abs(H).max()
    assert not H.flags.writeable


def test_fused_hessian_reuses_the_evaluation_and_counts_once():
    ocps, u = _instance(7)
    ocp = ocps["numba"]
    ev = ocp.evaluate(u)
    ocp.fisher_hessian(u)
    assert ocp.n_evaluations == 1 and ocp.evaluate(u) is ev
    fresh = _instance(7, backends=("numba",))[0]["numba"]
    fresh.fisher_hessian(u)
    assert fresh.n_evaluations == 1
    assert _rel(fresh.evaluate(u).grad, ev.grad) == 0.0 and fresh.n_evaluations == 1


def test_dispatch():
    ocps, _ = _instance(8, backends=("auto",))
    assert ocps["auto"].backend == "numba"
    sc = Scenario.default(T=3, Ns=4, dynamics="drag", drag=3e-4)
    args = (sc, np.tile(sc.m0, (4, 1)), np.full(4, 0.25), np.zeros((3, 4, 6)), sc.P0)
    assert ParticleOCP(*args).backend == "reference"
    with pytest.raises(ParameterError, match="backend 'numba' needs linear dynamics"):
        ParticleOCP(*args, backend="numba")
    with pytest.raises(ParameterError, match="backend must be one of"):
        ParticleOCP(*args, backend="jax")


def test_a_user_fisher_cost_takes_the_numpy_adjoint():
    cost = FisherCost("trace-sq", _trace, _trace_grad, lambda s: 1.0 / s**2,
                      lambda s: -2.0 / s**3, lambda s: 6.0 / s**4)
    FISHER_COSTS.register(cost.name, cost)
    try:
        ocps, u = _instance(9, "trace-sq", backends=("auto", "reference"))
        assert ocps["auto"].backend == "numpy"
        _agree(ocps["auto"].evaluate(u), ocps["reference"].evaluate(u))
    finally:
        FISHER_COSTS.unregister(cost.name)


def test_a_kernel_failure_falls_back_to_the_numpy_adjoint(monkeypatch):
    from sqp_tan.planning import _ocp_kernel

    ocps, u = _instance(10)
    calls = []

    def failing(*args):
        calls.append(1)
        return (1,) + (None,) * 7

    monkeypatch.setattr(_ocp_kernel, "linear_ocp_kernel", failing)
    _agree(ocps["numba"].evaluate(u), ocps["reference"].evaluate(u))
    assert calls == [1]
