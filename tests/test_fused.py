"""A batch's steady period in one compiled call (`ground.campaign.kernels._period`, `batch._Batch.fused`): a batch
flies, bit for bit, what it flies period by period (`batch.fly(..., fused=False)`, the oracle); the call takes a
steady flight's periods, none where the period's inputs change in Python (damage, a periodic disturbance) or where
the loop has more than the step (link faults, TIMESYNC), and where the kernel stops (a battery warning's step) or a
vehicle diverges the period is flown as the loop flies it."""
from __future__ import annotations

import numpy as np
import pytest
from conftest import count_answers

from autopilot.battery import Battery, BatteryConfig
from ground.campaign import batch, kernels
from ground import scenario as scen


@pytest.fixture
def answers(monkeypatch):
    """The answers of `kernels._period` in the flights that follow, counted (STOPPED, or its DIVERGED and
    SATURATED bits)."""
    return count_answers(monkeypatch, kernels, "_period")


def _flights(sc, controller, seeds, fused):
    rec, end, _ = batch.fly(sc, controller, seeds, full=True, fused=fused)
    return end, [rec.arrays(i, int(end[i])) for i in range(len(seeds))]


def _assert_same(sc, controller, seeds):
    """The batch fused and period by period: the same end steps, truth and control, to the last bit."""
    end, flights = _flights(sc, controller, seeds, True)
    ref_end, ref_flights = _flights(sc, controller, seeds, False)
    np.testing.assert_array_equal(end, ref_end)
    for (truth, control), (ref_truth, ref_control) in zip(flights, ref_flights):
        np.testing.assert_array_equal(truth, ref_truth)
        np.testing.assert_array_equal(control, ref_control)
    return end


@pytest.mark.parametrize("name, controller, sets, seeds", [
    ("circle", "l1-nftstc", [], [1]),  # the in-process run: a batch of one
    ("circle", "stc", [], [1, 2]),
    ("wind", "l1-stc", [], [1, 2, 3]),  # every vehicle its own turbulence
    ("wind", "nftstc", ["sim.substeps=4", "sim.model=paper"], [4])])
def test_a_steady_flight_fused_is_the_flight_period_by_period(answers, name, controller, sets, seeds):
    sc = scen.load(name, sets, duration_s=6.0)
    _assert_same(sc, controller, seeds)
    # every period but the first two (the start gate's, the first per-vehicle step's) in one call, in the fused
    # flight; the oracle makes none
    assert answers[0] == sc.sim.steps - 2 and sum(answers.values()) == answers[0]


@pytest.mark.parametrize("name, sets", [
    ("damage", []), ("avoidance", []),  # their inputs change every period in Python
    ("circle", ["autopilot.profile=robust"]),  # it measures the loop delay: TIMESYNC rides with the bundles
    ("circle", ["faults.sim_link.latency_ms=20"]), ("wind", ["faults.bias.odometry_pos_m=[0.1,0,0]"])])
def test_no_period_is_fused_where_the_kernel_does_not_do_all_of_it(answers, name, sets):
    sc = scen.load(name, sets, duration_s=2.0)
    _assert_same(sc, "l1-nftstc", [1, 2])
    assert not answers


def test_a_battery_warning_stops_the_kernel_and_its_period_is_flown_as_before(answers, monkeypatch):
    # a battery that drains to empty in 8 s: low (15 %) after 6.8 s armed, a warning the per-vehicle step says;
    # the steady check of that step does not keep the vehicles, so the kernel stops before the law
    made = batch.Autopilot

    def draining(*args, **kw):
        ap = made(*args, **kw)
        for v in ap.vehicles:
            v.failsafes.battery = Battery(BatteryConfig(drain_s=8.0, min_pct=0.0))
        return ap

    monkeypatch.setattr(batch, "Autopilot", draining)
    sc = scen.load("circle", [], duration_s=8.0)
    _assert_same(sc, "l1-nftstc", [1, 2])
    assert answers[kernels.STOPPED] >= 1 and answers[0] > sc.sim.steps // 2


def test_vehicles_that_diverge_end_where_the_loop_ends_them(answers):
    # the circle's radius is beyond 2.5 m: the region of interest ends the flights; the kernel says so in the step
    # that leaves it, and the vehicles end at the next (the loop's prune)
    sc = scen.load("circle", ["sim.diverge_pos_m=2.5"], duration_s=6.0)
    end = _assert_same(sc, "l1-nftstc", [1, 2])
    assert (end < sc.sim.steps).all()
    assert answers[kernels.DIVERGED] == 1 and answers[0] == end.max() - 3
