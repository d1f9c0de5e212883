"""The paper's three scenarios end to end: short runs across the processes, and the paper's claims in-process
(the in-process path is the flight across the processes, see tests/test_inprocess.py)."""
import statistics

import pytest

from autopilot.laws.params import CONTROLLERS
from ground.campaign import batch, inprocess
from ground import run as grun, scenario as scen

PAPER_L1 = {"l1-stc": (86.01, 19.01), "l1-nftstc": (61.48, 14.58)}


def _fly(sc, c):
    truth, control, summ = inprocess.run(sc, c)
    return grun.score_run(sc, c, truth, control, summ["status"])


@pytest.mark.integration
@pytest.mark.parametrize("name, duration", [("wind", 6.0), ("avoidance", 20.0), ("damage", 17.0)])
def test_short_run_across_the_processes(tmp_path, name, duration):
    sc = scen.load(name, duration_s=duration)
    row, truth, control = grun.run_processes(sc, "l1-nftstc", tmp_path / name)
    ref = _fly(sc, "l1-nftstc")
    assert row["samples"] == sc.sim.steps
    assert (row["ise"], row["iae"]) == (ref["ise"], ref["iae"])
    assert not row["diverged"]
    if name == "avoidance":
        assert row["min_obstacle_distance_m"] > 1.0 and not row["collided"]
    if name == "damage":
        assert row["max_error_after_fault_m"] is not None


@pytest.mark.slow
def test_scenario1_ranking_and_l1_rows_near_the_paper():
    rows = {c: _fly(scen.load("wind"), c) for c in CONTROLLERS}
    for k in ("ise", "iae"):
        assert rows["l1-nftstc"][k] < rows["l1-stc"][k] < rows["nftstc"][k] < rows["stc"][k]
    for c, (ise, iae) in PAPER_L1.items():
        assert rows[c]["ise"] == pytest.approx(ise, rel=0.10)
        assert rows[c]["iae"] == pytest.approx(iae, rel=0.10)


@pytest.mark.slow
def test_scenario1_ranking_holds_for_the_mean_over_ten_seeds():
    means = {}
    for c in CONTROLLERS:  # the ten seeds in one batch: the same flights as ten in-process runs
        rs = batch.run_batch(scen.load("wind"), c, range(1, 11))
        means[c] = {k: statistics.fmean(r[k] for r in rs) for k in ("ise", "iae")}
    for k in ("ise", "iae"):
        assert means["l1-nftstc"][k] < means["l1-stc"][k] < means["nftstc"][k] < means["stc"][k]


def test_scenario2_l1_keeps_clear_and_ends_nearer_the_goal():
    rows = {c: _fly(scen.load("avoidance"), c) for c in CONTROLLERS}
    for c in ("l1-stc", "l1-nftstc"):
        assert not rows[c]["collided"] and rows[c]["min_obstacle_distance_m"] > 1.0
        for other in ("stc", "nftstc"):
            assert rows[c]["final_goal_distance_m"] < rows[other]["final_goal_distance_m"]


def test_scenario3_without_l1_diverges_after_the_damage_with_l1_recovers():
    sc = scen.load("damage")
    rows = {c: _fly(sc, c) for c in CONTROLLERS}
    for c in ("stc", "nftstc"):
        assert rows[c]["diverged"] and rows[c]["diverged_at_s"] > sc.sim.damage.time_s
    for c in ("l1-stc", "l1-nftstc"):
        assert not rows[c]["diverged"]
        assert rows[c]["max_error_after_fault_m"] < 1.0
