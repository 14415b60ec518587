"""Tests of sqp_tan.estimation.resampling: unbiasedness, residual structure, ESS, errors."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.errors import ParameterError, UnknownNameError
from sqp_tan.estimation.resampling import (
    RESAMPLERS,
    effective_sample_size,
    get_resampler,
    register_resampler,
    resampler_names,
)

SCHEMES = ["systematic", "stratified", "residual", "residual_systematic", "multinomial"]


def test_registry_holds_the_schemes():
    assert set(SCHEMES) <= set(RESAMPLERS)
    assert resampler_names() == sorted(RESAMPLERS)
    for name in SCHEMES:
        assert get_resampler(name) is RESAMPLERS[name]


def test_register_resampler_decorator():
    @register_resampler("_test_first")
    def first(weights, rng, n_out=None):
        return np.zeros(len(weights) if n_out is None else n_out, dtype=np.intp)

    try:
        assert get_resampler("_test_first") is first
    finally:
        del RESAMPLERS["_test_first"]


@pytest.mark.parametrize("name", SCHEMES)
@pytest.mark.parametrize("n_out", [None, 7, 130])
def test_keeps_count_and_range(name, n_out):
    rng = np.random.default_rng(1)
    w = rng.dirichlet(np.ones(40))
    idx = get_resampler(name)(w, rng, n_out)
    assert idx.shape == ((40 if n_out is None else n_out),)
    assert np.issubdtype(idx.dtype, np.integer)
    assert idx.min() >= 0 and idx.max() < 40


@pytest.mark.parametrize("name", SCHEMES)
def test_unbiased_offspring_counts(name):
    # Mean offspring count over many seeded repetitions must equal N w_i. The
    # tolerance is 5 standard errors of the multinomial count, sqrt(N w (1-w) / reps),
    # which bounds the count variance of every scheme here (stratified and residual
    # are proven no worse than multinomial; systematic counts lie in
    # {floor(N w), ceil(N w)}, variance <= min(frac (1-frac), N w (1-w))).
    rng = np.random.default_rng(12345)
    n, reps = 30, 4000
    w = rng.dirichlet(0.5 * np.ones(n))  # uneven weights, some tiny
    fn = get_resampler(name)
    counts = np.zeros((reps, n))
    for r in range(reps):
        counts[r] = np.bincount(fn(w, rng), minlength=n)
    assert np.all(counts.sum(axis=1) == n)
    se = np.sqrt(n * w * (1 - w) / reps)
    np.testing.assert_allclose((counts.mean(axis=0) - n * w) / se, 0.0, rtol=0, atol=5.0)


def test_low_variance_schemes_beat_multinomial():
    # Systematic and residual counts vary less than multinomial ones.
    rng = np.random.default_rng(7)
    n, reps = 20, 2000
    w = rng.dirichlet(np.ones(n))
    var = {}
    for name in ("multinomial", "systematic", "residual"):
        fn = get_resampler(name)
        c = np.array([np.bincount(fn(w, rng), minlength=n) for _ in range(reps)])
        var[name] = c.var(axis=0).sum()
    assert var["systematic"] < var["multinomial"]
    assert var["residual"] < var["multinomial"]


@pytest.mark.parametrize("name", ["residual", "residual_systematic"])
def test_residual_deterministic_part(name):
    w = np.array([0.45, 0.35, 0.15, 0.05])
    n = 10  # N w = [4.5, 3.5, 1.5, 0.5] -> floor = [4, 3, 1, 0], remainder 2
    floor = np.floor(n * w).astype(int)
    for seed in range(50):
        idx = get_resampler(name)(w, np.random.default_rng(seed), n_out=n)
        assert idx.size == n
        np.testing.assert_array_equal(idx[: floor.sum()], np.repeat(np.arange(4), floor))
        counts = np.bincount(idx, minlength=4)
        assert np.all(counts >= floor)
        # the remainder (n - floor.sum() = 2 draws) goes systematically (at most one
        # per particle) or multinomially (up to all of it on one particle)
        extra = 1 if name == "residual_systematic" else n - floor.sum()
        assert np.all(counts <= floor + extra)
        assert counts.sum() == n
    # N w integral: no randomness at all
    idx = get_resampler(name)(w, np.random.default_rng(0), n_out=20)
    np.testing.assert_array_equal(np.bincount(idx, minlength=4), [9, 7, 3, 1])


def test_systematic_counts_are_floor_or_ceil():
    rng = np.random.default_rng(3)
    w = rng.dirichlet(np.ones(25))
    for _ in range(100):
        c = np.bincount(get_resampler("systematic")(w, rng), minlength=25)
        assert np.all(c >= np.floor(25 * w)) and np.all(c <= np.ceil(25 * w))


def test_one_hot_weights():
    w = np.zeros(9)
    w[4] = 1.0
    for name in SCHEMES:
        np.testing.assert_array_equal(get_resampler(name)(w, np.random.default_rng(0)),
                                      np.full(9, 4))


def test_ess_formula():
    np.testing.assert_allclose(effective_sample_size(np.zeros(50)), 50.0, rtol=1e-12)
    one_hot = np.full(50, -np.inf)
    one_hot[3] = 0.0
    np.testing.assert_allclose(effective_sample_size(one_hot), 1.0, rtol=1e-12)
    lw = np.log([0.5, 0.25, 0.25])
    np.testing.assert_allclose(effective_sample_size(lw), 1 / (0.25 + 2 * 0.0625), rtol=1e-12)
    # unnormalised and huge log-weights: invariant to an additive constant
    np.testing.assert_allclose(effective_sample_size(lw + 1e4), effective_sample_size(lw),
                               rtol=1e-12)
    np.testing.assert_allclose(effective_sample_size(lw - 1e4), effective_sample_size(lw),
                               rtol=1e-12)


@pytest.mark.parametrize("lw, match", [
    (np.array([0.0, np.nan]), "NaN"),
    (np.array([0.0, np.inf]), r"\+inf"),
    (np.full(3, -np.inf), "every log-weight is -inf"),
    (np.zeros((2, 2)), "1-D"),
    (np.zeros(0), "non-empty"),
])
def test_ess_bad_input(lw, match):
    with pytest.raises(ParameterError, match=match):
        effective_sample_size(lw)


def test_unknown_name_lists_valid_names():
    with pytest.raises(UnknownNameError, match="bogus") as exc:
        get_resampler("bogus")
    for name in SCHEMES:
        assert name in str(exc.value)
    assert isinstance(exc.value, ValueError)


@pytest.mark.parametrize("name", SCHEMES)
@pytest.mark.parametrize("args, exc, match", [
    ((np.array([0.5, 0.4]),), ParameterError, "sum to 1"),
    ((np.array([1.2, -0.2]),), ParameterError, ">= 0"),
    ((np.array([0.5, np.nan]),), ParameterError, "finite"),
    ((np.array([[0.5, 0.5]]),), ParameterError, "1-D"),
    ((np.array([0.5, 0.5]), 0), ParameterError, "n_out"),
    ((np.array([0.5, 0.5]), 2.5), ParameterError, "n_out"),
])
def test_bad_weights(name, args, exc, match):
    w, *rest = args
    with pytest.raises(exc, match=match):
        get_resampler(name)(w, np.random.default_rng(0), *rest)


def test_refuses_what_is_not_a_generator():
    # None is a valid rng (a fresh generator, SPEC 7); a string is not
    with pytest.raises(ParameterError, match="Generator"):
        get_resampler("systematic")(np.array([0.5, 0.5]), "0")


def test_does_not_mutate_weights():
    w = np.array([0.1, 0.2, 0.3, 0.4])
    w0 = w.copy()
    for name in SCHEMES:
        get_resampler(name)(w, np.random.default_rng(0))
    np.testing.assert_array_equal(w, w0)
