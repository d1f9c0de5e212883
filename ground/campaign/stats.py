"""Statistics of a campaign: per-controller summaries of result rows, with confidence intervals.

One home for the summary that `l1quad run --seeds`, `l1quad sweep` and `l1quad report` print and write. Rows are the
result rows of `ground.run.score_run`; a row whose metric is None (a run that produced no scored sample) counts in
`runs` and, if it diverged, in `diverged`, but not in the statistics of that metric (`*_n` says how many did).

* mean, sample standard deviation (ddof = 1; 0 for one run) and the 95 % confidence interval of the mean from
  Student's t with n - 1 degrees of freedom (`scipy.stats.t.interval`), of ISE, IAE and the clearance (minimum
  distance to an obstacle centre, scenarios with obstacles);
* the divergence rate k / n with its 95 % Wilson score interval (`scipy.stats.binomtest(...).proportion_ci`).
"""
from __future__ import annotations

import math
import sys

import numpy as np
from scipy import stats as sps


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
    lo, hi = sps.t.interval(0.95, n - 1, loc=mean, scale=std / math.sqrt(n)) if std > 0 else (mean, mean)
    return {"n": n, "mean": mean, "std": std, "ci95": [float(lo), float(hi)], "min": float(np.min(x)),
            "max": float(np.max(x))}


def wilson(k: int, n: int) -> list[float] | None:
    """95 % Wilson score interval of a proportion k / n (None for n = 0)."""
    if n == 0:
        return None
    ci = sps.binomtest(int(k), int(n)).proportion_ci(confidence_level=0.95, method="wilson")
    return [float(ci.low), float(ci.high)]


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
