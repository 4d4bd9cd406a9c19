"""The reports' intervals (deepksoc/evaluation/intervals.py) against their definitions: the
median's order-statistic rank is the binomial quantile, its coverage the exact one whatever the
distribution, and the mean's BCa interval scipy's (an independent implementation drawing the
same resamples)."""

import math

import numpy as np
import pytest
import scipy.stats

from deepksoc.evaluation import intervals


@pytest.mark.parametrize("n", [6, 7, 20, 101, 1000])
def test_the_order_statistic_rank_is_the_binomial_quantile(n):
    j = intervals.order_statistic_rank(n)
    cdf = lambda k: sum(math.comb(n, i) for i in range(k + 1)) / 2 ** n  # noqa: E731
    assert cdf(j - 1) <= 0.025 < cdf(j)


def test_the_median_interval_covers_as_often_as_the_binomial_says():
    """Distribution-free: on exponential samples of 30 the interval holds the true median
    log 2 with probability 1 − 2 P(X ≤ j − 1), X ~ Binomial(30, ½); 4000 samples."""
    n, trials = 30, 4000
    rng = np.random.default_rng(3)
    hits = sum(lo <= math.log(2) <= hi for _, lo, hi in
               (intervals.median_interval(rng.exponential(1.0, n)) for _ in range(trials)))
    j = intervals.order_statistic_rank(n)
    exact = 1 - 2 * sum(math.comb(n, i) for i in range(j)) / 2 ** n
    se = math.sqrt(exact * (1 - exact) / trials)
    assert exact >= 0.95 and abs(hits / trials - exact) < 4 * se


def test_the_bca_mean_is_scipys_on_the_same_resamples():
    v = np.random.default_rng(0).lognormal(0.0, 1.5, 300)  # skewed: BCa moves off the percentiles
    point, low, high = intervals.bca_mean(v, n_boot=1000, seed=4)
    ci = scipy.stats.bootstrap((v,), np.mean, n_resamples=1000, method="BCa",
                               random_state=np.random.default_rng(4)).confidence_interval
    assert point == pytest.approx(v.mean())
    assert (low, high) == pytest.approx((ci.low, ci.high), rel=1e-9)
    percentile = intervals.percentile_mean(v, n_boot=1000, seed=4)
    assert percentile[1] < low and percentile[2] < high  # a right-skewed mean's shift


def test_nan_entries_are_ignored_and_degenerate_samples_collapse():
    v = np.array([1.0, np.nan, 3.0, 2.0, np.nan, 5.0, 4.0, 6.0])
    assert intervals.median_interval(v) == intervals.median_interval(v[np.isfinite(v)])
    for fn in (intervals.median_interval, intervals.bca_mean, intervals.percentile_mean):
        assert all(math.isnan(x) for x in fn(np.array([np.nan])))
        assert fn(np.full(5, 2.5)) == (2.5, 2.5, 2.5)
    # too few seeds for 95%: the range
    assert intervals.median_interval(np.array([3.0, 1.0, 2.0]))[1:] == (1.0, 3.0)
