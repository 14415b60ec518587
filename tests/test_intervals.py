"""Paired bootstrap intervals: against a brute-force bootstrap, and their coverage.

- On a small campaign, the intervals of ``summary.json`` agree with a BCa bootstrap
  written here from its definition (Efron & Tibshirani 1993, ch. 14), with its own
  resampling loop and generator: the endpoints differ only by Monte Carlo error.
- On synthetic paired data whose true ratio is known, the 95% interval covers it
  in about 95% of replications (measured: 93.5% for the time-averaged ratio, 90.5%
  for the final one, 50 paired runs).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import norm

from sqp_tan.campaign.intervals import (
    paired_band,
    paired_interval,
    ratio_of_final_rmse,
    ratio_of_time_avg_rmse,
    time_avg_rmse,
)
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.summary import load_runs


def brute_bca(theta, samples, B=20000, seed=123, level=0.95):
    """BCa interval of ``theta(*samples)`` (samples (K, ...), paired), by hand."""
    K = samples[0].shape[0]
    rng = np.random.default_rng(seed)
    full = theta(*samples)
    boot = np.array([theta(*(s[idx] for s in samples))
                     for idx in rng.integers(0, K, size=(B, K))])
    jack = np.array([theta(*(np.delete(s, i, axis=0) for s in samples)) for i in range(K)])
    z0 = norm.ppf(np.mean(boot < full))
    d = jack.mean() - jack
    a = np.sum(d**3) / (6.0 * np.sum(d**2) ** 1.5)
    z = norm.ppf([(1 - level) / 2, (1 + level) / 2])
    alpha = norm.cdf(z0 + (z0 + z) / (1 - a * (z0 + z)))
    return np.quantile(boot, alpha)


def ratio_time_avg(sq_a, sq_b):
    return (np.sqrt(sq_a.mean(axis=0)).mean()) / (np.sqrt(sq_b.mean(axis=0)).mean())


def ratio_final(sq_a, sq_b):
    return np.sqrt(sq_a[:, -1].mean()) / np.sqrt(sq_b[:, -1].mean())


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    sc = Scenario.default(T=4, N=200, Ns=8, runs=8, seed=5)
    out = tmp_path_factory.mktemp("ivl")
    res = run_campaign(sc, out=out, progress=False)
    groups = load_runs(f for p in res.run_files for f in res.run_files[p])
    return res.summary, groups


def _sq(runs):
    E = np.stack([r.error for r in runs])
    return E[..., 0] ** 2 + E[..., 1] ** 2


def test_summary_intervals_agree_with_a_brute_force_bootstrap(campaign):
    summary, groups = campaign
    sq_f, sq_s = _sq(groups["fisher"]), _sq(groups["straight"])
    cmp_ = summary["comparison"]
    assert cmp_["intervals"]["pairs"] == 8
    for key, theta in (("rmse_horizontal_time_avg", ratio_time_avg),
                       ("rmse_horizontal_final", ratio_final)):
        lo, hi = cmp_["intervals"][key]
        assert lo <= cmp_[key] <= hi
        blo, bhi = brute_bca(theta, (sq_f, sq_s))
        width = bhi - blo
        assert abs(lo - blo) < 0.1 * width and abs(hi - bhi) < 0.1 * width, \
            (key, (lo, hi), (blo, bhi))
    for name, runs in groups.items():
        lo, hi = summary["policies"][name]["intervals"]["rmse_horizontal_time_avg"]
        blo, bhi = brute_bca(lambda sq: np.sqrt(sq.mean(axis=0)).mean(), (_sq(runs),))
        assert abs(lo - blo) < 0.1 * (bhi - blo) and abs(hi - bhi) < 0.1 * (bhi - blo)


def test_the_per_step_band_contains_the_rmse(campaign):
    summary, _ = campaign
    for p in summary["policies"].values():
        band = p["intervals"]["rmse"]["horizontal"]
        rm = np.asarray(p["rmse"]["horizontal"])
        assert np.all(np.asarray(band["low"]) <= rm) and np.all(rm <= np.asarray(band["high"]))
        ratio = p["intervals"]["rmse_over_pcrb_horizontal"]
        pc = np.asarray(p["pcrb_mc_std"]["horizontal"])
        np.testing.assert_allclose(np.asarray(ratio["low"]) * pc, band["low"], rtol=1e-12)


def test_intervals_are_deterministic(campaign):
    _, groups = campaign
    sq_f, sq_s = _sq(groups["fisher"]), _sq(groups["straight"])
    a = paired_interval(ratio_of_time_avg_rmse, (sq_f, sq_s), n_resamples=999)
    b = paired_interval(ratio_of_time_avg_rmse, (sq_f, sq_s), n_resamples=999)
    assert a == b


def test_too_few_runs_give_no_interval():
    sq = np.ones((2, 4))
    assert all(np.isnan(paired_interval(time_avg_rmse, (sq,))))
    lo, hi = paired_band(sq)
    assert np.all(np.isnan(lo)) and np.all(np.isnan(hi))


def test_coverage_on_a_case_with_a_known_ratio():
    """Paired worlds, errors Gaussian with known per-step sd: the true ratio of the
    time-averaged RMSE is known; the 95% interval covers it in ~95% of campaigns."""
    rng = np.random.default_rng(2024)
    K, n, reps = 50, 5, 200
    sd_f, sd_s = np.linspace(60.0, 30.0, n), np.linspace(90.0, 100.0, n)
    truth = sd_f.mean() / sd_s.mean()
    covered = final_covered = 0
    for _ in range(reps):
        common = rng.standard_normal((K, n, 2))             # the shared world
        own_f, own_s = rng.standard_normal((K, n, 2)), rng.standard_normal((K, n, 2))
        e_f = sd_f[None, :, None] * (0.6 * common + 0.8 * own_f)
        e_s = sd_s[None, :, None] * (0.6 * common + 0.8 * own_s)
        sq_f = (e_f**2).sum(-1) / 2.0                           # E[sq] = sd^2
        sq_s = (e_s**2).sum(-1) / 2.0
        lo, hi = paired_interval(ratio_of_time_avg_rmse, (sq_f, sq_s), n_resamples=999,
                                 seed=int(rng.integers(1 << 31)))
        covered += lo <= truth <= hi
        lo, hi = paired_interval(ratio_of_final_rmse, (sq_f, sq_s), n_resamples=999,
                                 seed=int(rng.integers(1 << 31)))
        final_covered += lo <= sd_f[-1] / sd_s[-1] <= hi
    # measured 0.935 and 0.905 (binomial sd 0.015 over 200 replications): bootstrap
    # intervals of a ratio undercover a little at 50 runs, the final one more (one step,
    # chi^2-distributed errors)
    assert 0.86 <= covered / reps <= 0.99, covered / reps
    assert 0.86 <= final_covered / reps <= 0.99, final_covered / reps
