"""Property-based tests (hypothesis, derandomised so CI is reproducible).

- resampling: the count is preserved, every index is valid (and has weight), and
  the offspring counts are unbiased in expectation (a loose statistical bound);
- the Fisher recursion ``sqp_tan.estimation.fisher.fisher_information``: every ``J_k`` stays
  symmetric positive definite for random particles, weights, controls and prior
  information, singular process noise included;
- ``GridTerrain`` reproduces random planes (and quadratics) exactly at random
  points inside the grid, with their gradient and Hessian;
- ``sqp_tan.planning.trust_region.update_radius`` keeps the radius in ``(0, radius_max]``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from sqp_tan.estimation.fisher import fisher_information
from sqp_tan.estimation.resampling import get_resampler
from sqp_tan.planning.trust_region import TrustRegionOptions, update_radius
from sqp_tan.world.dem import GridTerrain
from sqp_tan.world.dynamics import (
    DoubleIntegrator,
    DragDoubleIntegrator,
    acceleration_noise_cov,
)
from sqp_tan.world.measurement import Altimeter
from sqp_tan.world.terrain import DefaultTerrain

SETTINGS = settings(max_examples=40, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
SCHEMES = ("systematic", "stratified", "multinomial", "residual", "residual_systematic")


# ----------------------------------------------------------------------------- resampling
@st.composite
def weight_vectors(draw, max_n=20):
    n = draw(st.integers(1, max_n))
    raw = draw(hnp.arrays(np.float64, n, elements=st.one_of(
        st.just(0.0), st.floats(1e-6, 1.0), st.floats(1e-3, 1e3))))
    if not raw.any():
        raw[draw(st.integers(0, n - 1))] = 1.0
    return raw / raw.sum()


@pytest.mark.parametrize("scheme", SCHEMES)
@SETTINGS
@given(w=weight_vectors(), n_out=st.one_of(st.none(), st.integers(1, 40)),
       seed=st.integers(0, 2**32 - 1))
def test_resampling_keeps_the_count_and_valid_indices(scheme, w, n_out, seed):
    idx = get_resampler(scheme)(w, np.random.default_rng(seed), n_out)
    m = len(w) if n_out is None else n_out
    assert idx.shape == (m,)
    assert np.issubdtype(idx.dtype, np.integer)
    assert np.all((idx >= 0) & (idx < len(w)))
    assert np.all(w[idx] > 0), "a particle of zero weight was drawn"


@pytest.mark.parametrize("scheme", SCHEMES)
@settings(max_examples=8, deadline=None, derandomize=True)
@given(w=weight_vectors(max_n=8), n_out=st.integers(1, 12), seed=st.integers(0, 2**32 - 1))
def test_resampling_is_unbiased_in_expectation(scheme, w, n_out, seed):
    """Mean offspring counts over M draws are within 6 standard errors of n_out * w."""
    M = 1500
    fn = get_resampler(scheme)
    rng = np.random.default_rng(seed)
    counts = np.zeros(len(w))
    for _ in range(M):
        counts += np.bincount(fn(w, rng, n_out), minlength=len(w))
    mean = counts / M
    expect = n_out * w
    # variance of a count is at most the multinomial one; systematic-type schemes
    # round n w up or down, variance <= 1/4
    sd = np.sqrt(np.maximum(n_out * w * (1 - w), 0.25) / M)
    assert np.all(np.abs(mean - expect) <= 6 * sd + 1e-12), (mean, expect)


# ----------------------------------------------------------------------------- Fisher
@st.composite
def fisher_cases(draw):
    ns = draw(st.integers(1, 8))
    n = draw(st.integers(1, 6))
    dt = draw(st.sampled_from([1.0, 5.0, 10.0]))
    q_kind = draw(st.sampled_from(["discrete", "zero", "continuous"]))
    sigma = draw(st.floats(1e-3, 0.5))
    Q = (np.zeros((6, 6)) if q_kind == "zero"
         else acceleration_noise_cov(dt, sigma, q_kind))
    nonlinear = draw(st.booleans())
    dyn = DragDoubleIntegrator(dt, Q, drag=1e-4) if nonlinear else DoubleIntegrator(dt, Q)
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    pos = rng.uniform([0, 0], [10_000, 7_000], size=(ns, 2))      # flat land and hills
    parts = np.column_stack([pos, rng.uniform(800, 2000, ns),
                             rng.normal(50, 10, ns), rng.normal(0, 10, (ns, 2))])
    w = rng.uniform(0, 1, ns) ** draw(st.sampled_from([1, 4]))
    if draw(st.booleans()) and ns > 1:
        w[: ns // 2] = 0.0                                     # some particles weightless
    w = w + (w.sum() == 0)
    w = w / w.sum()
    noise = dyn.sample_noise(rng, (n, ns)) if q_kind != "zero" else np.zeros((n, ns, 6))
    u = rng.uniform(-3, 3, (n, 3))
    # random SPD J0 with condition number up to ~1e8
    A = np.linalg.qr(rng.normal(size=(6, 6)))[0]
    lam = 10.0 ** rng.uniform(-6, 2, 6)
    J0 = (A * lam) @ A.T
    J0 = 0.5 * (J0 + J0.T)
    R = draw(st.floats(1.0, 400.0))
    return dyn, Altimeter(DefaultTerrain(), R), parts, w, noise, u, J0


@SETTINGS
@given(case=fisher_cases(), derivatives=st.booleans())
def test_fisher_information_stays_symmetric_positive_definite(case, derivatives):
    dyn, meas, parts, w, noise, u, J0 = case
    fi = fisher_information(dyn, meas, parts, w, noise, u, J0, derivatives=derivatives)
    J = fi.J
    assert J.shape == (noise.shape[0] + 1, 6, 6)
    assert np.all(np.isfinite(J))
    np.testing.assert_array_equal(J, np.swapaxes(J, 1, 2))
    for k, Jk in enumerate(J):
        lam = np.linalg.eigvalsh(Jk)
        assert lam.min() > 1e-12 * lam.max(), (k, lam)
        # Cholesky succeeds: numerically positive definite
        np.linalg.cholesky(Jk)
    if derivatives:
        assert np.all(np.isfinite(fi.trace_jac))


# ----------------------------------------------------------------------------- terrain
@st.composite
def grids(draw):
    nx, ny = draw(st.integers(4, 12)), draw(st.integers(4, 12))
    dx, dy = draw(st.floats(1.0, 500.0)), draw(st.floats(1.0, 500.0))
    x0, y0 = draw(st.floats(-1e5, 1e5)), draw(st.floats(-1e5, 1e5))
    return x0 + dx * np.arange(nx), y0 + dy * np.arange(ny)


coef = st.floats(-2.0, 2.0)


@SETTINGS
@given(g=grids(), a=st.floats(-1e3, 1e3), b=coef, c=coef,
       frac=hnp.arrays(np.float64, (7, 2), elements=st.floats(0.0, 1.0)))
@example(g=(np.arange(4.0), np.arange(4.0)), a=0.0, b=1.0, c=-1.0,
         frac=np.array([[0.0, 0.0], [1.0, 1.0], [0.0, 1.0], [1.0, 0.0], [0.5, 0.5],
                        [1 / 3, 2 / 3], [0.999, 0.001]]))
def test_grid_terrain_is_exact_on_planes(g, a, b, c, frac):
    x, y = g
    X, Y = np.meshgrid(x, y)
    ter = GridTerrain(x, y, a + b * X + c * Y)
    pts = np.column_stack([x[0] + frac[:, 0] * (x[-1] - x[0]),
                           y[0] + frac[:, 1] * (y[-1] - y[0])])
    assert ter.inside(pts).all()
    h, grad, hess = ter.evaluate(pts, order=2)
    scale = abs(a) + abs(b) * np.abs(x).max() + abs(c) * np.abs(y).max() + 1.0
    np.testing.assert_allclose(h, a + b * pts[:, 0] + c * pts[:, 1], rtol=0,
                               atol=1e-11 * scale)
    span = min(x[1] - x[0], y[1] - y[0])
    np.testing.assert_allclose(grad, np.broadcast_to([b, c], grad.shape), rtol=0,
                               atol=1e-11 * scale / span)
    np.testing.assert_allclose(hess, 0.0, rtol=0, atol=1e-11 * scale / span**2)


@SETTINGS
@given(g=grids(), q=hnp.arrays(np.float64, 6, elements=st.floats(-1.0, 1.0)),
       frac=hnp.arrays(np.float64, (5, 2), elements=st.floats(0.0, 1.0)))
def test_grid_terrain_is_exact_on_quadratics(g, q, frac):
    x, y = g
    # local coordinates keep the quadratic well scaled whatever the origin
    xc, yc = x - x.mean(), y - y.mean()
    sx, sy = np.abs(xc).max(), np.abs(yc).max()

    def f(u, v):
        u, v = u / sx, v / sy
        return q[0] + q[1] * u + q[2] * v + q[3] * u * v + q[4] * u * u + q[5] * v * v

    X, Y = np.meshgrid(x, y)
    ter = GridTerrain(x, y, f(X - x.mean(), Y - y.mean()))
    pts = np.column_stack([x[0] + frac[:, 0] * (x[-1] - x[0]),
                           y[0] + frac[:, 1] * (y[-1] - y[0])])
    h = ter.height(pts)
    np.testing.assert_allclose(h, f(pts[:, 0] - x.mean(), pts[:, 1] - y.mean()), rtol=0,
                               atol=1e-9 * (np.abs(q).sum() + 1))


# ----------------------------------------------------------------------------- trust region
finite_or_not = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                          st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1.0]))


@st.composite
def tr_options(draw):
    rho1 = draw(st.floats(0.01, 0.5))
    rho2 = draw(st.floats(rho1 + 0.01, 0.99))
    return TrustRegionOptions(rho0=draw(st.floats(0.0, rho1 / 2)), rho1=rho1, rho2=rho2,
                              shrink=draw(st.floats(0.05, 0.95)),
                              grow=draw(st.floats(1.01, 10.0)))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(rho=finite_or_not, hit=st.booleans(), opts=tr_options(),
       radius_max=st.floats(1e-3, 1e3), radius_frac=st.floats(1e-12, 1.0),
       step=st.one_of(st.none(), st.just(np.nan), st.just(np.inf),
                      st.floats(1e-300, 1e300)))
def test_update_radius_stays_in_its_interval(rho, hit, opts, radius_max, radius_frac, step):
    radius = radius_frac * radius_max
    new = update_radius(rho, radius, hit, opts, radius_max, step)
    assert np.isfinite(new)
    assert 0.0 < new <= radius_max, (rho, radius, hit, step, new)
    if not np.isfinite(rho) or rho < opts.rho1:
        assert new < radius                       # a failed or poor step always shrinks


@pytest.mark.parametrize("step", [0.0, 5e-324])
def test_update_radius_with_a_zero_step_stays_positive(step):
    new = update_radius(0.0, 1.0, False, TrustRegionOptions(), 2.0, step)
    assert new > 0.0
