"""Figures and the files a run keeps: figures of delayed and lossy runs (truth and control of different lengths),
the moving average against its definition, telemetry.npz with field names, the .tlog on the vehicle clock (read
by pymavlink), results.json's parameters against each run's own scenario.json."""
from __future__ import annotations

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose
from pymavlink import mavutil

from ground import cli, plots, plots_sweep, scenario as scen
from ground import run as grun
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


@pytest.mark.integration
@pytest.mark.parametrize("sets", [["faults.sim_link.latency_ms=20"], ["faults.sim_link.loss=0.05"]],
                         ids=["delayed", "lossy"])
def test_figures_of_a_delayed_and_of_a_lossy_run(tmp_path, sets):
    """Over an impaired simulator link the autopilot publishes fewer (lossy) or later-ending (delayed) control
    samples than the simulator publishes truth samples: every figure is drawn on each series' own time axis."""
    sc = scen.load("wind", sets, duration_s=2.0)
    runs = {}
    for c in ("nftstc", "l1-nftstc"):
        _, truth, control = grun.run_processes(sc, c, tmp_path / c)
        runs[c] = (truth, control)
    assert any(len(t) != len(k) for t, k in runs.values())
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


@pytest.mark.integration
def test_tlog_is_stamped_with_the_vehicle_clock_and_results_name_each_runs_controller(tmp_path):
    """`l1quad run circle --controller all` (lockstep, far faster than real time): each run's .tlog spans its
    flight's vehicle time, as PX4 logs, read by pymavlink as MAVExplorer and mavlogdump read it; each row's
    parameters name its own controller, as its scenario.json does."""
    out = tmp_path / "out"
    assert cli.main(["run", "circle", "--controller", "all", "--duration", "3", "--out", str(out), "--no-plots",
                     "--quiet"]) == 0
    doc = json.loads((out / "results.json").read_text())
    assert [r["controller"] for r in doc["runs"]] == ["stc", "nftstc", "l1-stc", "l1-nftstc"]
    for row in doc["runs"]:
        run_dir = out / f"circle-{row['controller']}-s1"
        own = json.loads((run_dir / "scenario.json").read_text())
        assert row["parameters"]["autopilot"] == own["autopilot"]
        assert row["parameters"]["autopilot"]["controller"] == row["controller"]
        assert row["real_time_factor"] > 2.0  # lockstep ran faster than the wall clock...
        log = mavutil.mavlink_connection(str(run_dir / "sim.tlog"))
        first = None
        n = 0
        while (m := log.recv_match(type="HIL_SENSOR")) is not None:
            if first is None:
                first = (m._timestamp, m.time_usec)
            # ...yet every record is stamped at its vehicle time (to the µs of the record's resolution)
            assert m._timestamp - first[0] == pytest.approx((m.time_usec - first[1]) * 1e-6, abs=2e-6)
            n += 1
        assert n == 300
