"""Figures of the robustness analysis (`ground.research.robustness`): the predicted margin against the L1 bandwidth and
the predictor pole, the spectral radius against the loop delay, and the mean ISE of the fault cases (PNG, Agg)."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from autopilot.analysis import margins as mg
from autopilot.laws.params import CONTROLLERS, PROFILES, gain_vector
from ground.plots import COLORS, LABELS, _plt, save
from ground.research.robustness import operating_amplitudes, params_of


def figures(out_dir: Path) -> list[Path]:
    """margins_wc_as.png (paper L1-NFTSTC lateral margin against omega_c and a_s of each loop) and
    margins_rho.png (spectral radius against loop delay, both profiles, the four laws)."""
    plt = _plt()
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    at, ar = operating_amplitudes("l1-nftstc", "paper")
    base = params_of("l1-nftstc", "paper")
    wcs = np.array([1, 2, 3, 5, 7, 10, 15, 20, 30, 40])
    ass = np.array([1, 2, 5, 10, 20, 50, 100])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, loop in zip(axes, ("translation", "rotation")):
        grid = np.empty((len(ass), len(wcs)))
        for i, a in enumerate(ass):
            for j, w in enumerate(wcs):
                lg = dataclasses.replace(getattr(base, loop), omega_c=float(w), a_s=float(a))
                G = gain_vector(dataclasses.replace(base, **{loop: lg}))
                grid[i, j] = min(mg.delay_margin(mg.channel_model(G, ch, at, ar), 20) for ch in mg.CHANNELS)
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=-1, vmax=10)
        for i in range(len(ass)):
            for j in range(len(wcs)):
                ax.text(j, i, f"{int(grid[i, j])}", ha="center", va="center", color="w", fontsize=8)
        ax.set_xticks(range(len(wcs)), [str(w) for w in wcs])
        ax.set_yticks(range(len(ass)), [str(a) for a in ass])
        ax.set_xlabel(f"{loop} omega_c (rad/s)")
        ax.set_ylabel(f"{loop} a_s (1/s)")
        ax.set_title(f"{loop} loop's omega_c and a_s varied")
    fig.suptitle("paper L1-NFTSTC: predicted loop-delay margin (periods; the other loop at Table 2; Table 2: "
                 "omega_c 10, a_s 5 / 10)")
    fig.colorbar(im, ax=axes, label="largest stable D_up + D_down (periods)")
    paths.append(save(fig, out_dir / "margins_wc_as.png"))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, prof in zip(axes, PROFILES):
        for law in CONTROLLERS:
            at, ar = operating_amplitudes(law, prof)
            G = gain_vector(params_of(law, prof))
            d = np.arange(0, 25)
            rho = [max(mg.spectral_radius(mg.channel_model(G, ch, at, ar, comp_delay=int(k) if prof == "robust"
                                                           else 0), int(k)) for ch in mg.CHANNELS) for k in d]
            ax.plot(d, rho, marker=".", label=LABELS.get(law, law), color=COLORS.get(law))
        ax.axhline(1.0, color="k", lw=0.8)
        ax.set_xlabel("loop delay D_up + D_down (periods of 10 ms)")
        ax.set_title(f"{prof} profile" + (" (delay compensated)" if prof == "robust" else ""))
        ax.grid(alpha=0.3)
        ax.legend()
    axes[0].set_ylabel("spectral radius of the linearized closed loop")
    paths.append(save(fig, out_dir / "margins_rho.png"))
    return paths


def faults_figure(table: dict, out_dir: Path) -> Path:
    """margins_faults.png: mean ISE per fault case, law and profile (log scale; runs that diverged hatched)."""
    plt = _plt()
    cases = list(table)
    profiles = list(table[cases[0]])
    laws = list(table[cases[0]][profiles[0]])
    fig, ax = plt.subplots(figsize=(12, 4.5))
    width = 0.8 / (len(laws) * len(profiles))
    for i, (prof, law) in enumerate((p, w) for p in profiles for w in laws):
        x = np.arange(len(cases)) + (i - (len(laws) * len(profiles) - 1) / 2) * width
        ise = [table[c][prof][law]["ise"] for c in cases]
        div = [table[c][prof][law]["diverged"] > 0 for c in cases]
        bars = ax.bar(x, ise, width, label=f"{LABELS.get(law, law)}, {prof} profile", color=COLORS.get(law),
                      alpha=0.45 if prof == "paper" else 1.0)
        for b, d in zip(bars, div):
            if d:
                b.set_hatch("xx")
    ax.set_yscale("log")
    ax.set_xticks(range(len(cases)), cases)
    ax.set_ylabel("mean ISE (m^2 s); hatched: some seed diverged")
    ax.set_title("wind scenario under the fault cases: paper profile (pale) and robust profile (solid)")
    ax.legend(ncol=2, fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return save(fig, out_dir / "margins_faults.png", bbox_inches="tight")
