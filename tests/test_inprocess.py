"""The in-process path and the sweep fly the processes' flight: the same pure parts, the simulator link's model in
vehicle time, the wire's float32 rounding. Oracles: the real processes over loopback, and the link model's
analytic delivery times."""
from __future__ import annotations


import numpy as np
import pytest

from ground.campaign import batch, inprocess
from ground import run as grun, scenario as scen
from l1quad.netem import LinkFaults, VehicleTimeLink

SIGMA1 = ["faults.noise.odometry_pos_m=[0.02, 0.02, 0.02]", "faults.noise.odometry_vel_mps=[0.05, 0.05, 0.05]",
          "faults.noise.odometry_att_rad=[0.005, 0.005, 0.005]",
          "faults.noise.odometry_rates_radps=[0.01, 0.01, 0.01]"]
LINK = ["faults.sim_link.latency_ms=20", "faults.sim_link.jitter_ms=7", "faults.sim_link.loss=0.05",
        "faults.sim_link.outage_s=[[2.0, 2.3]]"]
SCORED = ("samples", "interpolated_samples", "ise", "iae", "max_error_m", "diverged", "diverged_at_s",
          "max_tilt_deg", "rotor_saturation_pct", "final_error_m")


def _in_process(sc, controller):
    truth, control, summ = inprocess.run(sc, controller)
    return grun.score_run(sc, controller, truth, control, summ["status"]), truth, control, summ


@pytest.mark.integration
@pytest.mark.parametrize("controller, sets", [
    ("stc", LINK + SIGMA1 + ["faults.gps_loss_s=[3.0, 4.0]"]),
    ("nftstc", [s.replace("0.0", "0.") for s in SIGMA1] + ["faults.sim_link.latency_ms=30",
                                                              "faults.bias.odometry_pos_m=[0.1, 0.0, -0.05]"]),
])
def test_faulty_flight_in_process_is_the_flight_across_the_processes(tmp_path, controller, sets):
    sc = scen.load("wind", sets, seed=3, duration_s=6.0)
    row, ptruth, pcontrol = grun.run_processes(sc, controller, tmp_path / "run")
    ref, truth, control, summ = _in_process(sc, controller)
    for k in SCORED:
        assert row[k] == ref[k], k
    np.testing.assert_array_equal(ptruth, truth)  # the plant's every state, to the last bit
    assert row.get("sim_link") == summ.get("sim_link")  # the same packets lost and delayed


def test_sweep_rows_with_faults_equal_the_in_process_flights():
    sc = scen.load("wind", LINK + SIGMA1, seed=1, duration_s=4.0)
    rows = batch.run_batch(sc, "l1-nftstc", [1, 2, 3])
    for r in rows:
        ref = _in_process(scen.with_seed(sc, r["seed"]), "l1-nftstc")[0]
        for k in SCORED:
            assert r[k] == ref[k], (r["seed"], k)
        assert r["sim_link"]["up"]["dropped"] > 0
    assert len({r["ise"] for r in rows}) == 3  # the seeds differ, faults included


def test_gps_loss_in_process_triggers_the_estimate_failsafe_and_lands():
    """Without position the autopilot flies on dead reckoning, holds, then lands after FS_LAND_DELAY (5 s)."""
    sc = scen.load("circle", ["faults.gps_loss_s=[6.0, 40.0]"], duration_s=26.0)
    _, truth, control, _ = _in_process(sc, "l1-nftstc")
    from l1quad.telemetry import TRUTH_INDEX as TI
    z = truth[:, TI["pos_m_z"]]
    t = truth[:, 0] * 1e-6
    assert z[(t > 4.0) & (t < 6.0)].min() > 4.0     # flying the circle at 5 m before the loss
    assert z[t > 25.0].max() < 0.3                  # on the ground at the end: landed on dead reckoning


def test_wall_clock_faults_are_refused_with_a_clear_error():
    sc = scen.load("circle", ["faults.gcs_link.latency_ms=50"], duration_s=1.0)
    with pytest.raises(Exception, match="faults.gcs_link"):
        inprocess.run(sc, "stc")


def _delivered(link, k):
    counts, slots = link.deliver_up(k)
    return [slots[i, :counts[i]].tolist() for i in range(link.n)]


def test_the_link_model_delivers_at_whole_periods_in_order():
    """latency L: a packet offered at step k arrives at the first step reaching k Ts + L, in order; losses are
    counted and never delivered; a ring slot is the payload's until its delivery."""
    link = VehicleTimeLink(LinkFaults(latency_ms=25.0), [1, 2], ts_s=0.01)
    payload, arrivals = {}, {}
    for k in range(20):
        slots = link.offer_up(k, k * 10_000)
        for i in range(2):
            payload[(i, int(slots[i]))] = k
        for i, got in enumerate(_delivered(link, k)):
            for s in got:
                arrivals.setdefault(i, []).append((payload.pop((i, s)), k))
    for i in range(2):
        assert arrivals[i] == [(j, j + 3) for j in range(17)]  # 25 ms -> 3 periods later (rounded up), in order
        assert link.counters(i)["up"] == {"offered": 20, "dropped": 0, "delayed": 20, "sent": 17,
                                          "in_flight_at_end": 3}
    down = VehicleTimeLink(LinkFaults(latency_ms=10.0), [1], ts_s=0.01)
    slot = down.offer_down(4, down.all_rows)
    assert slot[0] >= 0 and down.deliver_down(4)[0][0] == 0  # held back one period
    counts, slots = down.deliver_down(5)
    assert counts[0] == 1 and slots[0, 0] == slot[0]
    lossy = VehicleTimeLink(LinkFaults(loss=1.0), [1], ts_s=0.01)
    assert lossy.offer_up(0, 0)[0] == -1 and lossy.offer_down(0, lossy.all_rows)[0] == -1
    assert _delivered(lossy, 5) == [[]]
    c = lossy.counters(0)
    assert c["up"]["dropped"] == c["down"]["dropped"] == 1 and c["up"]["sent"] == 0
