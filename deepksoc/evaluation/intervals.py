"""The 95% intervals the reports print, each the one its column needs, none paying more than
it must (docs/configuration.md, "Intervals"):

* a **median** (of a metric over seeds, or of a paired per-seed difference): the
  distribution-free order-statistic interval [x_(j), x_(n+1−j)], j the largest with
  P(Binomial(n, ½) < j) ≤ 2.5% — exact coverage ≥ 95% for any continuous distribution, no
  resampling (a BCa bootstrap of the median is n jackknife medians and 2000 resampled ones);
* a **mean** over seeds (the benchmark's realised cost): BCa bootstrap — the heavy tails of the
  dual-control problems' costs make a t or percentile interval too narrow — with the mean's
  jackknife in closed form (the leave-one-out means, O(n)) and the resampled means drawn in
  blocks;
* a **paired mean difference**: the percentile bootstrap (:func:`percentile_mean`): differences
  of diverging controllers are heavy-tailed enough that BCa's correction is not worth it.

Every function ignores NaN entries (diverged seeds) and returns (point, low, high); NaN for no
finite entry, the point itself for a constant sample.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

CONFIDENCE = 0.95
# what a table of medians says its brackets are (:func:`median_interval`'s)
MEDIAN_INTERVAL = "median [95% order-statistic interval]"
_BLOCK = 2_000_000  # resampled entries drawn at a time (16 MB of indices)


def _finite(values) -> np.ndarray:
    v = np.asarray(values, dtype=float).ravel()
    return v[np.isfinite(v)]


def _degenerate(v: np.ndarray, point: float) -> tuple[float, float, float] | None:
    if v.size == 0:
        return float("nan"), float("nan"), float("nan")
    if v.size == 1 or np.ptp(v) == 0:
        return point, point, point
    return None


def median_interval(values, confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """The median and its order-statistic interval (module docstring); with too few seeds for
    the confidence (n < 6 at 95%) the sample's range, whose coverage is 1 − 2^(1−n)."""
    v = np.sort(_finite(values))
    point = float(np.median(v)) if v.size else float("nan")
    out = _degenerate(v, point)
    if out is not None:
        return out
    j = order_statistic_rank(v.size, confidence)
    return point, float(v[j - 1]), float(v[v.size - j])


def order_statistic_rank(n: int, confidence: float = CONFIDENCE) -> int:
    """The largest j ≥ 1 with P(Binomial(n, ½) ≤ j − 1) ≤ (1 − confidence)/2 (1 where none):
    [x_(j), x_(n+1−j)] covers the median with probability ≥ ``confidence``."""
    i = np.arange(n, dtype=float)
    # log P(X = k): −n log 2 plus the running sum of log((n − i)/(i + 1)), i < k
    log_pmf = np.concatenate([[0.0], np.cumsum(np.log((n - i) / (i + 1)))]) - n * math.log(2.0)
    cdf = np.cumsum(np.exp(log_pmf))  # cdf[i] = P(X ≤ i)
    below = np.nonzero(cdf <= (1 - confidence) / 2)[0]
    return int(below[-1]) + 1 if below.size else 1


def _resampled_means(v: np.ndarray, n_boot: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = max(1, _BLOCK // v.size)
    return np.concatenate([v[rng.integers(0, v.size, (min(rows, n_boot - i), v.size))].mean(1)
                           for i in range(0, n_boot, rows)])


def bca_mean(values, n_boot: int = 2000, seed: int = 0,
             confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """The mean and its BCa bootstrap interval (Efron 1987): the resampled means' quantiles at
    Φ(z₀ + (z₀ + z)/(1 − a(z₀ + z))), z = Φ⁻¹ of the two tails, z₀ the bias (Φ⁻¹ of the share
    of resampled means below the mean), a the acceleration from the jackknife; the percentile
    interval where z₀ or a is not finite (every resampled mean on one side)."""
    v = _finite(values)
    point = float(v.mean()) if v.size else float("nan")
    out = _degenerate(v, point)
    if out is not None:
        return out
    means = _resampled_means(v, n_boot, seed)
    tails = np.array([(1 - confidence) / 2, (1 + confidence) / 2])
    normal = NormalDist()
    share = float(np.mean(means < point))
    jack = (v.sum() - v) / (v.size - 1)  # the leave-one-out means
    d = jack.mean() - jack
    spread = float((d * d).sum())
    if 0 < share < 1 and spread > 0:
        z0 = normal.inv_cdf(share)
        a = float((d ** 3).sum()) / (6.0 * spread ** 1.5)
        z = np.array([normal.inv_cdf(t) for t in tails])
        if np.all(1 - a * (z0 + z) > 0):  # else the correction is meaningless: percentile
            tails = np.array([normal.cdf(z0 + (z0 + zi) / (1 - a * (z0 + zi))) for zi in z])
    low, high = np.quantile(means, tails)
    return point, float(low), float(high)


def percentile_mean(values, n_boot: int = 2000, seed: int = 0,
                    confidence: float = CONFIDENCE) -> tuple[float, float, float]:
    """The mean and its percentile bootstrap interval (the resampled means' quantiles)."""
    v = _finite(values)
    point = float(v.mean()) if v.size else float("nan")
    out = _degenerate(v, point)
    if out is not None:
        return out
    low, high = np.quantile(_resampled_means(v, n_boot, seed),
                            [(1 - confidence) / 2, (1 + confidence) / 2])
    return point, float(low), float(high)
