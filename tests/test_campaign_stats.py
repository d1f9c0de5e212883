"""The campaign summary's intervals (ground.campaign.stats) are scipy.stats' to the bit: the t interval of a mean
(`scipy.stats.t.interval`) and the Wilson score interval of a proportion (`scipy.stats.binomtest(...).proportion_ci`),
computed from scipy.special's quantiles without importing scipy.stats. The oracle here is scipy.stats itself."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from ground.campaign import stats


@pytest.mark.parametrize("n", [2, 3, 4, 5, 6, 10, 17, 30, 100, 1000])
def test_the_t_interval_is_scipy_stats_to_the_bit(n):
    """Samples of several sizes and scales (ISE-like values from 1e-3 to 1e4): the same endpoints, bit for bit."""
    rng = np.random.default_rng(n)
    for scale in (1e-3, 1.0, 61.7, 1e4):
        x = rng.lognormal(0.0, 1.0, n) * scale
        got = stats.mean_ci(list(x))
        mean, std = float(np.mean(x)), float(np.std(x, ddof=1))
        want = sps.t.interval(0.95, n - 1, loc=mean, scale=std / math.sqrt(n))
        assert got["ci95"] == [float(want[0]), float(want[1])]   # exact: the same operations on the same values


@pytest.mark.parametrize("n", [1, 2, 3, 5, 6, 10, 24, 100, 400, 1000])
def test_the_wilson_interval_is_scipy_stats_to_the_bit(n):
    """Every k of n (a thinned set above 100): the same endpoints, bit for bit, 0 and 1 at the ends as scipy's."""
    for k in sorted(set(range(0, n + 1, max(1, n // 100))) | {0, 1, n - 1, n}):
        ci = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert stats.wilson(k, n) == [float(ci.low), float(ci.high)], (k, n)


def test_the_summary_module_does_not_import_scipy_stats():
    """The point of computing them here: the summary of a sweep loads scipy.special, not scipy.stats (checked in a
    fresh interpreter: this test file imports scipy.stats itself)."""
    import subprocess
    import sys
    code = ("import sys; from ground.campaign import stats; print('scipy.special' in sys.modules); "
            "stats.summarize([{'controller': 'stc', 'ise': 1.0, "
            "'iae': 1.0}, {'controller': 'stc', 'ise': 2.0, 'iae': 3.0, 'diverged': True}]); "
            "print('scipy.special' in sys.modules, 'scipy.stats' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["False", "True", "False"]  # scipy.special at the first interval (`stats.prefetch`)
