"""Figures and the files a run keeps: figures of delayed and lossy runs (truth and control of different lengths),
the moving average against its definition, telemetry.npz with field names. (The .tlog on the vehicle clock and
results.json's parameters are checked on the README's runs: tests/test_readme.py.)"""
from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose

from ground import plots, scenario as scen
from ground.campaign import plots_sweep
from ground.telemetry_sink import load_telemetry, save_telemetry
from l1quad import telemetry


def test_moving_average_is_the_centred_mean_with_shrinking_ends():
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert_allclose(plots.moving_average(x, 3), [1.5, 2.0, 3.0, 4.0, 5.0, 5.5])
    assert_allclose(plots.moving_average(x, 1), x)
    y = np.array([1.0, np.nan, 3.0])  # a NaN is a gap, not a poison
    assert_allclose(plots.moving_average(y, 3), [1.0, 2.0, 3.0])
    rng = np.random.default_rng(3)
    chatter = 500.0 + rng.choice([-40.0, 40.0], size=20000)  # +-40 rad/s at the control rate around 500
    smooth = plots.moving_average(chatter, 50)[50:-50]
    assert np.mean(smooth) == pytest.approx(500.0, abs=1.0)
    assert np.std(smooth) == pytest.approx(40.0 / np.sqrt(50), rel=0.1)  # independent samples: sigma / sqrt(n)


def test_figures_of_a_delayed_and_of_a_lossy_run(tmp_path):
    """Over an impaired simulator link the truth and control arrays differ in length: a lost sensor bundle is a
    step the autopilot never saw (no control sample), a delayed one ends the control samples before the truth
    samples. Every figure is drawn on each series' own time axis (the README's fault line flies such a run across
    the processes: tests/test_readme.py)."""
    from ground.campaign import inprocess
    sc = scen.load("wind", duration_s=2.0)
    truth, control, _ = inprocess.run(sc, "nftstc")
    lossy = (truth, control[np.random.default_rng(1).random(len(control)) > 0.05])  # 5 % of the steps lost
    truth, control, _ = inprocess.run(sc, "l1-nftstc")
    delayed = (truth, control[:-2])  # 20 ms each way: the last two steps' answers never came
    runs = {"nftstc": lossy, "l1-nftstc": delayed}
    assert all(len(t) != len(k) for t, k in runs.values())
    files = plots.scenario_figures(sc, runs, tmp_path / "figs")
    assert sorted(p.stem for p in files) == sorted(f"wind_{n}" for n in (
        "trajectory", "position", "attitude", "thrust", "rotors", "sigma_p", "sigma_eta", "disturbance_l1"))
    for p in files:
        assert p.stat().st_size > 10_000


def _synthetic(n: int, z: float):
    truth = np.zeros((n, len(telemetry.TRUTH_FIELDS)))
    control = np.zeros((n, len(telemetry.CONTROL_FIELDS)))
    truth[:, 0] = control[:, 0] = np.arange(n) * 10_000
    truth[:, telemetry.TRUTH_INDEX["quat_w"]] = 1.0
    truth[:, telemetry.TRUTH_INDEX["pos_m_z"]] = z
    control[:, telemetry.CONTROL_INDEX["ref_pos_m_z"]] = 5.0
    return truth, control


def test_error_spread_over_seeds_and_the_sweep_histograms(tmp_path):
    curves = {"stc": [plots.position_error(*_synthetic(300, z)) for z in (4.0, 4.5, 4.9)]}
    t, e = curves["stc"][0]
    assert_allclose(e, 1.0) and assert_allclose(t[-1], 2.99)
    path = plots.error_spread(curves, tmp_path, "wind", "1-3")
    assert path.name == "wind_error_seeds.png" and path.stat().st_size > 10_000
    rows = [{"controller": c, "seed": s, "ise": 10.0 * (i + 1) + s, "iae": 2.0 * (i + 1) + s,
             "min_obstacle_distance_m": None} for i, c in enumerate(("stc", "l1-nftstc")) for s in range(1, 21)]
    names = [p.name for p in plots_sweep.figures(rows, tmp_path, "wind")]
    assert names == ["wind_sweep_box.png", "wind_sweep_hist.png"]


