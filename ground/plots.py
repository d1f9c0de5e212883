"""Figures of a scenario's runs, as the paper draws them (matplotlib, non-interactive Agg backend, PNG files).

One set per scenario and seed, controllers overlaid: trajectory (with the reference and the obstacles), position
against its reference, attitude, thrust against the weight, rotor speeds against hover, translational and
rotational sliding variables, the disturbance beside the L1 estimate (the paper's Figures 10, 11, 19, 20) and the
distance to the obstacle against its radius; with several seeds, the spread of the position error over them
(`error_spread`). Inputs are the telemetry arrays of `l1quad.telemetry` (truth, control) per controller; each
series is drawn on its own time axis (over a lossy simulator link the autopilot publishes fewer control samples
than the simulator publishes truth samples).

Signals that chatter at the control rate (rotor speeds, thrust, sliding variables, yaw, the L1 estimates) are
drawn twice: every sample faint, and a centred moving average over `SMOOTH_S` on top, so that the curves are
readable and the chatter's amplitude stays visible. Angles whose whole range is tiny get a minimum axis span,
so that noise at 1e-4 deg does not fill the panel.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from l1quad.telemetry import CONTROL_INDEX as CI, TRUTH_INDEX as TI
from ground.research.paper import NAMES

COLORS = {"stc": "tab:purple", "nftstc": "tab:blue", "l1-stc": "tab:orange", "l1-nftstc": "tab:green"}
LABELS = NAMES
SMOOTH_S = 0.5        # moving-average window of the chattering signals (s)
MIN_ANGLE_SPAN_DEG = 2.0
REF_STYLE = {"color": "k", "ls": "--", "lw": 0.9}


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save(fig, path: Path, tight: bool = False, **savefig_kw) -> Path:
    """Write `fig` to `path` (PNG, 110 dpi unless `savefig_kw` says otherwise), close it and return the path."""
    if tight:
        fig.tight_layout()
    fig.savefig(path, **{"dpi": 110, **savefig_kw})
    _plt().close(fig)
    return path


def _cols(a, index, name, n=3, suffixes=("x", "y", "z")):
    return [a[:, index[f"{name}_{s}"]] for s in suffixes[:n]]


def _time(a) -> np.ndarray:
    return a[:, 0] * 1e-6


def moving_average(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving average of `x` over `n` samples (the window shrinks at the ends; NaNs count as gaps)."""
    x = np.asarray(x, dtype=float)
    if n <= 1 or len(x) < 2:
        return x
    ok = np.isfinite(x)
    c = np.concatenate(([0.0], np.cumsum(np.where(ok, x, 0.0))))
    k = np.concatenate(([0], np.cumsum(ok)))
    i = np.arange(len(x))
    lo = np.clip(i - n // 2, 0, len(x))
    hi = np.clip(i + (n - n // 2), 0, len(x))
    cnt = k[hi] - k[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, (c[hi] - c[lo]) / np.maximum(cnt, 1), np.nan)


def _trace(ax, t, y, color, label, smooth_n: int, lw: float = 1.2):
    """One controller's curve: raw, or every sample faint under its moving average."""
    if smooth_n > 1:
        ax.plot(t, y, color=color, lw=0.5, alpha=0.22)
        ax.plot(t, moving_average(y, smooth_n), color=color, lw=lw, label=label)
    else:
        ax.plot(t, y, color=color, lw=lw, label=label)


def _min_span(ax, span: float) -> None:
    """Widen the y axis to at least `span` around its middle, and say how small the data's range is then."""
    lo, hi = ax.get_ylim()
    if hi - lo < span:
        ys = [ln.get_ydata() for ln in ax.get_lines() if len(ln.get_ydata())]
        peak = max((float(np.nanmax(np.abs(y))) for y in ys), default=0.0)
        mid = 0.5 * (lo + hi)
        ax.set_ylim(mid - span / 2, mid + span / 2)
        ax.annotate(f"every run within +-{peak:.2g}", (0.01, 0.05), xycoords="axes fraction", fontsize=8,
                    color="0.3")


def _same_reference(runs) -> bool:
    """True when every run tracked the same reference (a timed circle); False with guidance (a guide point of its
    own per run)."""
    refs = [k[:, CI["ref_pos_m_x"]:CI["ref_pos_m_x"] + 3] for _, k in runs.values()]
    n = min(len(r) for r in refs)
    return all(np.allclose(r[:n], refs[0][:n], atol=1e-6) for r in refs[1:])


def figures(runs: dict, out_dir: Path, scenario: str, obstacles=(), mass_kg=5.0, inertia=(0.3125, 0.3125, 0.625),
            *, gravity_mps2: float = 9.81, hover_radps: float | None = None, events=(), seed=None,
            ts_s: float = 0.01):
    """Write the figure set; `runs` maps controller -> (truth, control). Returns the list of files written.

    `events`: (time_s, label) drawn as vertical lines (e.g. the rotor damage); `seed` goes into the titles;
    `hover_radps` and the weight mass_kg * gravity_mps2 are drawn as references of the rotor and thrust plots."""
    plt = _plt()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    smooth_n = max(1, int(round(SMOOTH_S / ts_s)))
    name = f"{scenario}, seed {seed}" if seed is not None else scenario
    same_ref = _same_reference(runs)
    note = f"lines: {SMOOTH_S:g} s moving average; faint: every sample"

    def save_as(fig, fname):
        written.append(save(fig, out_dir / f"{scenario}_{fname}.png", tight=True))

    def mark_events(ax):
        for t_ev, lab in events:
            ax.axvline(t_ev, color="tab:red", ls=":", lw=1.0)
            ax.annotate(lab, (t_ev, 0.0), xycoords=("data", "axes fraction"), xytext=(3, 4),
                        textcoords="offset points", fontsize=7, color="tab:red")

    _trajectory(plt, runs, obstacles, name, same_ref, save_as)

    def panels(*args, **kw):
        _panels(plt, runs, (name, note, smooth_n, mark_events, save_as), *args, **kw)

    def ctl(k, col, n=3, suffixes=("x", "y", "z")):
        return [(_time(k), a) for a in _cols(k, CI, col, n, suffixes)]

    def tru(t, col, n=3, suffixes=("x", "y", "z")):
        return [(_time(t), a) for a in _cols(t, TI, col, n, suffixes)]

    panels("position and its reference", "position", lambda t, k: tru(t, "pos_m"),
           ["X (m, north)", "Y (m, west)", "Z (m, up)"], refs=lambda t, k: ctl(k, "ref_pos_m"),
           ref_label="reference" if same_ref else "guide point", per_run=not same_ref)
    eta = ("phi", "theta", "psi")
    panels("attitude (roll, pitch, yaw)", "attitude",
           lambda t, k: [(ts, np.degrees(a)) for ts, a in tru(t, "eta_rad", 3, eta)],
           ["phi (deg)", "theta (deg)", "psi (deg)"], smooth=True, min_span=MIN_ANGLE_SPAN_DEG)
    weight = mass_kg * gravity_mps2
    panels("total thrust U1", "thrust", lambda t, k: [(_time(k), k[:, CI["wrench_1"]])], ["U1 (N)"], smooth=True,
           refs=lambda t, k: [(_time(k)[[0, -1]], [weight, weight])] if len(k) else [None],
           ref_label="weight m g", fig_h=3.4)
    hover = (lambda t, k: [(_time(t)[[0, -1]], [hover_radps] * 2)] * 4 if len(t) else [None] * 4) \
        if hover_radps else None
    panels("rotor speeds", "rotors",
           lambda t, k: [(_time(t), t[:, TI[f"rotor_radps_{i}"]]) for i in range(1, 5)],
           [f"Omega{i} (rad/s)" for i in range(1, 5)], smooth=True, refs=hover, ref_label="hover")
    # the linear surface (STC laws) is lambda e + de/dt, the terminal one (NFTSTC laws) e + alpha sig(e)^l + ...
    panels("translational sliding variable sigma_p (STC laws in m/s, NFTSTC laws in m)", "sigma_p",
           lambda t, k: ctl(k, "sigma_p"), ["sigma_X", "sigma_Y", "sigma_Z"], smooth=True)
    panels("rotational sliding variable sigma_eta (STC laws in rad/s, NFTSTC laws in rad)", "sigma_eta",
           lambda t, k: ctl(k, "sigma_eta"), ["sigma_phi", "sigma_theta", "sigma_psi"], smooth=True)
    _disturbance(plt, runs, name, mass_kg, inertia, smooth_n, note, mark_events, save_as)
    if obstacles:
        _obstacle_panel(panels, obstacles)
    return written


def _panels(plt, runs, fig_ctx, title, fname, series, ylabels, smooth=False, refs=None, ref_label="reference",
            per_run=False, min_span=None, fig_h=2.2) -> None:
    """One figure of stacked panels over the runs; `fig_ctx` = (title prefix, smoothing note, moving-average
    samples, event marker, saver). `series(t, k)` -> [(time, values)] per panel; `refs(t, k)` -> [(time, values)
    or None] per panel, the reference drawn dashed on top: the first run's, or with `per_run` each run's own in
    its colour."""
    name, note, smooth_n, mark_events, save_as = fig_ctx
    fig, axes = plt.subplots(len(ylabels), 1, figsize=(9, max(3.4, fig_h * len(ylabels))), sharex=True)
    axes = np.atleast_1d(axes)
    for c, (t, k) in runs.items():
        for ax, (ts, arr) in zip(axes, series(t, k)):
            _trace(ax, ts, arr, COLORS.get(c), LABELS.get(c, c), smooth_n if smooth else 1)
    for c, (t, k) in (runs.items() if per_run else list(runs.items())[:1]) if refs is not None else ():
        style = dict(REF_STYLE, color=COLORS.get(c), lw=0.7, zorder=5) if per_run else dict(REF_STYLE, zorder=5)
        for ax, ref in zip(axes, refs(t, k)):
            if ref is not None:
                ax.plot(*ref, **style, label=f"{LABELS.get(c, c)} {ref_label}" if per_run else ref_label)
    for ax, lab in zip(axes, ylabels):
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
        mark_events(ax)
        if min_span is not None:
            _min_span(ax, min_span)
    # beside the panels, not on them: inside, it hid the curves' peaks wherever it was put
    axes[0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    axes[0].set_title(f"{name}: {title}" + (f"  ({note})" if smooth else ""), fontsize=10)
    axes[-1].set_xlabel("time (s)")
    save_as(fig, fname)


def _obstacle_panel(panels, obstacles) -> None:
    """The distance to the nearest obstacle centre against the smallest radius."""
    radius = min(r for _, r in obstacles)

    def dist(t, k):
        p = np.stack(_cols(t, TI, "pos_m"), axis=1)
        return [(_time(t), np.min([np.linalg.norm(p - np.asarray(c), axis=1) for c, _ in obstacles], axis=0))]
    panels("distance to the nearest obstacle centre", "obstacle_distance", dist, ["distance e_o (m)"],
           refs=lambda t, k: [(_time(t)[[0, -1]], [radius, radius])], ref_label="obstacle radius", fig_h=3.4)


def _trajectory(plt, runs, obstacles, name, same_ref, save) -> None:
    """Top view and 3-D view, with the reference (dashed, over the curves) and the obstacles (red)."""
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.computed_zorder = False  # drawn in zorder, not by depth: the reference stays visible over the curves
    for c, (t, _k) in runs.items():
        x, y, z = _cols(t, TI, "pos_m")
        ax.plot(x, y, color=COLORS.get(c), label=LABELS.get(c, c), lw=1.2)
        ax3.plot(x, y, z, color=COLORS.get(c), lw=1.0)
    for c, (_t, k) in (list(runs.items())[:1] if same_ref else runs.items()):
        rx, ry, rz = _cols(k, CI, "ref_pos_m")
        style = dict(REF_STYLE, zorder=5) if same_ref else dict(REF_STYLE, color=COLORS.get(c), lw=0.7, zorder=5)
        label = "reference" if same_ref else f"{LABELS.get(c, c)} guide point"
        ax.plot(rx, ry, **style, label=label)
        ax3.plot(rx, ry, rz, **style, label=label)
    for centre, r in obstacles:
        ax.add_patch(plt.Circle((centre[0], centre[1]), r, color="tab:red", alpha=0.35))
    ax.set_xlabel("X (m, north)")
    ax.set_ylabel("Y (m, west)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=8)
    ax.set_title(f"{name}: trajectory, top view" + (" (red: obstacle)" if obstacles else ""), fontsize=10)
    ax3.set_xlabel("X (m)")
    ax3.set_ylabel("Y (m)")
    ax3.set_zlabel("Z (m)")
    ax3.legend(fontsize=7, loc="upper left")  # the reference's (the controllers' colours: the top view's legend)
    save(fig, "trajectory")


def _disturbance(plt, runs, name, mass_kg, inertia, smooth_n, note, mark_events, save) -> None:
    """The true disturbance force and torque beside the L1 laws' estimates -m U_L1,p and -J U_L1,eta."""
    l1 = {c: v for c, v in runs.items() if c.startswith("l1-")}
    if not l1:
        return
    fig, axes = plt.subplots(3, 2, figsize=(12, 7.5), sharex=True)
    first = True
    for c, (t, k) in l1.items():
        fd, td = _cols(t, TI, "dist_force_n"), _cols(t, TI, "dist_torque_nm")
        ul1p, ul1e = _cols(k, CI, "ul1_p"), _cols(k, CI, "ul1_eta")
        for i in range(3):
            if first:  # the truth smoothed as the estimates are: a raw gust trace would hide them
                _trace(axes[i, 0], _time(t), fd[i], "k", "true disturbance", smooth_n, lw=1.0)
                _trace(axes[i, 1], _time(t), td[i], "k", "true disturbance", smooth_n, lw=1.0)
            _trace(axes[i, 0], _time(k), -mass_kg * ul1p[i], COLORS.get(c), f"{LABELS.get(c, c)} estimate",
                   smooth_n)
            _trace(axes[i, 1], _time(k), -inertia[i] * ul1e[i], COLORS.get(c), f"{LABELS.get(c, c)} estimate",
                   smooth_n)
        first = False
    for i, (f_ax, t_ax) in enumerate(zip("XYZ", ("phi", "theta", "psi"))):
        axes[i, 0].set_ylabel(f"force {f_ax} (N)")
        axes[i, 1].set_ylabel(f"torque {t_ax} (N m)")
        for j in range(2):
            axes[i, j].grid(alpha=0.3)
            mark_events(axes[i, j])
    axes[0, 0].legend(fontsize=7, loc="upper right", framealpha=0.85)
    axes[0, 0].set_title(f"{name}: force D_p and the L1 estimate -m U_L1,p", fontsize=10)
    axes[0, 1].set_title("torque D_eta and the L1 estimate -J U_L1,eta (a rotor damage shows here)", fontsize=10)
    axes[-1, 0].set_xlabel(f"time (s)   ({note})")
    axes[-1, 1].set_xlabel("time (s)")
    save(fig, "disturbance_l1")


def position_error(truth: np.ndarray, control: np.ndarray):
    """(time_s, |p - p_d| in m) at the steps both arrays hold (the scored steps, `ground.scoring.join`)."""
    from ground.scoring import join
    t, c = join(truth, control)
    err = np.linalg.norm(t[:, TI["pos_m_x"]:TI["pos_m_x"] + 3] - c[:, CI["ref_pos_m_x"]:CI["ref_pos_m_x"] + 3],
                         axis=1)
    return _time(t), err


def error_spread(curves: dict, out_dir: Path, scenario: str, seeds_label: str) -> Path:
    """The position error over several seeds: per controller the median over the seeds and the band between
    their minimum and maximum, on a log scale. `curves` maps controller -> [(time_s, error_m) per seed]."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.2))
    for c, runs in curves.items():
        n = min(len(e) for _, e in runs)
        if n == 0:
            continue
        t = runs[0][0][:n]
        e = np.stack([e[:n] for _, e in runs])
        floor = 1e-4
        ax.fill_between(t, np.maximum(e.min(axis=0), floor), np.maximum(e.max(axis=0), floor),
                        color=COLORS.get(c), alpha=0.2, lw=0)
        ax.plot(t, np.maximum(np.median(e, axis=0), floor), color=COLORS.get(c), lw=1.3,
                label=f"{LABELS.get(c, c)} ({len(runs)} seeds)")
    ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error |p - p_d| (m)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8, loc="upper right")
    ax.set_title(f"{scenario}: position error over seeds {seeds_label} (line: median; band: min to max)",
                 fontsize=10)
    fig.tight_layout()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return save(fig, out_dir / f"{scenario}_error_seeds.png")


def scenario_figures(sc, runs: dict, out_dir: Path) -> list:
    """`figures` with what the scenario `sc` says: its obstacles, vehicle (mass, inertia, hover speed), the rotor
    damage as an event, its seed."""
    v = sc.vehicle
    events = [(sc.sim.damage.time_s, f"rotor {sc.sim.damage.rotor} damaged")] if sc.sim.damage.enabled else []
    return figures(runs, out_dir, sc.name, obstacles=[(o.center_m, o.radius_m) for o in sc.obstacles],
                   mass_kg=v.mass_kg, inertia=(v.ixx_kgm2, v.iyy_kgm2, v.izz_kgm2), gravity_mps2=v.gravity_mps2,
                   hover_radps=v.hover_radps(), events=events, seed=sc.seed, ts_s=sc.sim.ts_s)
