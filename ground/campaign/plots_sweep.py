"""Figures of a campaign: box plots of ISE, IAE (and clearance) per controller and ISE/IAE histograms, one row per
controller on a shared axis (PNG, Agg)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ground.plots import COLORS, LABELS, _plt, save


def figures(rows: list[dict], out_dir: Path, scenario: str) -> list[Path]:
    """Box plots of ISE, IAE (and clearance) per controller and ISE histograms (PNG, Agg); the files written."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    controllers = list(dict.fromkeys(r["controller"] for r in rows))
    metrics = [("ise", "ISE (m^2 s)"), ("iae", "IAE (m s)")]
    if any(r.get("min_obstacle_distance_m") is not None for r in rows):
        metrics.append(("min_obstacle_distance_m", "clearance (m)"))

    def values(c, key):
        return [r[key] for r in rows if r["controller"] == c and r.get(key) is not None
                and math.isfinite(r[key])]

    written = []
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 4.2))
    axes = np.atleast_1d(axes)
    for ax, (key, label) in zip(axes, metrics):
        data = [values(c, key) for c in controllers]
        keep = [i for i, d in enumerate(data) if d]
        if keep:
            bp = ax.boxplot([data[i] for i in keep], patch_artist=True)
            ax.set_xticks(range(1, len(keep) + 1), [LABELS.get(controllers[i], controllers[i]) for i in keep])
            for patch, i in zip(bp["boxes"], keep):
                patch.set_facecolor(COLORS.get(controllers[i], "tab:gray"))
                patch.set_alpha(0.6)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    n = len({r["seed"] for r in rows})
    fig.suptitle(f"{scenario}: {n} seeds")
    written.append(save(fig, out_dir / f"{scenario}_sweep_box.png", tight=True))

    # one row per controller, each on its own scale (the box plot compares them): overlaid translucent bars of
    # distributions that differ by a factor of three cannot be told apart
    fig, axes = plt.subplots(len(controllers), 2, figsize=(10, 1.2 + 1.6 * len(controllers)), squeeze=False)
    for j, (key, label) in enumerate(metrics[:2]):
        for i, c in enumerate(controllers):
            ax = axes[i, j]
            v = values(c, key)
            if v:
                ax.hist(v, bins=max(5, min(40, 2 * int(math.sqrt(len(v))))), color=COLORS.get(c, "tab:gray"),
                        edgecolor="white", lw=0.5)
                med = float(np.median(v))
                ax.axvline(med, color="k", lw=1.0, ls="--")
                ax.annotate(f"median {med:.4g}", (med, 1.0), xycoords=("data", "axes fraction"), xytext=(4, -12),
                            textcoords="offset points", fontsize=8)
            ax.set_ylabel(f"{LABELS.get(c, c)}\nruns", fontsize=9)
            ax.grid(alpha=0.3)
        axes[-1, j].set_xlabel(label)
    fig.suptitle(f"{scenario}: distribution over {n} seeds (each row on its own scale)")
    written.append(save(fig, out_dir / f"{scenario}_sweep_hist.png", tight=True))
    return written