def test_telemetry_npz_carries_its_field_names(tmp_path):
    truth, control = _synthetic(5, 2.0)
    path = tmp_path / "telemetry.npz"
    save_telemetry(path, truth, control, complete=False)
    with np.load(path, allow_pickle=False) as z:  # no pickle needed: plain string arrays
        assert tuple(z["truth_fields"]) == telemetry.TRUTH_FIELDS
        assert tuple(z["control_fields"]) == telemetry.CONTROL_FIELDS
        assert not z["complete"] and str(z["schema"]) == "l1quad.telemetry-npz.v1"
    tel = load_telemetry(path)
    assert_allclose(tel["truth"]["pos_m_z"], 2.0) and assert_allclose(tel["control"]["ref_pos_m_z"], 5.0)
    assert_allclose(tel["truth"]["time_usec"], [0, 1e4, 2e4, 3e4, 4e4]) and tel["complete"] is False


def _circle_runs(controllers, n=9000):
    """Telemetry of the paper's circle flown with a small lag per controller (X = 5 sin(2 pi t / 30): a peak at
    82.5 s, in the top panel's upper right corner)."""
    runs = {}
    t = np.arange(n) * 0.01
    for j, c in enumerate(controllers):
        truth, control = _synthetic(n, 5.0)
        lag = 0.2 * (j + 1)
        for arr, idx, col, dt in ((truth, telemetry.TRUTH_INDEX, "pos_m", lag),
                                  (control, telemetry.CONTROL_INDEX, "ref_pos_m", 0.0)):
            arr[:, idx[f"{col}_x"]] = 5.0 * np.sin(2 * np.pi * (t - dt) / 30.0)
            arr[:, idx[f"{col}_y"]] = 5.0 * np.cos(2 * np.pi * (t - dt) / 30.0)
        runs[c] = (truth, control)
    return runs


def test_legends_cover_no_curve_and_the_3d_panel_draws_the_reference_on_top(tmp_path, monkeypatch):
    """The position figure's legend sits where no curve is (inside, it hid the X curves' peaks); the 3-D view of
    the trajectory draws the reference, over the curves (it was drawn under them, and hidden)."""
    figs, real = {}, plots.save

    def keep(fig, path, tight=False, **kw):
        if tight:
            fig.tight_layout()
        fig.canvas.draw()  # laid out as saved, with the renderer it was drawn with (closing drops the canvas)
        figs[path.stem] = fig, fig.canvas.get_renderer()
        return real(fig, path, tight, **kw)

    monkeypatch.setattr(plots, "save", keep)
    runs = _circle_runs(("stc", "l1-nftstc"))
    plots.figures(runs, tmp_path, "circle")
    for name in ("circle_position", "circle_thrust", "circle_rotors", "circle_attitude"):
        fig, renderer = figs[name]
        legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
        assert legends, name
        for legend in legends:
            box = legend.get_window_extent(renderer)
            for ax in fig.axes:
                for line in ax.get_lines():
                    x, y = ax.transData.transform(np.asarray(line.get_xydata(), dtype=float)).T
                    covered = (x >= box.x0) & (x <= box.x1) & (y >= box.y0) & (y <= box.y1)
                    assert not covered.any(), f"{name}: the legend covers {covered.sum()} points of a curve"
    ax3 = next(ax for ax in figs["circle_trajectory"][0].axes if ax.name == "3d")
    refs = [ln for ln in ax3.get_lines() if ln.get_label() == "reference"]
    assert len(refs) == 1
    ci = telemetry.CONTROL_INDEX
    control = runs["stc"][1]
    for got, col in zip(refs[0].get_data_3d(), ("x", "y", "z")):
        np.testing.assert_array_equal(got, control[:, ci[f"ref_pos_m_{col}"]])
    others = [ln.get_zorder() for ln in ax3.get_lines() if ln is not refs[0]]
    assert ax3.computed_zorder is False and refs[0].get_zorder() > max(others)  # drawn over the curves
