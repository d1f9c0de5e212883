"""Statistics of a campaign: per-controller summaries of result rows, with confidence intervals.

One home for the summary that `l1quad run --seeds`, `l1quad sweep` and `l1quad report` print and write. Rows are the
result rows of `ground.run.score_run`; a row whose metric is None (a run that produced no scored sample) counts in
`runs` and, if it diverged, in `diverged`, but not in the statistics of that metric (`*_n` says how many did).

* mean, sample standard deviation (ddof = 1; 0 for one run) and the 95 % confidence interval of the mean from
  Student's t with n - 1 degrees of freedom, of ISE, IAE and the clearance (minimum distance to an obstacle centre,
  scenarios with obstacles);
* the divergence rate k / n with its 95 % Wilson score interval.

Both are what `scipy.stats.t.interval` and `scipy.stats.binomtest(k, n).proportion_ci(method="wilson")` return, to
the bit (tests/test_campaign_stats.py): the same quantile functions of `scipy.special` (`stdtrit`, `ndtri`) and the
same floating-point operations in the same order, without importing scipy.stats (~0.8 s of a sweep's command).
"""
from __future__ import annotations

import functools
import math
import sys

import numpy as np

CONFIDENCE = 0.95
# scipy.stats' interval: the quantiles (1 - c) / 2 and (1 + c) / 2 (rv_continuous.interval)
T_TAILS = ((1.0 - CONFIDENCE) / 2, (1.0 + CONFIDENCE) / 2)


@functools.cache
def _special():
    """scipy.special's `stdtrit` and Wilson's z, `ndtri`'s two-sided quantile (a numpy float64, as in
    scipy.stats._binomtest), at the first interval: its import is 0.15 s, which a sweep's parent spends while its
    workers fly (`prefetch`), not before them."""
    from scipy.special import ndtri, stdtrit
    return stdtrit, ndtri(0.5 + 0.5 * CONFIDENCE)


def prefetch() -> None:
    """Import now what the intervals need (`ground.campaign.executors.run_local`'s `meanwhile`)."""
    _special()


def mean_ci(values) -> dict:
    """n, mean, sample std, min, max and the 95 % t confidence interval of the mean of `values` (None and
    non-finite entries skipped; `ci95` is None below two values)."""
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = len(x)
    if n == 0:
        return {"n": 0, "mean": None, "std": None, "ci95": None, "min": None, "max": None}
    mean = float(np.mean(x))
    if n == 1:
        return {"n": 1, "mean": mean, "std": 0.0, "ci95": None, "min": mean, "max": mean}
    std = float(np.std(x, ddof=1))
    lo, hi = t_interval(n - 1, mean, std / math.sqrt(n)) if std > 0 else (mean, mean)
    return {"n": n, "mean": mean, "std": std, "ci95": [float(lo), float(hi)], "min": float(np.min(x)),
            "max": float(np.max(x))}


def t_interval(df: int, loc: float, scale: float) -> tuple:
    """The 95 % interval of Student's t with `df` degrees of freedom at `loc`, `scale` > 0: scipy.stats.t.interval's
    quantile times the scale plus the location (rv_continuous.ppf), each end on its own."""
    stdtrit = _special()[0]
    return tuple(float(stdtrit(df, q) * scale + loc) for q in T_TAILS)


def wilson(k: int, n: int) -> list[float] | None:
    """95 % Wilson score interval of a proportion k / n (None for n = 0): Newcombe (1998)'s formula as
    scipy.stats._binomtest._binom_wilson_conf_int writes it (two-sided, no continuity correction)."""
    if n == 0:
        return None
    k, n = int(k), int(n)
    z = _special()[1]
    p = k / n
    denom = 2*(n + z**2)
    center = (2*n*p + z**2)/denom
    q = 1 - p
    delta = z/denom * math.sqrt(4*n*p*q + z**2)
    lo = 0.0 if k == 0 else center - delta
    hi = 1.0 if k == n else center + delta
    return [float(lo), float(hi)]


def summarize(rows: list[dict]) -> dict:
    """Per controller (in the order they first appear): ISE, IAE and clearance statistics and the divergence rate
    (module docstring)."""
    out = {}
    for c in dict.fromkeys(r["controller"] for r in rows):
        rs = [r for r in rows if r["controller"] == c]
        ise, iae = mean_ci(r.get("ise") for r in rs), mean_ci(r.get("iae") for r in rs)
        clear = mean_ci(r.get("min_obstacle_distance_m") for r in rs)
        k = sum(1 for r in rs if r.get("diverged"))
        out[c] = {
            "runs": len(rs), "ise_n": ise["n"], "iae_n": iae["n"],
            "ise_mean": ise["mean"], "ise_std": ise["std"], "ise_ci95": ise["ci95"],
            "ise_min": ise["min"], "ise_max": ise["max"],
            "iae_mean": iae["mean"], "iae_std": iae["std"], "iae_ci95": iae["ci95"],
            "diverged": k, "divergence_rate": k / len(rs), "divergence_rate_ci95": wilson(k, len(rs)),
            "clearance_mean_m": clear["mean"], "clearance_std_m": clear["std"], "clearance_ci95_m": clear["ci95"],
            "clearance_min_m": clear["min"],
            "collided": sum(1 for r in rs if r.get("collided")),
        }
    return out


def _fmt(v, spec):
    return format(v, spec) if v is not None else "-"


def print_summary(summary: dict, file=None) -> None:
    """Table of the per-controller statistics."""
    file = file if file is not None else sys.stdout
    head = (f"{'controller':10s} {'runs':>5s} {'ISE mean':>9s} {'std':>8s} {'95% CI':>19s} {'IAE mean':>9s} "
            f"{'std':>7s} {'diverged':>9s} {'rate 95% CI':>13s} {'clearance':>9s}")
    print(head, file=file)
    print("-" * len(head), file=file)
    for c, s in summary.items():
        ci = s["ise_ci95"]
        ci_s = f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "-"
        rci = s["divergence_rate_ci95"]
        rci_s = f"[{rci[0]:.2f}, {rci[1]:.2f}]" if rci else "-"
        print(f"{c:10s} {s['runs']:5d} {_fmt(s['ise_mean'], '9.2f')} {_fmt(s['ise_std'], '8.2f')} {ci_s:>19s} "
              f"{_fmt(s['iae_mean'], '9.2f')} {_fmt(s['iae_std'], '7.2f')} {s['diverged']:>4d}/{s['runs']:<4d} "
              f"{rci_s:>13s} {_fmt(s['clearance_mean_m'], '9.2f')}", file=file)
