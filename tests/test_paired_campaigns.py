"""benchmarks/paired_campaigns.py: the ratios it compares and its paired bootstrap."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from sqp_tan import Scenario
from sqp_tan.campaign.runner import run_campaign

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "paired_campaigns.py"
_spec = importlib.util.spec_from_file_location("paired_campaigns", _PATH)
paired = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(paired)


def test_ratios_are_the_summary_ratios():
    rng = np.random.default_rng(0)
    f, s = rng.uniform(1, 4, (7, 5)), rng.uniform(1, 4, (7, 5))
    want = [np.mean(np.sqrt(f.mean(0))) / np.mean(np.sqrt(s.mean(0))),
            np.sqrt(f[:, -1].mean()) / np.sqrt(s[:, -1].mean())]
    np.testing.assert_allclose(paired.ratios(f, s), want, rtol=1e-14)


@pytest.fixture(scope="module")
def two_campaigns(tmp_path_factory):
    sc = Scenario.default(T=2, dt=20.0, N=60, Ns=5, runs=3, seed=9)  # 250 m/s
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    run_campaign(sc, out=a, jobs=1, progress=False)
    run_campaign(sc.replace(beta=sc.beta * 3), out=b, jobs=1, progress=False)
    other = tmp_path_factory.mktemp("other")
    run_campaign(sc.replace(seed=10), out=other, jobs=1, progress=False)
    return a, b, other


def test_a_campaign_against_itself_differs_by_zero(two_campaigns, capsys):
    a, _, _ = two_campaigns
    assert paired.main([str(a), str(a), "--resamples", "50"]) == 0
    out = capsys.readouterr().out
    assert "3 paired runs" in out
    assert out.count("| +0.000 (no interval: identical samples) |") == 6


def test_the_difference_interval_is_a_brute_force_bootstrap_of_the_difference():
    # B - A of the ratio, all four samples resampled with the same run indices: the BCa
    # interval brackets the percentile interval's centre and the point difference
    rng = np.random.default_rng(3)
    fa, sa = rng.gamma(2, 50, (30, 6)), rng.gamma(2, 100, (30, 6))
    fb, sb = fa * rng.uniform(0.6, 0.9, (30, 1)), sa * rng.uniform(0.9, 1.1, (30, 1))
    nees = rng.gamma(2, 0.5, (30, 6))
    A = {"fisher": {i: (fa[i], nees[i], np.zeros(6)) for i in range(30)},
         "straight": {i: (sa[i], nees[i], np.zeros(6)) for i in range(30)}}
    B = {"fisher": {i: (fb[i], nees[i], np.zeros(6)) for i in range(30)},
         "straight": {i: (sb[i], nees[i], np.zeros(6)) for i in range(30)}}
    n, table = paired.rows(A, B, n_resamples=1999, seed=0)
    name, a, b, d, (lo, hi) = table[0]
    assert n == 30 and name.startswith("fisher/straight time-avg")
    np.testing.assert_allclose([a, b], [paired.ratios(fa, sa)[0], paired.ratios(fb, sb)[0]])
    draws = []
    for _ in range(1999):
        sel = rng.integers(0, 30, 30)
        draws.append(paired.ratios(fb[sel], sb[sel])[0] - paired.ratios(fa[sel], sa[sel])[0])
    p_lo, p_hi = np.percentile(draws, [2.5, 97.5])
    assert lo < d < hi < 0
    assert abs(lo - p_lo) < 0.25 * (p_hi - p_lo) and abs(hi - p_hi) < 0.25 * (p_hi - p_lo)


def test_same_worlds_are_compared_and_other_worlds_refused(two_campaigns, capsys):
    a, b, other = two_campaigns
    assert paired.main([str(a), str(b), "--resamples", "50"]) == 0
    assert "fisher/straight final RMSE_h" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="did not fly the same worlds"):
        paired.main([str(a), str(other), "--resamples", "50"])
