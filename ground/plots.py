"""Figures of a scenario's runs, as the paper draws them (matplotlib, non-interactive Agg backend, PNG files).

One set per scenario, controllers overlaid: trajectory (with obstacles), position, attitude, thrust, rotor speeds,
translational and rotational sliding variables, disturbance beside -U_L1 (the paper's Figures 10, 11, 19, 20) and
the obstacle distance. Inputs are the telemetry arrays of `l1quad.telemetry` (truth, control) per controller.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from l1quad.telemetry import CONTROL_INDEX as CI, TRUTH_INDEX as TI

COLORS = {"stc": "tab:purple", "nftstc": "tab:blue", "l1-stc": "tab:pink", "l1-nftstc": "tab:green"}
LABELS = {"stc": "STC", "nftstc": "NFTSTC", "l1-stc": "L1-STC", "l1-nftstc": "L1-NFTSTC"}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _cols(a, index, name, n=3, suffixes=("x", "y", "z")):
    return [a[:, index[f"{name}_{s}"]] for s in suffixes[:n]]


def figures(runs: dict, out_dir: Path, scenario: str, obstacles=(), mass_kg=5.0, inertia=(0.3125, 0.3125, 0.625)):
    """Write the figure set; `runs` maps controller -> (truth, control). Returns the list of files written."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []

    def save(fig, name):
        path = out_dir / f"{scenario}_{name}.png"
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    # trajectory, top view and 3-D
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    first = True
    for c, (t, k) in runs.items():
        x, y, z = _cols(t, TI, "pos_m")
        ax.plot(x, y, color=COLORS.get(c), label=LABELS.get(c, c), lw=1.2)
        ax3.plot(x, y, z, color=COLORS.get(c), lw=1.0)
        if first:
            rx, ry, rz = _cols(k, CI, "ref_pos_m")
            ax.plot(rx, ry, "k--", lw=0.8, label="reference")
            ax3.plot(rx, ry, rz, "k--", lw=0.6)
            first = False
    for centre, r in obstacles:
        ax.add_patch(plt.Circle((centre[0], centre[1]), r, color="tab:red", alpha=0.35))
    ax.set_xlabel("X (m, north)")
    ax.set_ylabel("Y (m, west)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(f"{scenario}: trajectory")
    ax3.set_xlabel("X (m)")
    ax3.set_ylabel("Y (m)")
    ax3.set_zlabel("Z (m)")
    save(fig, "trajectory")

    def panels(title, name, series, ylabels):
        fig, axes = plt.subplots(len(ylabels), 1, figsize=(9, 2.0 * len(ylabels)), sharex=True)
        axes = np.atleast_1d(axes)
        for c, (t, k) in runs.items():
            ts = t[:, 0] * 1e-6
            for i, arr in enumerate(series(t, k)):
                axes[i].plot(ts[:len(arr)], arr, color=COLORS.get(c), lw=1.0, label=LABELS.get(c, c))
        for a, lab in zip(axes, ylabels):
            a.set_ylabel(lab)
            a.grid(alpha=0.3)
        axes[0].legend(fontsize=8, ncol=4)
        axes[0].set_title(f"{scenario}: {title}")
        axes[-1].set_xlabel("time (s)")
        save(fig, name)

    panels("position", "position", lambda t, k: _cols(t, TI, "pos_m"), ["X (m)", "Y (m)", "Z (m)"])
    panels("attitude", "attitude", lambda t, k: [np.degrees(a) for a in _cols(t, TI, "eta_rad", 3,
                                                                               ("phi", "theta", "psi"))],
           ["phi (deg)", "theta (deg)", "psi (deg)"])
    panels("thrust U1", "thrust", lambda t, k: [k[:, CI["wrench_1"]]], ["U1 (N)"])
    panels("rotor speeds", "rotors", lambda t, k: [t[:, TI[f"rotor_radps_{i}"]] for i in range(1, 5)],
           [f"Omega{i} (rad/s)" for i in range(1, 5)])
    panels("translational sliding variable", "sigma_p", lambda t, k: _cols(k, CI, "sigma_p"),
           ["sigma_X", "sigma_Y", "sigma_Z"])
    panels("rotational sliding variable", "sigma_eta", lambda t, k: _cols(k, CI, "sigma_eta"),
           ["sigma_phi", "sigma_theta", "sigma_psi"])

    # disturbance beside -U_L1 (force and torque), for the L1 variants
    l1 = {c: v for c, v in runs.items() if c.startswith("l1-")}
    if l1:
        fig, axes = plt.subplots(3, 2, figsize=(11, 6.5), sharex=True)
        for c, (t, k) in l1.items():
            ts = t[:, 0] * 1e-6
            fd = _cols(t, TI, "dist_force_n")
            td = _cols(t, TI, "dist_torque_nm")
            ul1p = _cols(k, CI, "ul1_p")
            ul1e = _cols(k, CI, "ul1_eta")
            for i in range(3):
                axes[i, 0].plot(ts, fd[i], color="k", lw=0.8, label="D_p (true)" if c == next(iter(l1)) else None)
                axes[i, 0].plot(ts, -mass_kg * ul1p[i], color=COLORS.get(c), lw=1.0,
                                label=f"-U_L1p {LABELS.get(c, c)}")
                axes[i, 1].plot(ts, td[i], color="k", lw=0.8, label="D_eta (true)" if c == next(iter(l1)) else None)
                axes[i, 1].plot(ts, -inertia[i] * ul1e[i], color=COLORS.get(c), lw=1.0,
                                label=f"-U_L1eta {LABELS.get(c, c)}")
        for i, ax_ in enumerate("XYZ"):
            axes[i, 0].set_ylabel(f"force {ax_} (N)")
            axes[i, 1].set_ylabel(f"torque {'phi theta psi'.split()[i]} (N m)")
        axes[0, 0].legend(fontsize=7)
        axes[0, 1].legend(fontsize=7)
        axes[0, 0].set_title(f"{scenario}: disturbance and L1 estimate (force)")
        axes[0, 1].set_title("torque (rotor damage shows as torque estimated by L1)")
        axes[-1, 0].set_xlabel("time (s)")
        axes[-1, 1].set_xlabel("time (s)")
        save(fig, "disturbance_l1")

    if obstacles:
        def dist(t, k):
            p = np.stack(_cols(t, TI, "pos_m"), axis=1)
            return [np.min([np.linalg.norm(p - np.asarray(c), axis=1) for c, _ in obstacles], axis=0)]
        panels("distance to the obstacle centre", "obstacle_distance", dist, ["e_o (m)"])
    return written
