"""The planning-set rule ``"most_likely_resampled"``: the paper's rule right after a
resampling (equal weights), a systematic draw otherwise (issue 24)."""

from __future__ import annotations

import numpy as np

from sqp_tan.estimation.planning_set import get_planning_set, planning_set_names


def test_registered():
    assert "most_likely_resampled" in planning_set_names()


def test_equal_weights_take_the_most_likely_rule():
    lw = np.full(1000, -np.log(1000))
    a = get_planning_set("most_likely_resampled")(lw, 50, np.random.default_rng(4))
    b = get_planning_set("most_likely")(lw, 50, np.random.default_rng(4))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_uneven_weights_take_a_systematic_draw():
    lw = np.log(np.random.default_rng(1).random(1000))
    a = get_planning_set("most_likely_resampled")(lw, 50, np.random.default_rng(4))
    b = get_planning_set("systematic")(lw, 50, np.random.default_rng(4))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_unbiased_on_uneven_weights():
    # the heaviest particles of a cloud whose weights grow with x are biased to
    # large x; a systematic draw's mean is the weighted mean within sampling noise
    rng = np.random.default_rng(2)
    x = rng.standard_normal(10_000)
    lw = 0.8 * x
    w = np.exp(lw - lw.max())
    w /= w.sum()
    m, sd = w @ x, np.sqrt(w @ (x - w @ x) ** 2)
    ml_idx, ml_w = get_planning_set("most_likely")(lw, 100, rng)
    means = []
    for s in range(200):
        idx, ws = get_planning_set("most_likely_resampled")(lw, 100, np.random.default_rng(s))
        means.append(ws @ x[idx])
    assert (ml_w @ x[ml_idx] - m) / sd > 1.0              # the paper's rule: ~1.9 sd off
    assert abs(np.mean(means) - m) / sd < 0.03            # 200 draws of ~0.1 sd noise
